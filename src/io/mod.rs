//! Files a person can open: the config, CSV records, result files. Outputs are written
//! atomically (a temporary file, then a rename), so a crash never leaves half a file.

pub mod log;
pub mod names;

use std::io::Write;
use std::path::Path;

/// Writes `bytes` to `path` atomically: a temporary file beside it (`.NAME.tmpPID-RANDOM`,
/// created exclusively by [`tempfile`], so nothing waiting at that name is followed), synced,
/// then renamed over `path`. A regular file it replaces keeps its mode (a 0600 file stays 0600).
/// `path` itself is replaced, not written through: a caller that must keep a symlink resolves it
/// first (`config::edit` does).
pub fn write_atomic(path: &Path, bytes: &[u8]) -> std::io::Result<()> {
    let dir = path.parent().filter(|p| !p.as_os_str().is_empty());
    if let Some(dir) = dir {
        std::fs::create_dir_all(dir)?;
    }
    let name = path
        .file_name()
        .ok_or_else(|| std::io::Error::new(std::io::ErrorKind::InvalidInput, "no file name"))?;
    let dir = dir.unwrap_or(Path::new("."));
    remove_stale_temps(dir);
    let mut prefix = std::ffi::OsString::from(".");
    prefix.push(name);
    prefix.push(format!(".tmp{}-", std::process::id()));
    let mut builder = tempfile::Builder::new();
    builder.prefix(&prefix).rand_bytes(8);
    // tempfile creates 0600; a new output gets the mode a plain create gives (0666 less the umask).
    #[cfg(unix)]
    builder.permissions(std::os::unix::fs::PermissionsExt::from_mode(0o666));
    // Dropped on an error before the rename, the temporary file is removed.
    let mut tmp = builder.tempfile_in(dir)?;
    if let Ok(old) = std::fs::symlink_metadata(path)
        && old.is_file()
    {
        tmp.as_file().set_permissions(old.permissions())?;
    }
    tmp.write_all(bytes)?;
    tmp.as_file().sync_all()?;
    tmp.persist(path).map(drop).map_err(|e| e.error)
}

/// The process id in a temporary file name of [`write_atomic`] (`.NAME.tmpPID-RANDOM`).
fn temp_owner(file_name: &str) -> Option<u32> {
    let rest = file_name.strip_prefix('.')?;
    let (_, tail) = rest.rsplit_once(".tmp")?;
    let (pid, random) = tail.split_once('-')?;
    let random_ok = !random.is_empty() && random.chars().all(|c| c.is_ascii_alphanumeric());
    random_ok.then(|| pid.parse().ok()).flatten()
}

/// Removes temporary files that an interrupted [`write_atomic`] (e.g. `kill -9`) left in `dir`:
/// those of processes that no longer run (on systems without `/proc`: older than an hour).
/// Another running process's temporary files are left alone. Best effort.
pub fn remove_stale_temps(dir: &Path) {
    let Ok(entries) = std::fs::read_dir(dir) else {
        return;
    };
    let have_proc = Path::new("/proc/self").exists();
    for entry in entries.flatten().take(100_000) {
        let name = entry.file_name();
        let Some(pid) = name.to_str().and_then(temp_owner) else {
            continue;
        };
        let stale = if pid == std::process::id() {
            false
        } else if have_proc {
            !Path::new(&format!("/proc/{pid}")).exists()
        } else {
            entry
                .metadata()
                .and_then(|m| m.modified())
                .ok()
                .and_then(|t| t.elapsed().ok())
                .is_some_and(|age| age.as_secs() > 3600)
        };
        if stale && entry.file_type().is_ok_and(|t| t.is_file()) {
            let _ = std::fs::remove_file(entry.path());
        }
    }
}

/// Largest input file read (a config, a file for `brick push`), bytes.
pub const MAX_INPUT_FILE_BYTES: u64 = 1 << 20;

