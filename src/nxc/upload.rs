//! Putting a compiled program on a brick safely, and running a logging program to completion.
//!
//! [`install`] checks the name and the free flash (GET DEVICE INFO) before touching the brick,
//! uploads, reads the file back and compares it byte for byte; a copy that does not match is
//! deleted. [`run_capture`] installs a logging program, runs it, waits on a [`Clock`] until the
//! brick reports no active program, downloads its CSV and removes both from the brick.

use crate::nxt::brick::{Brick, BrickError};
use crate::nxt::clock::Clock;
use crate::nxt::protocol::BrickStatus;
use crate::nxt::transport::Unplugged;

/// What [`install`] did.
#[derive(Debug, Clone, PartialEq, Eq)]
pub struct Installed {
    /// The program's name on the brick.
    pub program: String,
    /// Its size, bytes.
    pub bytes: usize,
    /// Whether the read-back matched byte for byte (always true on success).
    pub verified: bool,
    /// Free flash before the upload, bytes.
    pub free_flash_before_bytes: u32,
}

/// Which step of a transfer a progress report is about.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum Phase {
    /// Writing to the brick.
    Upload,
    /// Reading back to verify.
    Verify,
    /// Downloading a capture's CSV.
    Download,
}

/// Why a program could not be installed or run.
#[derive(Debug, thiserror::Error)]
pub enum InstallError {
    /// The on-brick name breaks the NXT rules.
    #[error("{0}")]
    BadName(String),
    /// Not enough free flash.
    #[error(
        "{program} needs {needed_bytes} bytes but the brick has only {free_bytes} bytes of flash \
         free: delete files to make room, and try again"
    )]
    NoSpace {
        /// The program.
        program: String,
        /// Its size, bytes.
        needed_bytes: usize,
        /// Free flash (plus the old copy it would replace), bytes.
        free_bytes: u64,
    },
    /// The program fits but not with the file it will write (the flight record).
    #[error(
        "{program} ({program_bytes} bytes) and its flight record {file} ({file_bytes} bytes, \
         deploy.flight_recorder_bytes) need {} bytes but the brick has only {free_bytes} bytes \
         of flash free; lower deploy.flight_recorder_bytes, set deploy.flight_recorder = false, \
         or delete files to make room",
        *program_bytes as u64 + u64::from(*file_bytes)
    )]
    NoSpaceForFile {
        /// The program.
        program: String,
        /// Its size, bytes.
        program_bytes: usize,
        /// The file it writes.
        file: String,
        /// The file's size, bytes.
        file_bytes: u32,
        /// Free flash (plus the old copies they would replace), bytes.
        free_bytes: u64,
    },
    /// A step failed on the brick or the link.
    #[error("{step}")]
    Brick {
        /// What was being done.
        step: String,
        /// Why it failed.
        #[source]
        source: BrickError,
    },
    /// The upload failed part way.
    #[error(
        "uploading {program} stopped after {done_bytes} of {total_bytes} bytes; the partial copy \
         {cleanup}. Check the connection and deploy again (it replaces the file)"
    )]
    Upload {
        /// The program.
        program: String,
        /// What became of the copy.
        cleanup: Cleanup,
        /// Bytes acknowledged before it stopped.
        done_bytes: usize,
        /// Its size.
        total_bytes: usize,
        /// Why.
        #[source]
        source: Box<BrickError>,
    },
    /// The copy could not be read back (the link dropped, a reply timed out).
    #[error(
        "{program} was written but could not be read back to verify it; the unverified copy \
         {cleanup}. Check the connection and deploy again"
    )]
    Unverified {
        /// The program.
        program: String,
        /// What became of the copy.
        cleanup: Cleanup,
        /// Why the read-back failed.
        #[source]
        source: Box<BrickError>,
    },
    /// The read-back differs.
    #[error(
        "verification of {program} failed: the copy on the brick differs from the compiled \
         program {detail}; the bad copy {cleanup}. Check the link and deploy again"
    )]
    Mismatch {
        /// The program.
        program: String,
        /// Where it differs.
        detail: String,
        /// What became of the copy.
        cleanup: Cleanup,
    },
    /// The capture was stopped (a signal set [`Capture::stop`]): the program was stopped and its
    /// CSV, with the records so far, left on the brick.
    #[error(
        "{program} was stopped before it finished; the records it logged so far are in \
         {csv_name} on the brick"
    )]
    Interrupted {
        /// The program.
        program: String,
        /// Its CSV on the brick.
        csv_name: String,
    },
    /// A capture program did not finish in time.
    #[error(
        "{program} was still running after {waited_s:.1} s (timeout); nxtbal stopped it. \
         Is the sensor or motor connected?"
    )]
    Timeout {
        /// The program.
        program: String,
        /// How long it waited, s.
        waited_s: f64,
    },
}

