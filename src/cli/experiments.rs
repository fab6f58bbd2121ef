//! What `motor-test`, `gyro-idle`, `calibrate` and `run` share: the stop flag and signals, the
//! CSV sink, the messages of a capture that ended early, and running a logging program on a
//! brick.

use super::brick::BrickArgs;
use super::Exit;
use anyhow::Context;
use nxtbal::nxt::brick::Brick;
use nxtbal::workflows::plausible::Implausible;
use nxtbal::workflows::CaptureError;
use signal_hook::consts::{SIGHUP, SIGINT, SIGTERM};
use std::fs::File;
use std::path::{Path, PathBuf};
use std::sync::atomic::{AtomicBool, AtomicUsize, Ordering};
use std::sync::{Arc, OnceLock};

/// The signal that stopped the command (0: none yet).
static SIGNAL: AtomicUsize = AtomicUsize::new(0);

/// The stop flag: set by SIGINT (Ctrl-C), SIGTERM (`timeout`, systemd) or SIGHUP (a closing
/// terminal), checked before every sample. Calling it installs the handlers, so only commands that
/// check the flag catch these signals; the others end the default way.
pub fn stop_flag() -> &'static AtomicBool {
    static STOP: OnceLock<&'static AtomicBool> = OnceLock::new();
    STOP.get_or_init(|| {
        let flag = Arc::new(AtomicBool::new(false));
        for sig in [SIGINT, SIGTERM, SIGHUP] {
            // If a handler cannot be installed, that signal ends the process the default way.
            let _ = signal_hook::flag::register(sig, flag.clone());
            // SAFETY: the action only stores to an atomic, which is async-signal-safe.
            let _ = unsafe {
                signal_hook::low_level::register(sig, move || {
                    SIGNAL.store(sig as usize, Ordering::SeqCst)
                })
            };
        }
        let flag: &'static Arc<AtomicBool> = Box::leak(Box::new(flag));
        flag.as_ref()
    })
}

/// The exit status for a command stopped by a signal: 128 + its number (130 for SIGINT, 143 for
/// SIGTERM, 129 for SIGHUP); 130 when no signal was recorded (a stop flag set otherwise).
pub fn signal_exit_code() -> i32 {
    match SIGNAL.load(Ordering::SeqCst) {
        0 => 128 + SIGINT,
        n => 128 + n as i32,
    }
}

/// The exit status of the signal caught so far (128 + its number), if one was.
pub fn signal_received() -> Option<i32> {
    match SIGNAL.load(Ordering::SeqCst) {
        0 => None,
        n => Some(128 + n as i32),
    }
}

/// What set the stop flag without a signal (the live page's Stop button), if anything did.
static STOPPED_BY: OnceLock<&'static str> = OnceLock::new();

/// Stops the command as Ctrl-C does (the same flag, the same way out: brake, then coast), on
/// behalf of `by` (named in the command's message; its exit status is Ctrl-C's, 130).
pub fn request_stop(by: &'static str) {
    let _ = STOPPED_BY.set(by);
    stop_flag().store(true, Ordering::SeqCst);
}

/// What stopped the command, for its message.
pub fn stopped_by() -> &'static str {
    match SIGNAL.load(Ordering::SeqCst) as i32 {
        SIGTERM => "SIGTERM",
        SIGHUP => "SIGHUP",
        0 => STOPPED_BY.get().copied().unwrap_or("Ctrl-C (SIGINT)"),
        _ => "Ctrl-C (SIGINT)",
    }
}

/// A CSV file written record by record, each flushed whole, so a fault keeps what was captured
/// and a full disk never leaves a cut-off row.
pub struct CsvSink {
    /// Where it is.
    pub path: PathBuf,
    writer: nxtbal::io::CsvAppender<File>,
}

impl CsvSink {
    /// Creates the file.
    pub fn create(path: PathBuf) -> anyhow::Result<CsvSink> {
        let writer = nxtbal::io::CsvAppender::create(&path)
            .with_context(|| format!("creating {}", path.display()))?;
        Ok(CsvSink { path, writer })
    }

    /// Appends one record.
    pub fn push<T: serde::Serialize>(&mut self, record: &T) -> std::io::Result<()> {
        self.writer.push(record)
    }
}

