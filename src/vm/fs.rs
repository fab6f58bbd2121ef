//! The brick's flash file system as the firmware's loader presents it: NXT name rules, a table of
//! 16 handles, a capacity, linear files for programs, and the write semantics of §3.1.
//!
//! It lives in memory only: nothing here touches the host's file system.

use crate::nxt::protocol::BrickStatus;

/// A loader status: the brick's own status byte ([`BrickStatus`]), which the loader answers a
/// client with and a program's file calls get as the high byte of their result word.
pub type Status = BrickStatus;

/// Success.
pub const OK: Status = BrickStatus::Success;
/// No more handles.
pub const NO_MORE_HANDLES: Status = BrickStatus::NoMoreHandles;
/// No space.
pub const NO_SPACE: Status = BrickStatus::NoSpace;
/// No more files: the file table is full (`NOMOREFILES`, 0x8300 in firmware 1.29's
/// `modules.h`, of which the loader replies with the high byte).
pub const NO_MORE_FILES: Status = BrickStatus::NoMoreFiles;
/// End of file expected: a write past the declared size (`d_loader.c` dLoaderWriteData).
pub const EOF_EXPECTED: Status = BrickStatus::EndOfFileExpected;
/// End of file.
pub const END_OF_FILE: Status = BrickStatus::EndOfFile;
/// File not found (also "no more files" for FIND NEXT).
pub const FILE_NOT_FOUND: Status = BrickStatus::FileNotFound;
/// Handle already closed.
pub const HANDLE_CLOSED: Status = BrickStatus::HandleAlreadyClosed;
/// Append not possible: not a data file (`d_loader.c` dLoaderOpenAppend).
pub const APPEND_NOT_POSSIBLE: Status = BrickStatus::AppendNotPossible;
/// File is full: a data file with no room left to append (`d_loader.c` dLoaderOpenAppend).
pub const FILE_FULL: Status = BrickStatus::FileFull;
/// File exists.
pub const FILE_EXISTS: Status = BrickStatus::FileExists;
/// Illegal file name.
pub const ILLEGAL_NAME: Status = BrickStatus::IllegalFileName;
/// Illegal handle.
pub const ILLEGAL_HANDLE: Status = BrickStatus::IllegalHandle;
/// File is busy (open elsewhere).
pub const FILE_BUSY: Status = BrickStatus::FileBusy;

/// The word a program's file call gets: the loader's status in the high byte (`modules.h`:
/// `SUCCESS` 0x0000, `FILENOTFOUND` 0x8700, ...), the handle's byte below it being the call's
/// own output.
pub fn loader_word(status: Status) -> u16 {
    u16::from(status.code()) << 8
}

/// How many handles the firmware has.
pub const MAX_HANDLES: usize = 16;

/// Most files the flash holds at once: LEGO firmware 1.29's `MAX_FILES` (`d_loader.c`,
/// `FILETABLE_SIZE - 1`, with `FILETABLE_SIZE = (2 * SECTORSIZE) / 4` = 128 pointers in
/// `d_loader.h`; the last entry holds the file-system version). `dLoaderAvailFileNo` refuses a
/// new file with `NOMOREFILES` when the table's last file slot (less one per non-data file still
/// being written) is taken; a file being written counts here from its OPEN WRITE, so the rule
/// is the same: at most 127 files, those being written included.
pub const MAX_FILES: usize = 127;

/// The longest file name, characters (a 20-byte field with its NUL).
pub const MAX_NAME_LEN: usize = 19;

/// Whether `name` is a legal NXT file name: 1..=19 printable ASCII characters (spaces allowed),
/// no wildcards or path separators.
pub fn legal_name(name: &str) -> bool {
    !name.is_empty()
        && name.len() <= MAX_NAME_LEN
        && name
            .bytes()
            .all(|b| (0x20..0x7f).contains(&b) && !b"*?/\\:\"<>|".contains(&b))
}

/// Programs must be contiguous in flash: these extensions are always written linear.
fn is_linear_kind(name: &str) -> bool {
    let lower = name.to_ascii_lowercase();
    [".rxe", ".sys", ".rtm"].iter().any(|e| lower.contains(e))
}

#[derive(Debug, Clone, Copy, PartialEq, Eq)]
enum Kind {
    Normal,
    Linear,
    Data,
}