/// What became of a copy that was not verified.
#[derive(Debug, Clone, PartialEq, Eq)]
pub enum Cleanup {
    /// It was deleted.
    Deleted,
    /// It was deleted after reconnecting (the old link held it open).
    DeletedAfterReconnect,
    /// It could not be deleted: it remains on the brick under `name`.
    Remains {
        /// Its name on the brick.
        name: String,
        /// Why the DELETE failed.
        error: String,
    },
}

impl std::fmt::Display for Cleanup {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        match self {
            Cleanup::Deleted => f.write_str("was deleted"),
            Cleanup::DeletedAfterReconnect => f.write_str("was deleted after reconnecting"),
            Cleanup::Remains { name, error } => write!(
                f,
                "could not be deleted ({error}): an unverified copy of {name} remains on the brick"
            ),
        }
    }
}

impl InstallError {
    /// The file this error leaves on the brick for the user to deal with: an unverified copy
    /// that could not be deleted, or an interrupted capture's records.
    pub fn left_on_brick(&self) -> Option<&str> {
        match self {
            InstallError::Upload { cleanup, .. }
            | InstallError::Unverified { cleanup, .. }
            | InstallError::Mismatch { cleanup, .. } => match cleanup {
                Cleanup::Remains { name, .. } => Some(name),
                _ => None,
            },
            InstallError::Interrupted { csv_name, .. } => Some(csv_name),
            _ => None,
        }
    }
}

fn brick_step(step: impl Into<String>) -> impl FnOnce(BrickError) -> InstallError {
    let step = step.into();
    move |source| InstallError::Brick { step, source }
}

/// DELETEs tried after reconnecting while the file is still busy, 100 ms apart.
const REDELETE_ATTEMPTS: usize = 5;

/// Installs `rxe` as `name` with no way to reconnect; see [`install_reconnecting`].
pub fn install(
    brick: &mut Brick,
    name: &str,
    rxe: &[u8],
    progress: &mut dyn FnMut(Phase, usize, usize),
) -> Result<Installed, InstallError> {
    install_reconnecting(brick, name, rxe, progress, &mut || None)
}

