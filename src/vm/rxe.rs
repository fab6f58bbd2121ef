//! The RXE loader: header, dataspace table of contents, default values, dope vectors, clump
//! records, dependents and code space, with the consistency checks the 1.29 firmware makes
//! (`cCmdReadFileHeader`, `cCmdActivateProgram`, `cCmdInflateDSDefaults`, `cCmdVerifyMemMgr`)
//! and the further checks that keep a hostile file from reading outside its own data (the
//! firmware would read or write stray memory there; nxtbal refuses the file).
//!
//! All multi-byte fields are little-endian. The layout: a 16-byte format string with the version
//! in bytes 14–15, an 11-word dataspace header, the TOC (4 bytes per entry), the default values,
//! the clump records (4 bytes each), the dependent lists, and the code words, each segment
//! starting on an even offset, the code ending exactly at the end of the file.

/// Type codes of dataspace entries.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
#[repr(u8)]
pub enum TypeCode {
    /// Unused entry.
    Void = 0,
    /// u8.
    UByte = 1,
    /// i8.
    SByte = 2,
    /// u16.
    UWord = 3,
    /// i16.
    SWord = 4,
    /// u32.
    ULong = 5,
    /// i32.
    SLong = 6,
    /// Array: the entry holds a u16 dope-vector index; the next entry is the element type.
    Array = 7,
    /// Cluster: the descriptor is the member count; the members follow.
    Cluster = 8,
    /// Mutex: owner and wait queue, 4 bytes.
    Mutex = 9,
    /// f32.
    Float = 10,
}

impl TypeCode {
    /// From the TOC byte.
    pub fn from_byte(b: u8) -> Option<TypeCode> {
        use TypeCode::*;
        Some(match b {
            0 => Void,
            1 => UByte,
            2 => SByte,
            3 => UWord,
            4 => SWord,
            5 => ULong,
            6 => SLong,
            7 => Array,
            8 => Cluster,
            9 => Mutex,
            10 => Float,
            _ => return None,
        })
    }

    /// Bytes the entry occupies where it is stored (an array stores its DV index).
    pub fn size(self) -> usize {
        use TypeCode::*;
        match self {
            Void | Cluster => 0,
            UByte | SByte => 1,
            UWord | SWord | Array => 2,
            ULong | SLong | Mutex | Float => 4,
        }
    }

    /// An integer scalar (UBYTE..SLONG).
    pub fn is_int(self) -> bool {
        (1..=6).contains(&(self as u8))
    }

    /// Signed for division (SBYTE, SWORD, SLONG).
    pub fn is_signed(self) -> bool {
        matches!(self, TypeCode::SByte | TypeCode::SWord | TypeCode::SLong)
    }

    /// The firmware's `QUICK_UNSIGNED_TEST`: odd type codes compare unsigned.
    pub fn compares_unsigned(self) -> bool {
        self as u8 & 1 == 1
    }

    /// Array or cluster.
    pub fn is_aggregate(self) -> bool {
        matches!(self, TypeCode::Array | TypeCode::Cluster)
    }

    /// NBC's type name.
    pub fn nbc_name(self) -> &'static str {
        use TypeCode::*;
        match self {
            Void => "void",
            UByte => "byte",
            SByte => "sbyte",
            UWord => "word",
            SWord => "sword",
            ULong => "dword",
            SLong => "sdword",
            Array => "array",
            Cluster => "struct",
            Mutex => "mutex",
            Float => "float",
        }
    }
}

/// One TOC entry.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub struct TocEntry {
    /// Type.
    pub type_code: TypeCode,
    /// Flags (bit 0: no default stored, zero-fill).
    pub flags: u8,
    /// Offset (scalars, arrays, mutexes) or member count (clusters).
    pub desc: u16,
}