#[derive(Debug, Clone)]
struct File {
    name: String,
    data: Vec<u8>,
    /// Bytes reserved in flash (the declared size).
    reserved: usize,
    kind: Kind,
}

#[derive(Debug, Clone)]
enum Handle {
    Read {
        file: usize,
        pos: usize,
    },
    Write {
        file: usize,
        declared: usize,
        kind: Kind,
    },
    Find {
        pattern: String,
        next: usize,
    },
    /// Held for a program whose file is not on this flash ([`Flash::hold_handle`]).
    Held,
}

/// A file found by FIND FIRST / FIND NEXT.
#[derive(Debug, Clone, PartialEq, Eq)]
pub struct Found {
    /// The handle to pass to FIND NEXT and CLOSE.
    pub handle: u8,
    /// The file name.
    pub name: String,
    /// Its size, bytes.
    pub size: u32,
}

/// The flash and its handle table.
#[derive(Debug, Clone)]
pub struct Flash {
    capacity: usize,
    files: Vec<Option<File>>,
    handles: [Option<Handle>; MAX_HANDLES],
}

impl Flash {
    /// An empty flash of `capacity` bytes.
    pub fn new(capacity: usize) -> Flash {
        Flash {
            capacity,
            files: Vec::new(),
            handles: Default::default(),
        }
    }

    /// Bytes of flash not reserved by any file.
    pub fn free_bytes(&self) -> usize {
        let used: usize = self.files.iter().flatten().map(|f| f.reserved).sum();
        self.capacity.saturating_sub(used)
    }

    fn find(&self, name: &str) -> Option<usize> {
        self.files.iter().position(|f| {
            f.as_ref()
                .is_some_and(|f| f.name.eq_ignore_ascii_case(name))
        })
    }

    fn is_open(&self, file: usize) -> bool {
        self.handles.iter().flatten().any(|h| match h {
            Handle::Read { file: f, .. } | Handle::Write { file: f, .. } => *f == file,
            Handle::Find { .. } | Handle::Held => false,
        })
    }

    fn is_writing(&self, file: usize) -> bool {
        self.handles
            .iter()
            .flatten()
            .any(|h| matches!(h, Handle::Write { file: f, .. } if *f == file))
    }

    /// Puts a new file in the first free slot, so create/delete churn reuses slots instead of
    /// growing the table (and every lookup's time) without bound.
    fn store(&mut self, file: File) -> usize {
        match self.files.iter().position(Option::is_none) {
            Some(i) => {
                self.files[i] = Some(file);
                i
            }
            None => {
                self.files.push(Some(file));
                self.files.len() - 1
            }
        }
    }

    /// Files on the flash, those being written included.
    pub fn file_count(&self) -> usize {
        self.files.iter().flatten().count()
    }

    /// Slots in the file table, used or free (for tests: churn must not grow it).
    pub fn file_slots(&self) -> usize {
        self.files.len()
    }

    fn alloc_handle(&mut self, h: Handle) -> Result<u8, Status> {
        let slot = self
            .handles
            .iter()
            .position(Option::is_none)
            .ok_or(NO_MORE_HANDLES)?;
        self.handles[slot] = Some(h);
        Ok(slot as u8)
    }

    /// The lowest free handle (`d_loader.c` dLoaderGetFreeHandle), if any.
    pub fn free_handle(&self) -> Option<u8> {
        self.handles
            .iter()
            .position(Option::is_none)
            .map(|h| h as u8)
    }

    /// The contents of a complete file, by name (for tests and on-brick programs).
    pub fn contents(&self, name: &str) -> Option<&[u8]> {
        self.find(name)
            .and_then(|i| self.files[i].as_ref())
            .map(|f| f.data.as_slice())
    }

    /// Puts a whole file on the flash directly (as a test or a program on the brick would).
    pub fn put(&mut self, name: &str, data: &[u8]) -> Result<(), Status> {
        if !legal_name(name) {
            return Err(ILLEGAL_NAME);
        }
        let old = self.find(name);
        let old_reserved = match old {
            Some(i) if self.is_open(i) => return Err(FILE_BUSY),
            Some(i) => self.files[i].as_ref().map_or(0, |f| f.reserved),
            None if self.file_count() >= MAX_FILES => return Err(NO_MORE_FILES),
            None => 0,
        };
        // Check the space before removing the old copy, so a failed put keeps it.
        if data.len() > self.free_bytes() + old_reserved {
            return Err(NO_SPACE);
        }
        if let Some(i) = old {
            self.files[i] = None;
        }
        self.store(File {
            name: name.to_string(),
            data: data.to_vec(),
            reserved: data.len(),
            kind: Kind::Data,
        });
        Ok(())
    }