/// Deletes a copy of `name` that was not verified, reconnecting once (`reconnect`) if the link
/// dropped or the file is busy: a handle this session cannot name holds it open (an OPEN READ
/// reply cut short before its handle byte), and a brick closes a host's handles when its link
/// goes (the firmware on a USB disconnect, the served virtual brick when a session ends).
/// Says what happened, for the error message.
fn remove_unverified(
    brick: &mut Brick,
    name: &str,
    reconnect: &mut dyn FnMut() -> Option<Brick>,
) -> Cleanup {
    let gone = |r: Result<(), BrickError>| match r {
        Ok(()) => Ok(()),
        Err(e) if e.status() == Some(BrickStatus::FileNotFound) => Ok(()),
        Err(e) => Err(e),
    };
    let err = match gone(brick.delete(name)) {
        Ok(()) => return Cleanup::Deleted,
        Err(e) => e,
    };
    if matches!(err, BrickError::Transport(_)) || err.status() == Some(BrickStatus::FileBusy) {
        // The old link goes first: a USB brick takes one host at a time, and its end is what
        // closes the handle this session cannot name.
        let old = std::mem::replace(brick, Brick::new(Box::new(Unplugged(brick.describe()))));
        drop(old);
        if let Some(fresh) = reconnect() {
            *brick = fresh;
            // The old session's end may reach the brick after the new one's first request.
            for attempt in 0..REDELETE_ATTEMPTS {
                match gone(brick.delete(name)) {
                    Ok(()) => return Cleanup::DeletedAfterReconnect,
                    Err(e) if e.status() == Some(BrickStatus::FileBusy) => {
                        if attempt + 1 < REDELETE_ATTEMPTS {
                            std::thread::sleep(std::time::Duration::from_millis(100));
                        }
                    }
                    Err(_) => break,
                }
            }
        }
    }
    Cleanup::Remains {
        name: name.to_string(),
        error: err.to_string(),
    }
}

/// Installs `rxe` as `name`: checks the name, checks free flash (counting the copy it replaces),
/// uploads, reads back and compares. `progress(phase, done_bytes, total_bytes)` follows both
/// transfers. On any failure after the first byte is written, the copy is deleted (reconnecting
/// once with `reconnect` if the link dropped or the copy is busy: the old link is closed first,
/// so after such a failure `brick` is the new link, or a closed one when `reconnect` gave none);
/// if it cannot be, the error says that an unverified copy remains and how to remove it.
pub fn install_reconnecting(
    brick: &mut Brick,
    name: &str,
    rxe: &[u8],
    progress: &mut dyn FnMut(Phase, usize, usize),
    reconnect: &mut dyn FnMut() -> Option<Brick>,
) -> Result<Installed, InstallError> {
    install_with_room(brick, name, rxe, None, progress, reconnect)
}

/// The size of `name` on the brick, 0 when it is not there.
fn size_on_brick(brick: &mut Brick, name: &str) -> Result<u64, InstallError> {
    match brick.list_files(name) {
        Ok(files) => Ok(files
            .iter()
            .find(|f| f.name.eq_ignore_ascii_case(name))
            .map_or(0, |f| u64::from(f.size_bytes))),
        Err(e) if e.status() == Some(BrickStatus::FileNotFound) => Ok(0),
        Err(e) => Err(brick_step(format!("looking for an old {name}"))(e)),
    }
}

/// [`install_reconnecting`], checking also that `file` (a name and its size: the flight record
/// the program creates when it starts, replacing an old copy) fits beside the program.
pub fn install_with_room(
    brick: &mut Brick,
    name: &str,
    rxe: &[u8],
    file: Option<(&str, u32)>,
    progress: &mut dyn FnMut(Phase, usize, usize),
    reconnect: &mut dyn FnMut() -> Option<Brick>,
) -> Result<Installed, InstallError> {
    super::check_program_name(name).map_err(InstallError::BadName)?;
    let info = brick
        .device_info()
        .map_err(brick_step("reading the free flash (GET DEVICE INFO)"))?;
    let old_bytes = size_on_brick(brick, name)?;
    let free = u64::from(info.free_flash_bytes) + old_bytes;
    if rxe.len() as u64 > free {
        return Err(InstallError::NoSpace {
            program: name.into(),
            needed_bytes: rxe.len(),
            free_bytes: free,
        });
    }
    if let Some((file, file_bytes)) = file {
        let free = free + size_on_brick(brick, file)?;
        if rxe.len() as u64 + u64::from(file_bytes) > free {
            return Err(InstallError::NoSpaceForFile {
                program: name.into(),
                program_bytes: rxe.len(),
                file: file.into(),
                file_bytes,
                free_bytes: free,
            });
        }
    }
    let mut done_bytes = 0;
    let uploaded = brick.upload(name, rxe, &mut |done, total| {
        done_bytes = done;
        progress(Phase::Upload, done, total);
    });
    if let Err(source) = uploaded {
        return Err(InstallError::Upload {
            program: name.into(),
            cleanup: remove_unverified(brick, name, reconnect),
            done_bytes,
            total_bytes: rxe.len(),
            source: Box::new(source),
        });
    }
    let back = match brick.download(name, &mut |done, total| {
        progress(Phase::Verify, done, total)
    }) {
        Ok(back) => back,
        Err(source) => {
            return Err(InstallError::Unverified {
                program: name.into(),
                cleanup: remove_unverified(brick, name, reconnect),
                source: Box::new(source),
            })
        }
    };
    if back != rxe {
        let detail = match back.iter().zip(rxe).position(|(a, b)| a != b) {
            Some(i) => format!("at byte {i}"),
            None => format!("in length ({} bytes, expected {})", back.len(), rxe.len()),
        };
        let cleanup = remove_unverified(brick, name, reconnect);
        return Err(InstallError::Mismatch {
            program: name.into(),
            detail,
            cleanup,
        });
    }
    Ok(Installed {
        program: name.into(),
        bytes: rxe.len(),
        verified: true,
        free_flash_before_bytes: info.free_flash_bytes,
    })
}