/// The firmware's memory pool: clump records plus the whole dataspace.
pub const POOL_MAX_SIZE: usize = 32_768;
/// Bytes of one run-time clump record in the 1.29 firmware (ARM layout of `CLUMP_REC`).
pub const CLUMP_REC_SIZE: usize = 28;
/// Dope vectors are 10 bytes: offset, element size, count, back pointer, link.
pub const DV_SIZE: usize = 10;
/// "No entry": unwired arguments, list ends.
pub const NOT_A_DS_ID: u16 = 0xFFFF;
/// "No clump".
pub const NOT_A_CLUMP: u8 = 0xFF;
const HEADER_SIZE: usize = 38;
/// Largest .rxe file loaded, bytes: the flash a 1.29 brick has free for files (about 64 KiB,
/// [`crate::vm::io::HEADLESS_FLASH_BYTES`]), so no program a brick could hold is refused.
pub const MAX_RXE_BYTES: usize = crate::vm::io::HEADLESS_FLASH_BYTES as usize;
const FORMAT: &[u8; 14] = b"MindstormsNXT\0";
/// The firmware's own major version (1.29 = 0x011D).
const FIRMWARE_MAJOR: u8 = 1;
/// `VM_OLDEST_COMPATIBLE_VERSION` = 0x0004.
const OLDEST_MINOR: u8 = 4;

/// Why a file is refused. The firmware itself answers ERR_VER or ERR_FILE; each variant says
/// which of its checks failed (or, marked "beyond the firmware", which nxtbal adds).
#[derive(Debug, Clone, PartialEq, Eq, thiserror::Error)]
pub enum LoadError {
    /// Shorter than the 38-byte header.
    #[error("the file is {len} bytes, shorter than the 38-byte RXE header")]
    TooShort {
        /// File length.
        len: usize,
    },
    /// A native ARM executable, not bytecode.
    #[error("the file is an NXTBINARY native executable, not NXT bytecode")]
    NativeBinary,
    /// Longer than any program a brick's free flash holds.
    #[error("the file is {len} bytes, above the limit of {MAX_RXE_BYTES} bytes (the flash an NXT has free for files)")]
    TooBig {
        /// File length.
        len: usize,
    },
    /// Bytes 0–13 are not "MindstormsNXT\0".
    #[error(
        "bytes 0-13 are not the format string \"MindstormsNXT\" (ERR_VER): is this an .rxe file?"
    )]
    Format,
    /// Version outside what the firmware accepts (major ≤ 1, minor ≥ 4).
    #[error("file version {major}.{minor} (bytes 14-15) is not accepted by firmware 1.29 (major <= 1, minor >= 4; ERR_VER)")]
    Version {
        /// Byte 14.
        major: u8,
        /// Byte 15.
        minor: u8,
    },
    /// ClumpCount (offset 0x22) is 0 or ≥ 255.
    #[error("ClumpCount (offset 0x22) is {0}: must be 1..=254 (ERR_FILE)")]
    ClumpCount(u16),
    /// CodespaceCount (offset 0x24) is 0.
    #[error("CodespaceCount (offset 0x24) is 0: a program needs code (ERR_FILE)")]
    NoCode,
    /// The segments the header announces do not end where the code must start.
    #[error("the header's segment sizes put the code at byte {computed}, but {code_words} code words before the end of the file means byte {expected} (ERR_FILE)")]
    Layout {
        /// Where the segments put the code.
        computed: usize,
        /// Where the file length puts it.
        expected: usize,
        /// CodespaceCount.
        code_words: u16,
    },
    /// Clump records plus the dataspace exceed the 32 KB pool.
    #[error("clump records ({clumps} x 28 bytes) plus DSSize {ds_size} need {need} bytes, more than the firmware's 32768-byte pool (ERR_FILE)")]
    PoolTooSmall {
        /// ClumpCount.
        clumps: usize,
        /// DSSize (offset 0x12).
        ds_size: u16,
        /// Total.
        need: usize,
    },
    /// DSSize (offset 0x12) is 0.
    #[error("DSSize (offset 0x12) is 0 (ERR_FILE)")]
    EmptyDataspace,
    /// No clump has fire count 0, so nothing would run.
    #[error("no clump has FireCount 0, so nothing can start (ERR_FILE)")]
    NothingRunnable,
    /// A TOC entry's type code is not 0..=10.
    #[error(
        "TOC entry {entry} (file offset {offset}) has type code {code}, not 0..=10 (ERR_INSTR)"
    )]
    TypeCode {
        /// Entry id.
        entry: usize,
        /// File offset of the entry.
        offset: usize,
        /// Its code.
        code: u8,
    },
    /// The static defaults consumed do not match DynDSDefaultsOffset, or the dynamic ones
    /// do not end at DSDefaultsSize.
    #[error("the TOC's static defaults take {consumed} bytes, but DynDSDefaultsOffset (0x18) is {dyn_offset} and DSDefaultsSize (0x16) is {total} with DynDSDefaultsSize (0x1A) {dyn_size} (ERR_FILE)")]
    Defaults {
        /// Bytes the TOC consumed.
        consumed: usize,
        /// DynDSDefaultsOffset.
        dyn_offset: u16,
        /// DynDSDefaultsSize.
        dyn_size: u16,
        /// DSDefaultsSize.
        total: u16,
    },
    /// Dope vector 0 does not describe the dope-vector array at DVArrayOffset.
    #[error("dope vector 0 says the DV array is at {dv0_offset}, but DVArrayOffset (0x20) is {dv_array_offset} (ERR_FILE)")]
    DopeVectorArray {
        /// Offset field of dope vector 0.
        dv0_offset: u16,
        /// DVArrayOffset.
        dv_array_offset: u16,
    },
    /// The memory manager's list is unsorted, badly linked or does not count every DV.
    #[error("the dope-vector list from MemMgrHead (0x1C) {detail} (ERR_FILE)")]
    MemMgr {
        /// What is wrong.
        detail: String,
    },
    /// A field points outside the data it belongs to (beyond the firmware).
    #[error("{what} (beyond the firmware's checks: it would read stray memory)")]
    OutOfBounds {
        /// What is out of range.
        what: String,
    },
}