/// Reads an input file that must be a regular file of at most `max_bytes`: a device such as
/// `/dev/zero`, a FIFO or a folder is refused at once, and so is a file too big, with an error
/// that says which limit it broke.
pub fn read_input_file(path: &Path, max_bytes: u64) -> std::io::Result<Vec<u8>> {
    use std::io::{Error, ErrorKind, Read};
    let meta = std::fs::metadata(path)?;
    if !meta.is_file() {
        return Err(Error::new(
            ErrorKind::InvalidInput,
            format!(
                "{} is not a regular file (a device, pipe or folder); give a file",
                path.display()
            ),
        ));
    }
    let too_big = |len: u64| {
        Error::new(
            ErrorKind::InvalidInput,
            format!(
                "{} is {len} bytes or more, above the limit of {max_bytes} bytes",
                path.display()
            ),
        )
    };
    if meta.len() > max_bytes {
        return Err(too_big(meta.len()));
    }
    let mut bytes = Vec::new();
    std::fs::File::open(path)?
        .take(max_bytes + 1)
        .read_to_end(&mut bytes)?;
    if bytes.len() as u64 > max_bytes {
        return Err(too_big(bytes.len() as u64));
    }
    Ok(bytes)
}

/// A sink that can be cut back to a length (a file: [`std::fs::File::set_len`]).
pub trait Truncate: std::io::Write {
    /// Cuts the sink back to `len` bytes, dropping what was written after.
    fn truncate_to(&mut self, len: u64) -> std::io::Result<()>;
}

impl Truncate for std::fs::File {
    fn truncate_to(&mut self, len: u64) -> std::io::Result<()> {
        use std::io::{Seek, SeekFrom};
        self.set_len(len)?;
        self.seek(SeekFrom::Start(len)).map(|_| ())
    }
}

/// A CSV file written record by record, each whole record written and flushed before the next,
/// so a fault keeps what was captured: when a write fails (the disk is full), the file is cut
/// back to the last whole record and the error says so. It never ends in a cut-off row.
pub struct CsvAppender<W: Truncate> {
    out: W,
    encoder: csv::Writer<Vec<u8>>,
    /// Bytes of whole records (and the header) in `out`.
    committed: u64,
    records: usize,
}

impl CsvAppender<std::fs::File> {
    /// Creates (or truncates) the file at `path`.
    pub fn create(path: &Path) -> std::io::Result<CsvAppender<std::fs::File>> {
        Ok(CsvAppender::new(std::fs::File::create(path)?))
    }
}

impl<W: Truncate> CsvAppender<W> {
    /// Writes CSV records (with a header from the first record's field names) to `out`.
    pub fn new(out: W) -> CsvAppender<W> {
        CsvAppender {
            out,
            encoder: csv::Writer::from_writer(Vec::new()),
            committed: 0,
            records: 0,
        }
    }

    /// Whole records written.
    pub fn records(&self) -> usize {
        self.records
    }

    /// Appends one record (after the header, the first time).
    pub fn push<T: serde::Serialize>(&mut self, record: &T) -> std::io::Result<()> {
        self.encoder
            .serialize(record)
            .map_err(std::io::Error::other)?;
        self.encoder.flush()?;
        let encoder = std::mem::replace(
            &mut self.encoder,
            csv::WriterBuilder::new()
                .has_headers(false)
                .from_writer(Vec::new()),
        );
        let bytes = encoder.into_inner().map_err(|e| e.into_error())?;
        let written = self.out.write_all(&bytes).and_then(|()| self.out.flush());
        if let Err(e) = written {
            let cut = self.out.truncate_to(self.committed);
            let kept = self.records;
            let what = match cut {
                Ok(()) => {
                    format!("the file was cut back to its last whole record ({kept} records)")
                }
                Err(c) => format!("cutting the file back to its last whole record failed too: {c}"),
            };
            return Err(std::io::Error::new(e.kind(), format!("{e}; {what}")));
        }
        self.committed += bytes.len() as u64;
        self.records += 1;
        Ok(())
    }
}