    /// `d_loader.c` dLoaderFind takes a free handle before it looks at the name: with none
    /// left, every open fails NOMOREHANDLES, whatever the name.
    fn need_handle(&self) -> Result<(), Status> {
        self.free_handle().map(|_| ()).ok_or(NO_MORE_HANDLES)
    }

    /// OPEN READ: the handle and the file's size.
    pub fn open_read(&mut self, name: &str) -> Result<(u8, u32), Status> {
        self.need_handle()?;
        if !legal_name(name) {
            return Err(ILLEGAL_NAME);
        }
        let file = self.find(name).ok_or(FILE_NOT_FOUND)?;
        if self.is_writing(file) {
            return Err(FILE_BUSY);
        }
        let size = self.files[file].as_ref().map_or(0, |f| f.data.len()) as u32;
        let h = self.alloc_handle(Handle::Read { file, pos: 0 })?;
        Ok((h, size))
    }

    /// OPEN WRITE (`linear`: OPEN WRITE LINEAR, `data`: OPEN WRITE DATA).
    pub fn open_write(
        &mut self,
        name: &str,
        size: u32,
        linear: bool,
        data: bool,
    ) -> Result<u8, Status> {
        self.need_handle()?;
        if !legal_name(name) || (data && is_linear_kind(name)) {
            return Err(ILLEGAL_NAME);
        }
        if self.find(name).is_some() {
            return Err(FILE_EXISTS);
        }
        // The loader checks the table (dLoaderAvailFileNo) before the space.
        if self.file_count() >= MAX_FILES {
            return Err(NO_MORE_FILES);
        }
        let size = size as usize;
        if size > self.free_bytes() {
            return Err(NO_SPACE);
        }
        let kind = if data {
            Kind::Data
        } else if linear || is_linear_kind(name) {
            Kind::Linear
        } else {
            Kind::Normal
        };
        // The declared size comes from the client: the data grows as it is written.
        let file = self.store(File {
            name: name.to_string(),
            data: Vec::with_capacity(size.min(4096)),
            reserved: size,
            kind,
        });
        self.alloc_handle(Handle::Write {
            file,
            declared: size,
            kind,
        })
    }

    /// OPEN APPEND DATA: the handle and the bytes still available.
    pub fn open_append(&mut self, name: &str) -> Result<(u8, u32), Status> {
        self.need_handle()?;
        if !legal_name(name) {
            return Err(ILLEGAL_NAME);
        }
        let file = self.find(name).ok_or(FILE_NOT_FOUND)?;
        if self.is_open(file) {
            return Err(FILE_BUSY);
        }
        let f = self.files[file].as_ref().ok_or(FILE_NOT_FOUND)?;
        // d_loader.c dLoaderOpenAppend: a file that is not a data file cannot take an
        // append; a data file with no room left is full.
        if f.kind != Kind::Data {
            return Err(APPEND_NOT_POSSIBLE);
        }
        if f.data.len() >= f.reserved {
            return Err(FILE_FULL);
        }
        let (declared, available) = (f.reserved, (f.reserved - f.data.len()) as u32);
        let h = self.alloc_handle(Handle::Write {
            file,
            declared,
            kind: Kind::Data,
        })?;
        Ok((h, available))
    }

    /// READ up to `count` bytes: the data (shorter at the end of the file) and the status
    /// (END_OF_FILE when fewer than `count` bytes were left).
    pub fn read(&mut self, handle: u8, count: usize) -> Result<(Vec<u8>, Status), Status> {
        let Some(Some(Handle::Read { file, pos })) = self.handles.get_mut(handle as usize) else {
            return Err(ILLEGAL_HANDLE);
        };
        let data = &self.files[*file].as_ref().ok_or(ILLEGAL_HANDLE)?.data;
        let end = (*pos + count).min(data.len());
        let chunk = data[*pos..end].to_vec();
        *pos = end;
        let status = if chunk.len() < count { END_OF_FILE } else { OK };
        Ok((chunk, status))
    }