/// A logging program to run on the brick.
#[derive(Debug, Clone)]
pub struct Capture<'a> {
    /// Its name on the brick (e.g. `nxtbal_gyro.rxe`).
    pub program: &'a str,
    /// The compiled program.
    pub rxe: &'a [u8],
    /// The CSV it writes on the brick.
    pub csv_name: &'a str,
    /// Longest time to wait for it to finish, s.
    pub timeout_s: f64,
    /// Time between GET CURRENT PROGRAM NAME polls, s.
    pub poll_period_s: f64,
    /// Set by a signal handler (Ctrl-C, SIGTERM, SIGHUP): checked at every poll; when set, the
    /// program is stopped and the capture ends with [`InstallError::Interrupted`].
    pub stop: Option<&'a std::sync::atomic::AtomicBool>,
}

/// Installs and runs `capture`, waits on `clock` until the brick reports no active program
/// (status 0xEC) or the timeout passes, downloads the CSV, and deletes the program and the CSV
/// from the brick. Returns the CSV's bytes.
pub fn run_capture(
    brick: &mut Brick,
    clock: &dyn Clock,
    capture: &Capture<'_>,
    progress: &mut dyn FnMut(Phase, usize, usize),
) -> Result<Vec<u8>, InstallError> {
    if let Some(problem) = super::brick_name_problem(capture.csv_name) {
        return Err(InstallError::BadName(format!(
            "{:?} cannot be a file name on the NXT: {problem}",
            capture.csv_name
        )));
    }
    install(brick, capture.program, capture.rxe, progress)?;
    let result = run_and_fetch(brick, clock, capture, progress);
    if result.is_err() {
        // Whatever ended it (a signal, the timeout, a link fault), the program must not go on.
        let _ = brick.stop_program();
    }
    // Clean up whatever happened; the first error wins. A stopped capture keeps its records.
    let _ = brick.delete(capture.program);
    if !matches!(result, Err(InstallError::Interrupted { .. })) {
        let _ = brick.delete(capture.csv_name);
    }
    result
}