/// A dope vector as loaded.
#[derive(Debug, Clone, PartialEq, Eq)]
pub struct DopeVector {
    /// Element size in bytes.
    pub elem_size: u16,
    /// Element count.
    pub count: u16,
    /// Initial contents (`elem_size * count` bytes).
    pub data: Vec<u8>,
}

/// A clump record with its dependents.
#[derive(Debug, Clone, PartialEq, Eq)]
pub struct ClumpRecord {
    /// Upstream clumps that must finish first.
    pub fire_count: u8,
    /// First code word.
    pub code_start: usize,
    /// One past the last code word.
    pub code_end: usize,
    /// Clumps scheduled when this one finishes.
    pub dependents: Vec<u8>,
}

/// A loaded, checked program.
#[derive(Debug, Clone)]
pub struct Program {
    /// File version (major, minor).
    pub version: (u8, u8),
    /// The dataspace table of contents.
    pub toc: Vec<TocEntry>,
    /// `next[id]`: the entry after `id` and all its sub-entries (the firmware's
    /// `cCmdNextDSElement`), `toc.len()` at the end.
    pub next: Vec<u16>,
    /// Element size of each array entry (0 for others).
    pub elem_size: Vec<u16>,
    /// DSSize.
    pub ds_size: u16,
    /// The static dataspace with its defaults.
    pub static_data: Vec<u8>,
    /// Dope vectors by index; 0 is the DV array itself (empty here).
    pub dope_vectors: Vec<DopeVector>,
    /// The file's dynamic defaults (DynDSDefaultsSize bytes), which `cCmdActivateProgram`
    /// copies to the dataspace at DSStaticSize: the arrays' initial data and the DV array.
    pub dynamic_defaults: Vec<u8>,
    /// DVArrayOffset: where the DV array is in the dataspace.
    pub dv_array_offset: u16,
    /// MemMgrHead: the first dope vector of the memory manager's list.
    pub mem_head: u16,
    /// Clump records.
    pub clumps: Vec<ClumpRecord>,
    /// Code words.
    pub code: Vec<u16>,
}