    /// WRITE: the bytes written (fewer, with EOF_EXPECTED, past the declared size: `d_loader.c`
    /// dLoaderWriteData writes up to the size and answers EOFEXSPECTED).
    pub fn write(&mut self, handle: u8, bytes: &[u8]) -> Result<(usize, Status), Status> {
        let Some(Some(Handle::Write { file, declared, .. })) = self.handles.get(handle as usize)
        else {
            return Err(ILLEGAL_HANDLE);
        };
        let (file, declared) = (*file, *declared);
        let f = self.files[file].as_mut().ok_or(ILLEGAL_HANDLE)?;
        let room = declared.saturating_sub(f.data.len());
        let n = bytes.len().min(room);
        f.data.extend_from_slice(&bytes[..n]);
        Ok((n, if n < bytes.len() { EOF_EXPECTED } else { OK }))
    }

    /// CLOSE. A normal or linear file closed before all its declared bytes were written is
    /// discarded, as the firmware does; a data file keeps what was written.
    pub fn close(&mut self, handle: u8) -> Result<(), Status> {
        let slot = self
            .handles
            .get_mut(handle as usize)
            .ok_or(ILLEGAL_HANDLE)?;
        let h = slot.take().ok_or(HANDLE_CLOSED)?;
        if let Handle::Write {
            file,
            declared,
            kind,
        } = h
        {
            // A data file keeps its reservation for later appends.
            let short = self.files[file]
                .as_ref()
                .is_some_and(|f| kind != Kind::Data && f.data.len() < declared);
            if short {
                self.files[file] = None;
            }
        }
        Ok(())
    }

    /// DELETE.
    pub fn delete(&mut self, name: &str) -> Result<(), Status> {
        if !legal_name(name) {
            return Err(ILLEGAL_NAME);
        }
        let file = self.find(name).ok_or(FILE_NOT_FOUND)?;
        if self.is_open(file) {
            return Err(FILE_BUSY);
        }
        self.files[file] = None;
        Ok(())
    }

    /// RENAMEFILE as `c_loader.c` cLoaderFileRq does it: the new name is looked up first (an
    /// illegal one is ILLEGALFILENAME, an existing one FILEEXISTS), then the old one
    /// (FILENOTFOUND), then `d_loader.c` dLoaderCheckFiles (FILEISBUSY while a handle is open
    /// on it).
    pub fn rename(&mut self, old: &str, new: &str) -> Result<(), Status> {
        if !legal_name(new) {
            return Err(ILLEGAL_NAME);
        }
        if self.find(new).is_some() {
            return Err(FILE_EXISTS);
        }
        if !legal_name(old) {
            return Err(ILLEGAL_NAME);
        }
        let file = self.find(old).ok_or(FILE_NOT_FOUND)?;
        if self.is_open(file) {
            return Err(FILE_BUSY);
        }
        if let Some(f) = self.files[file].as_mut() {
            f.name = new.to_string();
        }
        Ok(())
    }

    /// Erases every file and closes every handle (DELETE USER FLASH).
    pub fn erase_all(&mut self) {
        self.files.clear();
        self.handles = Default::default();
    }

    fn matches(pattern: &str, name: &str) -> bool {
        let p = pattern.to_ascii_lowercase();
        let n = name.to_ascii_lowercase();
        if p == "*.*" {
            return true;
        }
        let (pb, pe) = p.rsplit_once('.').unwrap_or((&p, ""));
        let (nb, ne) = n.rsplit_once('.').unwrap_or((&n, ""));
        (pb == "*" || pb == nb) && (pe == "*" || pe == ne)
    }

    fn next_match(&self, pattern: &str, from: usize) -> Option<(usize, &File)> {
        self.files
            .iter()
            .enumerate()
            .skip(from)
            .filter_map(|(i, f)| f.as_ref().map(|f| (i, f)))
            .find(|(_, f)| Flash::matches(pattern, &f.name))
    }

    /// FIND FIRST. On no match the handle is freed again.
    pub fn find_first(&mut self, pattern: &str) -> Result<Found, Status> {
        if pattern.is_empty() || pattern.len() > MAX_NAME_LEN {
            return Err(ILLEGAL_NAME);
        }
        let (i, name, size) = match self.next_match(pattern, 0) {
            Some((i, f)) => (i, f.name.clone(), f.data.len() as u32),
            None => return Err(FILE_NOT_FOUND),
        };
        let handle = self.alloc_handle(Handle::Find {
            pattern: pattern.to_string(),
            next: i + 1,
        })?;
        Ok(Found { handle, name, size })
    }