fn run_and_fetch(
    brick: &mut Brick,
    clock: &dyn Clock,
    capture: &Capture<'_>,
    progress: &mut dyn FnMut(Phase, usize, usize),
) -> Result<Vec<u8>, InstallError> {
    match brick.delete(capture.csv_name) {
        Ok(()) => {}
        Err(e) if e.status() == Some(BrickStatus::FileNotFound) => {}
        Err(e) => {
            return Err(brick_step(format!("deleting an old {}", capture.csv_name))(
                e,
            ))
        }
    }
    brick
        .start_program(capture.program)
        .map_err(brick_step(format!("starting {}", capture.program)))?;
    let start_s = clock.now_s();
    let poll_s = capture.poll_period_s.max(0.001);
    loop {
        let running = brick
            .current_program_name()
            .map_err(brick_step("asking which program runs"))?;
        if running.is_none() {
            break;
        }
        if capture
            .stop
            .is_some_and(|s| s.load(std::sync::atomic::Ordering::SeqCst))
        {
            let _ = brick.stop_program();
            return Err(InstallError::Interrupted {
                program: capture.program.into(),
                csv_name: capture.csv_name.into(),
            });
        }
        let waited_s = clock.now_s() - start_s;
        if waited_s >= capture.timeout_s {
            let _ = brick.stop_program();
            return Err(InstallError::Timeout {
                program: capture.program.into(),
                waited_s,
            });
        }
        clock.sleep_until_s(clock.now_s() + poll_s);
    }
    brick
        .download(capture.csv_name, &mut |done, total| {
            progress(Phase::Download, done, total)
        })
        .map_err(brick_step(format!(
            "downloading {} (did the program write it?)",
            capture.csv_name
        )))
}

/// A CSV line that is not two integers.
#[derive(Debug, Clone, PartialEq, Eq, thiserror::Error)]
#[error(
    "line {line} of the brick's CSV is \"{}\", not two whole numbers separated by a comma",
    crate::nxt::brick::printable(.text)
)]
pub struct CsvError {
    /// 1-based line number.
    pub line: usize,
    /// The line.
    pub text: String,
}

/// Parses `a,b` integer lines (CR LF or LF; blank lines and a trailing NUL padding ignored).
pub fn parse_pairs(csv: &[u8]) -> Result<Vec<(i64, i64)>, CsvError> {
    let text = String::from_utf8_lossy(csv);
    let mut out = Vec::new();
    for (i, raw) in text.lines().enumerate() {
        let line = raw.trim_matches(|c: char| c.is_whitespace() || c == '\0');
        if line.is_empty() {
            continue;
        }
        let bad = || CsvError {
            line: i + 1,
            text: raw.chars().take(80).collect(),
        };
        let (a, b) = line.split_once(',').ok_or_else(bad)?;
        let a = a.trim().parse().map_err(|_| bad())?;
        let b = b.trim().parse().map_err(|_| bad())?;
        out.push((a, b));
    }
    Ok(out)
}

/// One on-brick gyro reading.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub struct GyroIdleSample {
    /// Brick tick since the first reading, ms.
    pub tick_ms: i64,
    /// Raw HiTechnic gyro value, counts.
    pub raw_counts: i64,
}

/// One on-brick motor test record.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub struct MotorTestSample {
    /// Brick tick since the start, ms.
    pub tick_ms: i64,
    /// Encoder rotation count, deg.
    pub rotation_deg: i64,
}

/// Parses the gyro logger's CSV.
pub fn parse_gyro_idle_csv(csv: &[u8]) -> Result<Vec<GyroIdleSample>, CsvError> {
    Ok(parse_pairs(csv)?
        .into_iter()
        .map(|(tick_ms, raw_counts)| GyroIdleSample {
            tick_ms,
            raw_counts,
        })
        .collect())
}

/// Parses the motor test's CSV.
pub fn parse_motor_test_csv(csv: &[u8]) -> Result<Vec<MotorTestSample>, CsvError> {
    Ok(parse_pairs(csv)?
        .into_iter()
        .map(|(tick_ms, rotation_deg)| MotorTestSample {
            tick_ms,
            rotation_deg,
        })
        .collect())
}

