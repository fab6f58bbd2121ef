//! What the user should do, in words: the library reports what it found as data (a
//! [`Diagnosis`]), and only the CLI names its commands and flags.

use nxtbal::nxt::usb::Diagnosis;
use nxtbal::workflows::Hint;

/// What to do, for a [`Hint`] of the workflows, as it follows the message it belongs to.
pub fn words(hint: Hint) -> &'static str {
    match hint {
        Hint::UseNxtwayModel => "; try `nxtbal init --model nxtway`",
        Hint::GiveSensorPort => ", or give the port it is on with --port",
    }
}

/// `message`, followed by what to do when there is a hint.
pub fn with_hint(message: &str, hint: Option<Hint>) -> String {
    match hint {
        Some(h) => format!("{message}{}", words(h)),
        None => message.to_string(),
    }
}

/// The command that installs nxtbal's udev rule (`nxtbal brick udev-rule` prints the rule built
/// into the binary, so it works after `cargo install` too).
pub const UDEV_INSTALL_COMMAND: &str =
    "nxtbal brick udev-rule | sudo tee /etc/udev/rules.d/70-nxtbal.rules \
&& sudo udevadm control --reload && sudo udevadm trigger";

/// What the user should do about a USB diagnosis; empty when [`Diagnosis::Ready`].
pub fn usb(diagnosis: &Diagnosis) -> String {
    match diagnosis {
        Diagnosis::Ready { .. } => String::new(),
        Diagnosis::NoNxt => "Plug the NXT in with a USB cable and switch it on; it takes a \
            second or two after power-on to appear."
            .to_string(),
        Diagnosis::PermissionDenied { .. } => format!(
            "Install nxtbal's udev rule, then unplug and re-plug the brick:\n    {UDEV_INSTALL_COMMAND}\n\
             If you are not logged in at the machine's seat (e.g. over SSH), also join the \
             plugdev group (`sudo usermod -aG plugdev $USER`) and log in again."
        ),
        Diagnosis::SamBa => "Reflash the firmware with the LEGO MINDSTORMS software's \
            firmware updater or libnxt's `fwflash`, then restart the brick."
            .to_string(),
        Diagnosis::AlternativeFirmware => "nxtbal needs the LEGO firmware: reflash it with the \
            LEGO MINDSTORMS software's firmware updater or libnxt's `fwflash`."
            .to_string(),
        Diagnosis::NoUsbSubsystem { .. } => "This machine has no USB: use `--brick sim` for \
            the virtual brick, or `--brick tcp:HOST:PORT` to reach a brick through an \
            nxt-server on another machine."
            .to_string(),
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn a_hint_follows_its_message() {
        assert_eq!(
            with_hint("it fell", Some(Hint::UseNxtwayModel)),
            "it fell; try `nxtbal init --model nxtway`"
        );
        assert_eq!(with_hint("stays up", None), "stays up");
        assert_eq!(
            with_hint("Plug the gyro into S1", Some(Hint::GiveSensorPort)),
            "Plug the gyro into S1, or give the port it is on with --port"
        );
    }

    #[test]
    fn usb_hints_say_what_to_do() {
        let denied = Diagnosis::PermissionDenied {
            devices: vec!["/dev/bus/usb/001/004".to_string()],
        };
        assert!(usb(&denied).contains(
            "nxtbal brick udev-rule | sudo tee /etc/udev/rules.d/70-nxtbal.rules && sudo udevadm \
             control --reload && sudo udevadm trigger"
        ));
        assert!(usb(&denied).contains("plugdev"));
        assert!(usb(&Diagnosis::NoNxt).contains("switch it on"));
        assert!(usb(&Diagnosis::SamBa).contains("fwflash"));
        assert!(usb(&Diagnosis::Ready { count: 2 }).is_empty());
        let no_usb = Diagnosis::NoUsbSubsystem {
            reason: "/dev/bus/usb does not exist".to_string(),
        };
        assert!(usb(&no_usb).contains("--brick sim"));
        assert!(usb(&no_usb).contains("--brick tcp:HOST:PORT"));
    }
}