    /// The names FIND FIRST and FIND NEXT give for `pattern`, in order, without a handle (a
    /// program's ListFiles); an illegal pattern finds none.
    pub fn matching(&self, pattern: &str) -> Vec<String> {
        let mut out = Vec::new();
        if pattern.is_empty() || pattern.len() > MAX_NAME_LEN {
            return out;
        }
        let mut from = 0;
        while let Some((i, f)) = self.next_match(pattern, from) {
            out.push(f.name.clone());
            from = i + 1;
        }
        out
    }

    /// FIND NEXT. When there are no more files the handle stays open: the client must CLOSE it.
    pub fn find_next(&mut self, handle: u8) -> Result<Found, Status> {
        let Some(Some(Handle::Find { pattern, next })) = self.handles.get(handle as usize) else {
            return Err(ILLEGAL_HANDLE);
        };
        let (pattern, next) = (pattern.clone(), *next);
        let (i, name, size) = match self.next_match(&pattern, next) {
            Some((i, f)) => (i, f.name.clone(), f.data.len() as u32),
            None => return Err(FILE_NOT_FOUND),
        };
        self.handles[handle as usize] = Some(Handle::Find {
            pattern,
            next: i + 1,
        });
        Ok(Found { handle, name, size })
    }

    /// Holds the lowest free handle for a running program whose file is not on this flash (a
    /// headless run loads its program from outside), as the firmware holds the program's file
    /// open while it runs (`c_cmd.c` cCmdActivateProgram keeps ActiveProgHandle; `d_loader.c`
    /// dLoaderGetFreeHandle takes the lowest free one). CLOSE frees it.
    pub fn hold_handle(&mut self) -> Result<u8, Status> {
        self.alloc_handle(Handle::Held)
    }

    /// Every file on the flash, those being written included: name, bytes written, bytes
    /// reserved.
    pub fn files(&self) -> impl Iterator<Item = (&str, &[u8], usize)> {
        self.files
            .iter()
            .flatten()
            .map(|f| (f.name.as_str(), f.data.as_slice(), f.reserved))
    }