/// Parses the DC identification's log (`dt_ms,drot_deg` differences from the previous line,
/// the first from tick 0 and count 0) into absolute samples.
pub fn parse_motor_test_dc_csv(csv: &[u8]) -> Result<Vec<MotorTestSample>, CsvError> {
    let (mut tick_ms, mut rotation_deg) = (0i64, 0i64);
    Ok(parse_pairs(csv)?
        .into_iter()
        .map(|(dt, drot)| {
            tick_ms += dt;
            rotation_deg += drot;
            MotorTestSample {
                tick_ms,
                rotation_deg,
            }
        })
        .collect())
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::virtual_brick::{BrickSettings, VirtualBrick};

    /// The seed file's virtual brick (the firmware's defaults) with `flash_bytes` of flash.
    fn virtual_brick(flash_bytes: u32) -> VirtualBrick {
        let settings = BrickSettings {
            flash_bytes,
            ..BrickSettings::default()
        };
        VirtualBrick::from_settings(&settings, settings.first_order_motors())
    }

    fn rxe(len: usize) -> Vec<u8> {
        let mut b = b"MindstormsNXT\0\x00\x06".to_vec();
        b.extend((0..len.saturating_sub(16)).map(|i| (i * 7 % 251) as u8));
        b
    }

    #[test]
    fn installs_and_verifies_on_the_virtual_brick() {
        let vb = virtual_brick(BrickSettings::default().flash_bytes);
        let fw = vb.shared();
        let mut brick = Brick::new(Box::new(vb));
        let program = rxe(3000);
        let mut last = (Phase::Upload, 0, 0);
        let done = install(&mut brick, "nxtbal.rxe", &program, &mut |p, d, t| {
            last = (p, d, t)
        })
        .unwrap();
        assert!(done.verified);
        assert_eq!(done.bytes, 3000);
        assert_eq!(last, (Phase::Verify, 3000, 3000));
        assert_eq!(
            fw.lock().unwrap().flash().contents("nxtbal.rxe").unwrap(),
            &program[..]
        );
        // Again over the old copy: its space counts as free.
        install(&mut brick, "nxtbal.rxe", &program, &mut |_, _, _| {}).unwrap();
    }

    #[test]
    fn refuses_bad_names_and_full_flash_before_writing() {
        let vb = virtual_brick(2000);
        let fw = vb.shared();
        let mut brick = Brick::new(Box::new(vb));
        let e = install(
            &mut brick,
            "a_very_long_name_x.rxe",
            &rxe(100),
            &mut |_, _, _| {},
        )
        .unwrap_err();
        assert!(e.to_string().contains("19 characters"), "{e}");
        let e = install(&mut brick, "big.rxe", &rxe(3000), &mut |_, _, _| {}).unwrap_err();
        let msg = e.to_string();
        assert!(
            msg.contains("needs 3000 bytes") && msg.contains("only 2000 bytes"),
            "{msg}"
        );
        assert!(fw.lock().unwrap().flash().contents("big.rxe").is_none());
        // The program fits, its flight record beside it does not: refused before writing.
        let e = install_with_room(
            &mut brick,
            "fits.rxe",
            &rxe(1000),
            Some(("nxtbal_flight.dat", 1024)),
            &mut |_, _, _| {},
            &mut || None,
        )
        .unwrap_err();
        let msg = e.to_string();
        assert!(
            msg.contains("deploy.flight_recorder_bytes") && msg.contains("need 2024 bytes"),
            "{msg}"
        );
        assert!(fw.lock().unwrap().flash().contents("fits.rxe").is_none());
        install_with_room(
            &mut brick,
            "fits.rxe",
            &rxe(1000),
            Some(("nxtbal_flight.dat", 512)),
            &mut |_, _, _| {},
            &mut || None,
        )
        .unwrap();
    }

    #[test]
    fn parses_brick_csvs() {
        let rows = parse_gyro_idle_csv(b"0,600\r\n20,601\r\n40,-1\r\n\0\0").unwrap();
        assert_eq!(rows.len(), 3);
        assert_eq!(
            rows[2],
            GyroIdleSample {
                tick_ms: 40,
                raw_counts: -1
            }
        );
        let e = parse_motor_test_csv(b"0,0\nnot,a number\n").unwrap_err();
        assert_eq!(e.line, 2);
    }
}