fn u16_at(bytes: &[u8], off: usize) -> u16 {
    u16::from_le_bytes([bytes[off], bytes[off + 1]])
}

fn even(x: usize) -> usize {
    x + x % 2
}

fn oob(what: String) -> LoadError {
    LoadError::OutOfBounds { what }
}

impl Program {
    /// Loads and checks an .rxe file.
    pub fn load(bytes: &[u8]) -> Result<Program, LoadError> {
        if bytes.starts_with(b"NXTBINARY") {
            return Err(LoadError::NativeBinary);
        }
        if bytes.len() < HEADER_SIZE {
            return Err(LoadError::TooShort { len: bytes.len() });
        }
        if bytes.len() > MAX_RXE_BYTES {
            return Err(LoadError::TooBig { len: bytes.len() });
        }
        if &bytes[..14] != FORMAT {
            return Err(LoadError::Format);
        }
        let (major, minor) = (bytes[14], bytes[15]);
        if major > FIRMWARE_MAJOR || minor < OLDEST_MINOR {
            return Err(LoadError::Version { major, minor });
        }
        let h = |i: usize| u16_at(bytes, 16 + 2 * i);
        let ds_count = h(0) as usize;
        let ds_size = h(1);
        let static_size = h(2) as usize;
        let defaults_size = h(3);
        let dyn_offset = h(4);
        let dyn_size = h(5);
        let mem_head = h(6);
        let mem_tail = h(7);
        let dv_array_offset = h(8);
        let clump_count = h(9);
        let code_words = h(10);
        if clump_count == 0 || clump_count >= NOT_A_CLUMP as u16 {
            return Err(LoadError::ClumpCount(clump_count));
        }
        if code_words == 0 {
            return Err(LoadError::NoCode);
        }
        let clump_count = clump_count as usize;
        // Segment offsets, as the firmware walks them.
        let toc_off = HEADER_SIZE;
        let defaults_off = even(toc_off + ds_count * 4);
        let clumps_off = even(defaults_off + defaults_size as usize);
        let deps_off = clumps_off + clump_count * 4;
        if deps_off > bytes.len() {
            return Err(LoadError::Layout {
                computed: deps_off,
                expected: bytes.len().saturating_sub(code_words as usize * 2),
                code_words,
            });
        }
        let mut dep_total = 0;
        for i in 0..clump_count {
            dep_total += bytes[clumps_off + 4 * i + 1] as usize;
        }
        let code_off = even(deps_off + dep_total);
        let expected = bytes.len() as i64 - code_words as i64 * 2;
        if code_off as i64 != expected {
            return Err(LoadError::Layout {
                computed: code_off,
                expected: expected.max(0) as usize,
                code_words,
            });
        }
        let need = even_to(clump_count * CLUMP_REC_SIZE, 4) + ds_size as usize;
        if need > POOL_MAX_SIZE {
            return Err(LoadError::PoolTooSmall {
                clumps: clump_count,
                ds_size,
                need,
            });
        }
        if ds_size == 0 {
            return Err(LoadError::EmptyDataspace);
        }

        // Clumps, dependents, code.
        let code: Vec<u16> = (0..code_words as usize)
            .map(|i| u16_at(bytes, code_off + 2 * i))
            .collect();
        let mut clumps = Vec::with_capacity(clump_count);
        let mut dep_cursor = deps_off;
        for i in 0..clump_count {
            let rec = clumps_off + 4 * i;
            let dep_count = bytes[rec + 1] as usize;
            let dependents = bytes[dep_cursor..dep_cursor + dep_count].to_vec();
            dep_cursor += dep_count;
            clumps.push(ClumpRecord {
                fire_count: bytes[rec],
                code_start: u16_at(bytes, rec + 2) as usize,
                code_end: 0,
                dependents,
            });
        }
        for i in 0..clump_count {
            let end = if i + 1 < clump_count {
                clumps[i + 1].code_start
            } else {
                code.len()
            };
            let start = clumps[i].code_start;
            if start >= end || end > code.len() {
                return Err(oob(format!(
                    "clump {i} (record at byte {}) has CodeStart {start}, but its code must end at word {end} within {} code words",
                    clumps_off + 4 * i,
                    code.len()
                )));
            }
            clumps[i].code_end = end;
            if let Some(&d) = clumps[i]
                .dependents
                .iter()
                .find(|&&d| d as usize >= clump_count)
            {
                return Err(oob(format!(
                    "clump {i} lists dependent {d}, but there are {clump_count} clumps"
                )));
            }
        }
        if clumps.iter().all(|c| c.fire_count != 0) {
            return Err(LoadError::NothingRunnable);
        }

        // The TOC.
        let mut toc = Vec::with_capacity(ds_count);
        for i in 0..ds_count {
            let off = toc_off + 4 * i;
            let code = bytes[off];
            let type_code = TypeCode::from_byte(code).ok_or(LoadError::TypeCode {
                entry: i,
                offset: off,
                code,
            })?;
            toc.push(TocEntry {
                type_code,
                flags: bytes[off + 1],
                desc: u16_at(bytes, off + 2),
            });
        }
        let next = next_table(&toc)?;
        let elem_size = elem_sizes(&toc, &next);

        // Static defaults, in TOC order (top-level entries; clusters through their members;
        // an array contributes its DV index; array elements contribute nothing).
        if static_size > ds_size as usize {
            return Err(oob(format!(
                "DSStaticSize (0x14) {static_size} is larger than DSSize (0x12) {ds_size}"
            )));
        }
        let defaults = &bytes[defaults_off..defaults_off + defaults_size as usize];
        let mut static_data = vec![0u8; static_size];
        let mut consumed = 0usize;
        let mut id = 0usize;
        while id < toc.len() {
            inflate(&toc, &next, id, defaults, &mut consumed, &mut static_data)?;
            id = next[id] as usize;
        }
        if consumed != dyn_offset as usize || consumed + dyn_size as usize != defaults_size as usize
        {
            return Err(LoadError::Defaults {
                consumed,
                dyn_offset,
                dyn_size,
                total: defaults_size,
            });
        }
        // The dynamic part of the dataspace: initial array data then the DV array.
        let mut dynamic = vec![0u8; ds_size as usize - static_size];
        let dyn_bytes = &defaults[dyn_offset as usize..];
        if dyn_bytes.len() > dynamic.len() {
            return Err(oob(format!(
                "DynDSDefaultsSize (0x1A) {dyn_size} does not fit in DSSize - DSStaticSize = {}",
                dynamic.len()
            )));
        }
        dynamic[..dyn_bytes.len()].copy_from_slice(dyn_bytes);
        let dope_vectors =
            dope_vectors(&dynamic, static_size, dv_array_offset, mem_head, mem_tail)?;
        // Every array entry at top level must name an existing DV with the right element size.
        let program = Program {
            version: (major, minor),
            toc,
            next,
            elem_size,
            ds_size,
            static_data,
            dope_vectors,
            dynamic_defaults: dyn_bytes.to_vec(),
            dv_array_offset,
            mem_head,
            clumps,
            code,
        };
        program.check_static_arrays()?;
        Ok(program)
    }