    /// Handles in use (for tests: a listing must close its FIND handle).
    pub fn open_handles(&self) -> usize {
        self.handles.iter().flatten().count()
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn create_delete_churn_reuses_one_slot() {
        let mut f = Flash::new(1000);
        f.put("keep.txt", b"k").unwrap();
        for _ in 0..20_000 {
            let h = f.open_write("churn.txt", 1, false, false).unwrap();
            assert_eq!(f.write(h, b"x").unwrap(), (1, OK));
            f.close(h).unwrap();
            f.delete("churn.txt").unwrap();
        }
        assert_eq!(f.file_slots(), 2);
        assert_eq!(f.contents("keep.txt"), Some(&b"k"[..]));
    }

    #[test]
    fn the_file_table_holds_what_firmware_1_29_holds() {
        // MAX_FILES from d_loader.c/d_loader.h (lego-1.29): FILETABLE_SIZE (2 * 256) / 4 = 128
        // pointers, the last one the version entry.
        assert_eq!(MAX_FILES, (2 * 256) / 4 - 1);
        let mut f = Flash::new(1_000_000);
        for i in 0..MAX_FILES - 1 {
            f.put(&format!("f{i}.txt"), b"x").unwrap();
        }
        // The last slot, taken by a file being written: it counts from its OPEN WRITE.
        let h = f.open_write("last.rxe", 2, false, false).unwrap();
        assert_eq!(f.file_count(), MAX_FILES);
        assert_eq!(
            f.open_write("one_more.txt", 1, false, false),
            Err(NO_MORE_FILES)
        );
        assert_eq!(
            f.open_write("one_more.log", 1, false, true),
            Err(NO_MORE_FILES)
        );
        assert_eq!(f.put("one_more.txt", b"y"), Err(NO_MORE_FILES));
        // Replacing a file that is there needs no new slot; the table's state is unchanged.
        f.put("f0.txt", b"new").unwrap();
        assert_eq!(f.contents("f0.txt"), Some(&b"new"[..]));
        assert_eq!(f.open_handles(), 1);
        // Closed short, the file being written goes, and its slot is free again.
        f.close(h).unwrap();
        assert_eq!(f.file_count(), MAX_FILES - 1);
        f.put("one_more.txt", b"y").unwrap();
        assert_eq!(f.put("two_more.txt", b"y"), Err(NO_MORE_FILES));
        f.delete("f1.txt").unwrap();
        f.put("two_more.txt", b"y").unwrap();
    }

    #[test]
    fn names_follow_the_nxt_rules() {
        assert!(legal_name("balance.rxe") && legal_name("a") && legal_name("gyro_idle.csv"));
        assert!(!legal_name("") && !legal_name("../x") && !legal_name("a/b") && !legal_name("*.*"));
        assert!(!legal_name("twenty_chars_long.xx") && legal_name("Gyro Log.txt"));
    }

    #[test]
    fn write_read_and_the_discard_rule() {
        let mut f = Flash::new(1000);
        let h = f.open_write("a.txt", 5, false, false).unwrap();
        // d_loader.c dLoaderWriteData: *pLen cut to DataLength, Handle |= EOFEXSPECTED.
        assert_eq!(f.write(h, b"hello!").unwrap(), (5, EOF_EXPECTED));
        f.close(h).unwrap();
        let (h, size) = f.open_read("A.TXT").unwrap();
        assert_eq!(size, 5);
        assert_eq!(f.read(h, 3).unwrap(), (b"hel".to_vec(), OK));
        assert_eq!(f.read(h, 3).unwrap(), (b"lo".to_vec(), END_OF_FILE));
        f.close(h).unwrap();
        assert_eq!(f.close(h), Err(HANDLE_CLOSED));
        // Closed before all declared bytes: discarded.
        let h = f.open_write("b.txt", 10, false, false).unwrap();
        f.write(h, b"abc").unwrap();
        f.close(h).unwrap();
        assert_eq!(f.open_read("b.txt"), Err(FILE_NOT_FOUND));
        assert_eq!(f.open_write("a.txt", 1, false, false), Err(FILE_EXISTS));
        assert_eq!(f.open_write("big.txt", 996, false, false), Err(NO_SPACE));
        assert_eq!(f.open_write("d.rxe", 3, false, true), Err(ILLEGAL_NAME));
    }

    #[test]
    fn handles_run_out_and_find_keeps_its_handle() {
        let mut f = Flash::new(10_000);
        for i in 0..3 {
            f.put(&format!("f{i}.log"), b"x").unwrap();
        }
        f.put("p.rxe", b"prog").unwrap();
        let first = f.find_first("*.log").unwrap();
        assert_eq!(first.name, "f0.log");
        assert_eq!(f.find_next(first.handle).unwrap().name, "f1.log");
        assert_eq!(f.find_next(first.handle).unwrap().name, "f2.log");
        assert_eq!(f.find_next(first.handle), Err(FILE_NOT_FOUND));
        assert_eq!(f.open_handles(), 1, "FIND NEXT leaves the handle open");
        f.close(first.handle).unwrap();
        assert_eq!(f.find_first("p.*").unwrap().name, "p.rxe");
        assert_eq!(f.find_first("none.*"), Err(FILE_NOT_FOUND));
        let mut f = Flash::new(10_000);
        f.put("x.txt", b"1").unwrap();
        for _ in 0..MAX_HANDLES {
            f.open_read("x.txt").unwrap();
        }
        assert_eq!(f.open_read("x.txt"), Err(NO_MORE_HANDLES));
        assert_eq!(f.delete("x.txt"), Err(FILE_BUSY));
    }

    #[test]
    fn reading_a_file_being_written_is_refused_and_a_failed_put_keeps_the_old_copy() {
        let mut f = Flash::new(100);
        let w = f.open_write("a.txt", 10, false, false).unwrap();
        assert_eq!(f.open_read("a.txt"), Err(FILE_BUSY));
        f.close(w).unwrap(); // short: discarded
        assert_eq!(f.open_read("a.txt"), Err(FILE_NOT_FOUND));
        f.put("b.txt", b"old").unwrap();
        assert_eq!(f.put("b.txt", &[0; 200]), Err(NO_SPACE));
        assert_eq!(f.contents("b.txt"), Some(&b"old"[..]));
        f.put("b.txt", &[1; 99]).unwrap();
    }
}