/// Serialises `rows` as CSV (with a header from the field names) and writes it atomically.
pub fn write_csv<T: serde::Serialize>(path: &Path, rows: &[T]) -> anyhow::Result<()> {
    let mut w = csv::Writer::from_writer(Vec::new());
    for row in rows {
        w.serialize(row)?;
    }
    let bytes = w.into_inner().map_err(|e| anyhow::anyhow!("{e}"))?;
    write_atomic(path, &bytes)?;
    Ok(())
}

/// SHA-256 of `bytes`, as 64 lowercase hex digits: how nxtbal names the exact contents of a
/// config, a result file or an uploaded program.
pub fn sha256_hex(bytes: &[u8]) -> String {
    use sha2::Digest;
    sha2::Sha256::digest(bytes)
        .iter()
        .map(|b| format!("{b:02x}"))
        .collect()
}

/// The ISO 8601 form of timestamps in records and generated files, `2026-12-12T13:20:41Z`.
const ISO_UTC: &str = "%Y-%m-%dT%H:%M:%SZ";
/// The compact form for folder names, `20261212-132041`.
const COMPACT_UTC: &str = "%Y%m%d-%H%M%S";

/// Now, as `2026-12-12T13:20:41Z`.
pub fn utc_now_iso() -> String {
    jiff::Timestamp::now().strftime(ISO_UTC).to_string()
}

/// Now, as `20261212-132041` (for folder names).
pub fn utc_now_compact() -> String {
    jiff::Timestamp::now().strftime(COMPACT_UTC).to_string()
}

#[cfg(test)]
mod tests {
    use super::*;

    /// A sink that takes `room` bytes, then writes part of a buffer and fails (a full disk).
    struct FullDisk {
        data: Vec<u8>,
        room: usize,
    }

    impl std::io::Write for FullDisk {
        fn write(&mut self, buf: &[u8]) -> std::io::Result<usize> {
            let n = buf.len().min(self.room - self.data.len());
            if n == 0 {
                return Err(std::io::Error::new(
                    std::io::ErrorKind::StorageFull,
                    "no space left on device",
                ));
            }
            self.data.extend_from_slice(&buf[..n]);
            Ok(n)
        }
        fn flush(&mut self) -> std::io::Result<()> {
            Ok(())
        }
    }

    impl Truncate for FullDisk {
        fn truncate_to(&mut self, len: u64) -> std::io::Result<()> {
            self.data.truncate(len as usize);
            Ok(())
        }
    }

    #[derive(serde::Serialize)]
    struct Row {
        t_s: f64,
        value: i64,
    }

    #[test]
    fn a_full_disk_leaves_only_whole_records() {
        // "t_s,value\n" is 10 bytes, each row "k.5,-12345\n" 11: room for the header, 3 rows and
        // half a fourth.
        let mut csv = CsvAppender::new(FullDisk {
            data: Vec::new(),
            room: 10 + 3 * 11 + 5,
        });
        let mut err = None;
        for k in 0..10 {
            if let Err(e) = csv.push(&Row {
                t_s: k as f64 + 0.5,
                value: -12345,
            }) {
                err = Some(e);
                break;
            }
        }
        let err = err.expect("the disk fills");
        assert!(
            err.to_string()
                .contains("cut back to its last whole record (3 records)"),
            "{err}"
        );
        assert_eq!(csv.records(), 3);
        let text = String::from_utf8(csv.out.data.clone()).unwrap();
        assert_eq!(text, "t_s,value\n0.5,-12345\n1.5,-12345\n2.5,-12345\n");
    }

    #[test]
    fn stale_temp_files_go_and_live_ones_stay() {
        let dir = tempfile::tempdir().unwrap();
        // pid_max is at most 2^22, so this process cannot exist.
        let dead = dir.path().join(".run.csv.tmp99999999-a1B2c3D4");
        let live = dir
            .path()
            .join(format!(".run.csv.tmp{}-Zz09yY18", std::process::id()));
        let other = dir.path().join(".notes.tmp-not-ours");
        for p in [&dead, &live, &other] {
            std::fs::write(p, b"x").unwrap();
        }
        write_atomic(&dir.path().join("result.json"), b"{}").unwrap();
        assert!(!dead.exists());
        assert!(live.exists() && other.exists());
    }