    fn check_static_arrays(&self) -> Result<(), LoadError> {
        let mut id = 0usize;
        while id < self.toc.len() {
            self.check_entry(id, true)?;
            id = self.next[id] as usize;
        }
        Ok(())
    }

    /// Checks that a static entry lies inside the static dataspace and that arrays name DVs of
    /// the right element size (beyond the firmware).
    fn check_entry(&self, id: usize, top: bool) -> Result<(), LoadError> {
        let e = self.toc[id];
        match e.type_code {
            TypeCode::Cluster => {
                let mut m = id + 1;
                for _ in 0..e.desc {
                    self.check_entry(m, top)?;
                    m = self.next[m] as usize;
                }
            }
            TypeCode::Void => {}
            t => {
                let end = e.desc as usize + t.size();
                if end > self.static_data.len() {
                    return Err(oob(format!(
                        "TOC entry {id} ({}) at dataspace offset {} ends past DSStaticSize {}",
                        t.nbc_name(),
                        e.desc,
                        self.static_data.len()
                    )));
                }
                if t == TypeCode::Array && top {
                    let dv = u16_at(&self.static_data, e.desc as usize) as usize;
                    match self.dope_vectors.get(dv) {
                        Some(v) if dv != 0 && v.elem_size == self.elem_size[id] => {}
                        _ => {
                            return Err(oob(format!(
                                "array entry {id} names dope vector {dv}, which does not exist or whose element size is not {}",
                                self.elem_size[id]
                            )))
                        }
                    }
                }
            }
        }
        Ok(())
    }
}

