//! What the user should do, in words: the library reports what it found as data (a
//! [`Diagnosis`]), and only the CLI names its commands and flags.

use nxtbal::nxt::usb::Diagnosis;
use nxtbal::workflows::Hint;

/// What to do, for a [`Hint`] of the workflows, as it follows the message it belongs to.
pub fn words(hint: Hint) -> String {
    match hint {
        Hint::UseNxtwayModel => "; try `nxtbal init --model nxtway`".into(),
        Hint::GiveSensorPort => ", or give the port it is on with --port".into(),
        Hint::LongerGyroRecord {
            samples: Some(n), ..
        } => format!(
            ": at least --samples {n} at this period (more if the drift is smaller). \
             --write-config keeps the file's [gyro] drift_counts_per_min"
        ),
        Hint::LongerGyroRecord {
            samples: None,
            max_samples,
        } => format!(
            ": a drift this small does not cross a count within {max_samples} readings at this \
             period; lengthen --period-ms. --write-config keeps the file's [gyro] \
             drift_counts_per_min"
        ),
        Hint::UseUsbOrOnBrick => " (use USB, or log on the brick with --on-brick)".into(),
        Hint::AddBenchLoad => "; on the virtual brick, add the inertia with --set \
             virtual.bench_load_inertia_kg_m2=X"
            .into(),
        Hint::AddedInertiaRun => " (that second run is --added-inertia-kg-m2)".into(),
    }
}

/// A report's warnings in words, each followed by what to do.
pub fn warnings(list: &[nxtbal::workflows::Warning]) -> Vec<String> {
    list.iter().map(|w| with_hint(&w.text, w.hint)).collect()
}

/// `message`, followed by what to do when there is a hint.
pub fn with_hint(message: &str, hint: Option<Hint>) -> String {
    match hint {
        Some(h) => message.to_string() + &words(h),
        None => message.to_string(),
    }
}

/// What to do about an error the library reports as data, in the CLI's words, from the first
/// cause in `err`'s chain that has one (None: the message says it all).
pub fn remedy(err: &anyhow::Error) -> Option<String> {
    use nxtbal::analysis::dc_motor::DcIdentifyError;
    use nxtbal::nxc::upload::InstallError;
    use nxtbal::workflows::run::brick::StageError;
    use nxtbal::workflows::world::WorldError;
    err.chain().find_map(|cause| {
        if let Some(StageError::Install { source, .. }) = cause.downcast_ref::<StageError>() {
            return in_process_install(source);
        }
        if let Some(e) = cause.downcast_ref::<InstallError>() {
            return install(e);
        }
        if let Some(DcIdentifyError::NoLoad { .. }) = cause.downcast_ref::<DcIdentifyError>() {
            return Some(
                "on the virtual brick, add the inertia with --set \
                 virtual.bench_load_inertia_kg_m2=X"
                    .to_string(),
            );
        }
        if let Some(e) = cause.downcast_ref::<nxtbal::workflows::connect::OpenError>() {
            return tcp(e);
        }
        match cause.downcast_ref::<WorldError>() {
            Some(WorldError::CostsFile { .. }) => Some(
                "make a cost table with `nxtbal vm fit-timing`, or leave virtual.vm_costs_file \
                 out for the default table"
                    .to_string(),
            ),
            _ => None,
        }
    })
}

/// What to do when nothing, or not an nxt-server, answers at a `--brick tcp:HOST:PORT`.
fn tcp(e: &nxtbal::workflows::connect::OpenError) -> Option<String> {
    use nxtbal::nxt::select::BrickSpec;
    use nxtbal::nxt::transport::TransportError;
    use nxtbal::workflows::connect::OpenError;
    let OpenError::Transport { spec, source } = e else {
        return None;
    };
    let Ok(BrickSpec::Tcp(addr)) = spec.parse::<BrickSpec>() else {
        return None;
    };
    match source {
        TransportError::NotFound { .. }
        | TransportError::Framing(_)
        | TransportError::Timeout { .. }
        | TransportError::Disconnected => Some(format!(
            "start a brick server first: `nxtbal brick serve --sim` (a virtual brick) or \
             nxt-python's `nxt-server` (a real brick on this machine's USB), then give \
             --brick tcp:HOST:PORT the address it printed (tried {addr}: check the port)"
        )),
        _ => None,
    }
}

/// What to do about an install's error: which `nxtbal brick` command deals with what it left.
fn install(e: &nxtbal::nxc::upload::InstallError) -> Option<String> {
    use nxtbal::nxc::upload::InstallError;
    match e {
        InstallError::NoSpace { .. } | InstallError::NoSpaceForFile { .. } => {
            Some("delete files with `nxtbal brick rm NAME` (see `nxtbal brick ls`)".to_string())
        }
        InstallError::Interrupted { csv_name, .. } => {
            Some(format!("fetch them with `nxtbal brick pull {csv_name}`"))
        }
        other => other
            .left_on_brick()
            .map(|name| format!("remove it with `nxtbal brick rm {name}` (or deploy again)")),
    }
}

/// What to do when the in-process virtual brick, which starts empty at every run, cannot take a
/// result's program: there is nothing on it to delete, so the remedy is its flash or the record.
fn in_process_install(e: &nxtbal::nxc::upload::InstallError) -> Option<String> {
    use nxtbal::nxc::upload::InstallError;
    let needed = match e {
        InstallError::NoSpace { needed_bytes, .. } => *needed_bytes as u64,
        InstallError::NoSpaceForFile {
            program_bytes,
            file_bytes,
            ..
        } => *program_bytes as u64 + u64::from(*file_bytes),
        _ => return None,
    };
    let nxt = nxtbal::nxt::brick::NXT_FLASH_BYTES as u64;
    let more_flash = if needed < nxt {
        format!("more flash (--set virtual.flash_bytes=N, N above {needed} and at most {nxt}, an NXT's) or ")
    } else {
        String::new()
    };
    Some(format!(
        "the in-process virtual brick starts empty at every run, so deleting files cannot help \
         (whatever the cause above says): give it {more_flash}a smaller flight record (--set \
         deploy.flight_recorder_bytes=N)"
    ))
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
    fn an_install_error_names_the_command_that_deals_with_what_it_left() {
        use nxtbal::nxc::upload::{Cleanup, InstallError};
        let remains = InstallError::Unverified {
            program: "nxtbal.rxe".into(),
            cleanup: Cleanup::Remains {
                name: "nxtbal.rxe".into(),
                error: "link dropped".into(),
            },
            source: Box::new(nxtbal::nxt::brick::BrickError::Protocol(
                nxtbal::nxt::protocol::ProtocolError::Status(
                    nxtbal::nxt::protocol::BrickStatus::FileBusy,
                ),
            )),
        };
        let err = anyhow::Error::new(remains).context("deploying nxtbal.rxe");
        assert_eq!(
            remedy(&err).unwrap(),
            "remove it with `nxtbal brick rm nxtbal.rxe` (or deploy again)"
        );
        let interrupted = anyhow::Error::new(InstallError::Interrupted {
            program: "nxtbal_gyro.rxe".into(),
            csv_name: "gyro_idle.csv".into(),
        });
        assert!(remedy(&interrupted)
            .unwrap()
            .contains("nxtbal brick pull gyro_idle.csv"));
        assert_eq!(remedy(&anyhow::anyhow!("no data")), None);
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