    #[test]
    fn input_files_must_be_regular_and_small() {
        let started = std::time::Instant::now();
        let e = read_input_file(Path::new("/dev/zero"), MAX_INPUT_FILE_BYTES).unwrap_err();
        assert!(e.to_string().contains("not a regular file"), "{e}");
        assert!(started.elapsed() < std::time::Duration::from_secs(1));
        let dir = tempfile::tempdir().unwrap();
        let e = read_input_file(dir.path(), 10).unwrap_err();
        assert!(e.to_string().contains("not a regular file"), "{e}");
        let big = dir.path().join("big.bin");
        std::fs::write(&big, [0u8; 11]).unwrap();
        let e = read_input_file(&big, 10).unwrap_err();
        assert!(e.to_string().contains("above the limit of 10 bytes"), "{e}");
        assert_eq!(read_input_file(&big, 11).unwrap().len(), 11);
    }

    #[test]
    fn sha256_hex_is_the_standard_digest() {
        // FIPS 180-2, appendix B.1: SHA-256("abc").
        assert_eq!(
            sha256_hex(b"abc"),
            "ba7816bf8f01cfea414140de5dae2223b00361a396177a9cb410ff61f20015ad"
        );
    }

    #[test]
    fn timestamps_are_utc_in_both_forms() {
        let at = |unix_s: i64, format: &str| {
            jiff::Timestamp::from_second(unix_s)
                .unwrap()
                .strftime(format)
                .to_string()
        };
        assert_eq!(at(0, ISO_UTC), "1970-01-01T00:00:00Z");
        // 2000-02-29 12:34:56 UTC = 951827696
        assert_eq!(at(951_827_696, ISO_UTC), "2000-02-29T12:34:56Z");
        // 2026-12-12 00:00:00 UTC = 1797033600
        assert_eq!(at(1_797_033_600, COMPACT_UTC), "20261212-000000");
        let now = utc_now_iso();
        assert_eq!(
            (now.len(), &now[10..11], &now[19..]),
            (20, "T", "Z"),
            "{now}"
        );
        assert_eq!(utc_now_compact().len(), 15);
    }

    #[cfg(unix)]
    #[test]
    fn atomic_write_gives_a_new_file_the_umask_mode_and_keeps_an_old_one() {
        use std::os::unix::fs::PermissionsExt;
        let dir = tempfile::tempdir().unwrap();
        // What a plain create gives under this process's umask.
        let plain = dir.path().join("plain.txt");
        std::fs::write(&plain, b"x").unwrap();
        let umask_mode = std::fs::metadata(&plain).unwrap().permissions().mode() & 0o777;
        let p = dir.path().join("new.txt");
        write_atomic(&p, b"one").unwrap();
        let mode = |p: &Path| std::fs::metadata(p).unwrap().permissions().mode() & 0o777;
        assert_eq!(mode(&p), umask_mode);
        std::fs::set_permissions(&p, std::fs::Permissions::from_mode(0o600)).unwrap();
        write_atomic(&p, b"two").unwrap();
        assert_eq!(mode(&p), 0o600);
        assert_eq!(std::fs::read(&p).unwrap(), b"two");
    }

    #[test]
    fn atomic_write_replaces_and_leaves_no_temp() {
        let dir = tempfile::tempdir().unwrap();
        let p = dir.path().join("a.txt");
        write_atomic(&p, b"one").unwrap();
        write_atomic(&p, b"two").unwrap();
        assert_eq!(std::fs::read(&p).unwrap(), b"two");
        assert_eq!(std::fs::read_dir(dir.path()).unwrap().count(), 1);
    }
}