/// Turns a capture that ended early into the message and exit code a user needs.
/// `motors` is what to say about the motors ([`super::brick::motors_note`]; empty for a
/// capture that moves none, as gyro-idle's).
pub fn capture_failed(err: CaptureError, csv: &Path, motors: &str) -> anyhow::Error {
    let kept = err.samples();
    let interrupted = matches!(err, CaptureError::Interrupted { .. });
    let code = if interrupted { signal_exit_code() } else { 1 };
    let mut message = super::hints::with_hint(&err.to_string(), err.hint());
    if interrupted {
        message.push_str(&format!(" ({})", stopped_by()));
    }
    if let Some(source) = std::error::Error::source(&err) {
        message.push_str(&format!(": {source}"));
    }
    let motors = if motors.is_empty() {
        String::new()
    } else {
        format!(" {motors};")
    };
    let kept = if kept == 0 {
        format!("nothing was recorded ({} is empty)", csv.display())
    } else {
        format!("{kept} records are kept in {}", csv.display())
    };
    anyhow::Error::new(Exit {
        code,
        message: format!("{message}.{motors} {kept}"),
    })
}

/// What a measurement past its plausibility limit ([`plausible`]) means: with `--write-config`
/// (`store`), an error (exit 1) saying that nothing was stored, which value broke which limit
/// and where the captured record is kept (`kept`); without it, a warning.
pub(super) fn refuse_implausible(
    err: &Implausible,
    store: Option<&Path>,
    kept: Option<&Path>,
) -> anyhow::Result<()> {
    let kept = kept.map_or(String::new(), |p| {
        format!("; the record is kept in {}", p.display())
    });
    match store {
        Some(path) => anyhow::bail!(
            "nothing was stored in {}: {err}. The brick or its link is misbehaving{kept}",
            path.display()
        ),
        None => {
            eprintln!("warning: {err}. The brick or its link is misbehaving{kept}");
            Ok(())
        }
    }
}

/// The on-brick name of a logging program of `kind` (`motor_test` -> `nxtbal_motor.rxe`): its
/// first word, so that it fits the NXT's 19 characters.
fn on_brick_program_name(kind: &str) -> String {
    format!("nxtbal_{}.rxe", kind.split('_').next().unwrap_or(kind))
}

/// Runs a logging program on the brick (generated, compiled with nbc, uploaded), waits for it,
/// downloads its CSV and cleans the brick up.
pub(super) fn capture_on_brick(
    config: &nxtbal::config::Config,
    conn: &nxtbal::workflows::connect::Connection,
    brick: &mut Brick,
    program: nxtbal::nxc::generate::Program,
    csv_name: &str,
    timeout_s: f64,
    brick_args: &BrickArgs,
) -> anyhow::Result<Vec<u8>> {
    let name = on_brick_program_name(program.kind);
    nxtbal::nxc::check_program_name(&name).map_err(anyhow::Error::msg)?;
    let compiled = nxtbal::workflows::deploy::build(
        &program,
        &format!("nxtbal_{}.nxc", program.kind),
        &config.deploy.nbc_path,
    )
    .context("compiling the logging program")?;
    let bar = indicatif::ProgressBar::new(0);
    let capture = nxtbal::nxc::upload::Capture {
        program: &name,
        rxe: &compiled.rxe,
        csv_name,
        timeout_s,
        poll_period_s: 0.25,
        stop: Some(stop_flag()),
    };
    let csv = nxtbal::nxc::upload::run_capture(
        brick,
        conn.clock.as_ref(),
        &capture,
        &mut |phase, done, total| {
            bar.set_message(format!("{phase:?}"));
            bar.set_length(total as u64);
            bar.set_position(done as u64);
        },
    );
    bar.finish_and_clear();
    let Err(e) = csv else {
        return csv.map_err(anyhow::Error::from);
    };
    // Whatever ended the capture early, the program is stopped (by run_capture) and, for a
    // program that drives motors, they are braked, then left to coast. (The gyro's logger moves
    // none, so its errors say nothing of motors.)
    let motors = if program.kind.starts_with("motor") {
        match nxtbal::workflows::stop_motors(brick, &[0, 1, 2], Some(conn.clock.as_ref())) {
            Ok(()) => "; the motors were stopped".to_string(),
            Err(err) => format!(
                "; {err}; could not confirm the motors stopped: run `{}`",
                super::brick::stop_command(brick_args)
            ),
        }
    } else {
        String::new()
    };
    if matches!(e, nxtbal::nxc::upload::InstallError::Interrupted { .. }) {
        return Err(anyhow::Error::new(Exit {
            code: signal_exit_code(),
            message: format!("{e} ({}){motors}", stopped_by()),
        }));
    }
    Err(anyhow::Error::new(e).context(format!("running {name} on the brick{motors}")))
}

#[cfg(test)]
mod tests {
    #[test]
    fn on_brick_program_names_fit_the_nxt() {
        for kind in ["motor_test", "gyro_idle"] {
            let name = super::on_brick_program_name(kind);
            assert!(name.len() <= nxtbal::nxc::MAX_BRICK_NAME_LEN, "{name}");
            assert!(nxtbal::nxc::check_program_name(&name).is_ok(), "{name}");
        }
        assert_eq!(
            super::on_brick_program_name("motor_test"),
            "nxtbal_motor.rxe"
        );
    }
}