fn even_to(x: usize, m: usize) -> usize {
    x.div_ceil(m) * m
}

/// `next[id]` for every entry; refuses clusters and arrays that run past the TOC.
fn next_table(toc: &[TocEntry]) -> Result<Vec<u16>, LoadError> {
    let n = toc.len();
    let mut next = vec![0u16; n];
    // Work backwards: each entry's next is known once its sub-entries' are.
    for id in (0..n).rev() {
        let e = toc[id];
        let after = match e.type_code {
            TypeCode::Array => {
                if id + 1 >= n {
                    return Err(oob(format!(
                        "array entry {id} is the last TOC entry: it has no element type"
                    )));
                }
                next[id + 1] as usize
            }
            TypeCode::Cluster => {
                let mut m = id + 1;
                for _ in 0..e.desc {
                    if m >= n {
                        return Err(oob(format!(
                            "cluster entry {id} has {} members, more than the TOC holds",
                            e.desc
                        )));
                    }
                    m = next[m] as usize;
                }
                m
            }
            _ => id + 1,
        };
        if after > u16::MAX as usize - 1 {
            return Err(oob(format!("TOC entry {id} has too many sub-entries")));
        }
        next[id] = after as u16;
    }
    Ok(next)
}

/// The firmware's `cCmdCalcArrayElemSize` for every array entry.
fn elem_sizes(toc: &[TocEntry], next: &[u16]) -> Vec<u16> {
    let mut sizes = vec![0u16; toc.len()];
    for (id, e) in toc.iter().enumerate() {
        if e.type_code != TypeCode::Array {
            continue;
        }
        let (mut size, mut align) = (0usize, 0usize);
        let mut loop_count = 1usize;
        let mut i = 0usize;
        let first = id + 1;
        let end = next[id] as usize;
        while i < loop_count && first + i < end {
            let t = toc[first + i].type_code;
            if t == TypeCode::Cluster {
                loop_count += toc[first + i].desc as usize;
            } else {
                let s = t.size().max(1);
                size = even_to(size, s) + t.size();
                align = align.max(t.size());
            }
            i += 1;
        }
        sizes[id] = if align > 0 {
            even_to(size, align)
        } else {
            size
        } as u16;
    }
    sizes
}

fn inflate(
    toc: &[TocEntry],
    next: &[u16],
    id: usize,
    defaults: &[u8],
    consumed: &mut usize,
    out: &mut [u8],
) -> Result<(), LoadError> {
    let e = toc[id];
    if e.type_code == TypeCode::Cluster {
        let mut m = id + 1;
        for _ in 0..e.desc {
            inflate(toc, next, m, defaults, consumed, out)?;
            m = next[m] as usize;
        }
        return Ok(());
    }
    let size = e.type_code.size();
    let at = e.desc as usize;
    if at + size > out.len() {
        return Err(oob(format!(
            "TOC entry {id} ({}) at dataspace offset {at} ends past DSStaticSize {}",
            e.type_code.nbc_name(),
            out.len()
        )));
    }
    if e.flags & 1 != 0 {
        out[at..at + size].fill(0);
    } else {
        if *consumed + size > defaults.len() {
            return Err(oob(format!(
                "TOC entry {id} needs a default at byte {} of the default values, past DSDefaultsSize {}",
                *consumed,
                defaults.len()
            )));
        }
        out[at..at + size].copy_from_slice(&defaults[*consumed..*consumed + size]);
        *consumed += size;
    }
    Ok(())
}

/// Reads the DV array from the dynamic dataspace and checks it as `cCmdActivateProgram` and
/// `cCmdVerifyMemMgr` do; copies each array's initial data.
fn dope_vectors(
    dynamic: &[u8],
    static_size: usize,
    dv_array_offset: u16,
    head: u16,
    tail: u16,
) -> Result<Vec<DopeVector>, LoadError> {
    let ds_size = static_size + dynamic.len();
    let at = dv_array_offset as usize;
    if at < static_size || at + DV_SIZE > ds_size {
        return Err(oob(format!(
            "DVArrayOffset (0x20) {at} is not inside the dynamic dataspace {static_size}..{ds_size}"
        )));
    }
    let dv = |i: usize, field: usize| -> Option<u16> {
        let off = at - static_size + i * DV_SIZE + field * 2;
        (off + 2 <= dynamic.len()).then(|| u16_at(dynamic, off))
    };
    let dv0_offset = dv(0, 0).unwrap_or(0);
    if dv0_offset != dv_array_offset {
        return Err(LoadError::DopeVectorArray {
            dv0_offset,
            dv_array_offset,
        });
    }
    let count = dv(0, 2).unwrap_or(0) as usize;
    if count == 0 || at + count * DV_SIZE > ds_size || dv(0, 1) != Some(DV_SIZE as u16) {
        return Err(oob(format!(
            "dope vector 0 describes {count} dope vectors of {} bytes at {at}, which do not fit in DSSize {ds_size}",
            dv(0, 1).unwrap_or(0)
        )));
    }
    // cCmdVerifyMemMgr: walk the list from Head, offsets ascending, Tail at the end, every DV
    // counted once.
    let mut seen = vec![false; count];
    let mut prev_offset = 0u16;
    let mut last = NOT_A_DS_ID;
    let mut i = head;
    let mut listed = 0usize;
    while i != NOT_A_DS_ID {
        let idx = i as usize;
        if idx >= count || seen[idx] {
            return Err(LoadError::MemMgr {
                detail: format!("reaches dope vector {i}, which is out of range or already listed"),
            });
        }
        seen[idx] = true;
        listed += 1;
        let off = dv(idx, 0).unwrap_or(0xFFFF);
        if off != 0xFFFF {
            if prev_offset > off {
                return Err(LoadError::MemMgr {
                    detail: format!("is not in ascending offset order at dope vector {i} (offset {off} after {prev_offset})"),
                });
            }
            prev_offset = off;
        }
        last = i;
        i = dv(idx, 4).unwrap_or(NOT_A_DS_ID);
    }
    if last != tail {
        return Err(LoadError::MemMgr {
            detail: format!("ends at dope vector {last}, but MemMgrTail (0x1E) is {tail}"),
        });
    }
    if listed != count {
        return Err(LoadError::MemMgr {
            detail: format!("lists {listed} dope vectors, but dope vector 0 counts {count}"),
        });
    }
    let mut out = Vec::with_capacity(count);
    out.push(DopeVector {
        elem_size: DV_SIZE as u16,
        count: 0,
        data: Vec::new(),
    });
    for i in 1..count {
        let (offset, elem_size, n) = (
            dv(i, 0).unwrap_or(0),
            dv(i, 1).unwrap_or(0),
            dv(i, 2).unwrap_or(0),
        );
        let len = elem_size as usize * n as usize;
        let data = if len == 0 {
            Vec::new()
        } else {
            let start = offset as usize;
            if offset == 0xFFFF || start < static_size || start + len > ds_size {
                return Err(oob(format!(
                    "dope vector {i} puts {n} elements of {elem_size} bytes at {offset}, outside the dynamic dataspace {static_size}..{ds_size}"
                )));
            }
            dynamic[start - static_size..start - static_size + len].to_vec()
        };
        out.push(DopeVector {
            elem_size,
            count: n,
            data,
        });
    }
    Ok(out)
}
