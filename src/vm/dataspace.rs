//! The typed dataspace: the static part (scalars, clusters, mutexes, the arrays' dope-vector
//! indices) and the arrays, each behind a dope vector, with the firmware's conversions and the
//! 32 KB memory pool.
//!
//! Reads follow the firmware's getters: an integer is sign- or zero-extended to 32 bits by its
//! type; a float read as an integer is **rounded half away from zero** and converted to an
//! unsigned 32-bit value (`cCmdGetFloat`: `(ULONG)tempVal`). Writes truncate to the
//! destination's width; a float written into an integer **truncates** (`cCmdSetValFlt`): into a
//! long or unsigned long through an unsigned 32-bit value (`*(ULONG*)pVal = NewVal`), so
//! 3e9 stored into an SLONG reads −1294967296; into a word or a byte through `(UWORD)` and
//! `(UBYTE)`. MOV and the arithmetic with a float operand or destination take this path too.
//! See [`float_to_ulong`] for what C leaves undefined.
//!
//! Memory: the firmware keeps clump records, the dataspace and every array in one 32,768-byte
//! pool and compacts it when an allocation fails. nxtbal counts the bytes the compacted pool
//! would hold (clump records, static data, each array rounded to 4 bytes, the dope-vector
//! array) and refuses an allocation past the limit with ERR_MEM, which is what the firmware
//! answers once compaction cannot help.

use super::pool::{align4, Pool};
use super::rxe::{Program, TypeCode, CLUMP_REC_SIZE, DV_SIZE, POOL_MAX_SIZE};
use super::{Fault, FaultKind};

/// Where an entry's value lives: the static dataspace, or inside an array element.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum Base {
    /// A top-level entry (or a member of a top-level cluster).
    Static,
    /// Inside dope vector `dv`, at byte `offset` (the element's start).
    Elem {
        /// Dope vector index.
        dv: u16,
        /// Byte offset of the element inside the array data.
        offset: u32,
    },
}

/// An entry at a base: what the firmware resolves a (DS id, offset) pair to.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub struct Place {
    /// TOC entry.
    pub id: u16,
    /// Where it is.
    pub base: Base,
}

impl Place {
    /// A top-level entry.
    pub fn top(id: u16) -> Place {
        Place {
            id,
            base: Base::Static,
        }
    }
}

/// An array's storage.
#[derive(Debug, Clone, PartialEq, Eq)]
pub struct Dv {
    /// Element size in bytes.
    pub elem_size: u16,
    /// Element count.
    pub count: u16,
    /// `elem_size * count` bytes.
    pub data: Vec<u8>,
}

/// The run-time dataspace.
#[derive(Debug, Clone)]
pub struct Dataspace {
    pub(crate) toc: Vec<super::rxe::TocEntry>,
    pub(crate) next: Vec<u16>,
    pub(crate) elem_size: Vec<u16>,
    pub(crate) stat: Vec<u8>,
    pub(crate) dvs: Vec<Option<Dv>>,
    free: Vec<u16>,
    fixed_bytes: usize,
    array_bytes: usize,
    /// Where the firmware's memory manager would keep each array (Command.mod's pool).
    pool: Pool,
}

fn fault(kind: FaultKind, msg: String) -> Fault {
    Fault::new(kind, msg)
}

impl Dataspace {
    /// The dataspace of a freshly activated program.
    pub fn new(program: &Program) -> Dataspace {
        let dvs: Vec<Option<Dv>> = program
            .dope_vectors
            .iter()
            .map(|d| {
                Some(Dv {
                    elem_size: d.elem_size,
                    count: d.count,
                    data: d.data.clone(),
                })
            })
            .collect();
        let array_bytes = dvs
            .iter()
            .skip(1)
            .flatten()
            .map(|d| align4(d.data.len()))
            .sum();
        Dataspace {
            toc: program.toc.clone(),
            next: program.next.clone(),
            elem_size: program.elem_size.clone(),
            stat: program.static_data.clone(),
            fixed_bytes: align4(program.clumps.len() * CLUMP_REC_SIZE)
                + align4(program.static_data.len()),
            dvs,
            free: Vec::new(),
            array_bytes,
            pool: Pool::new(program),
        }
    }

    /// Bytes of the pool in use (after compaction).
    pub fn pool_bytes(&self) -> usize {
        self.fixed_bytes + self.array_bytes + align4(self.dvs.len() * DV_SIZE)
    }

    /// The memory manager's bookkeeping (OffsetDS, OffsetDVA).
    pub fn pool(&self) -> &Pool {
        &self.pool
    }

    /// Command.mod's MemoryPool as IOMapRead sees it now.
    pub fn pool_image(&mut self) -> &[u8] {
        self.pool.render(&self.stat, &self.dvs)
    }

    /// IOMapWrite's bytes at `at` in Command.mod's MemoryPool.
    pub fn pool_write(&mut self, at: usize, bytes: &[u8]) {
        self.pool.write(at, bytes, &mut self.stat, &mut self.dvs);
    }

    /// Number of TOC entries.
    pub fn len(&self) -> usize {
        self.toc.len()
    }

    /// True when the TOC is empty.
    pub fn is_empty(&self) -> bool {
        self.toc.is_empty()
    }

    /// The type of an entry (a bad id is a fault).
    pub fn type_of(&self, id: u16) -> Result<TypeCode, Fault> {
        self.toc
            .get(id as usize)
            .map(|e| e.type_code)
            .ok_or_else(|| {
                fault(
                    FaultKind::BadPointer,
                    format!(
                        "dataspace id {id} does not exist (the TOC has {} entries)",
                        self.toc.len()
                    ),
                )
            })
    }

    /// The entry after `id` and its sub-entries.
    pub fn next_id(&self, id: u16) -> u16 {
        // Past the last entry stays there; an access to it is a bad pointer, never a panic.
        self.next.get(id as usize).copied().unwrap_or(id)
    }

    /// Member count of a cluster.
    pub fn cluster_count(&self, id: u16) -> u16 {
        self.toc.get(id as usize).map_or(0, |e| e.desc)
    }

    fn range(&self, p: Place, size: usize) -> Result<(&[u8], usize), Fault> {
        let desc = match self.toc.get(p.id as usize) {
            Some(e) => e.desc as usize,
            None => {
                return Err(fault(
                    FaultKind::BadPointer,
                    format!("dataspace id {} is past the TOC's end", p.id),
                ))
            }
        };
        let (bytes, at): (&[u8], usize) = match p.base {
            Base::Static => (&self.stat, desc),
            Base::Elem { dv, offset } => (&self.dv(dv)?.data, offset as usize + desc),
        };
        if at + size > bytes.len() {
            return Err(fault(
                FaultKind::BadPointer,
                format!(
                    "dataspace id {} at byte {at} (+{size}) is outside its storage of {} bytes",
                    p.id,
                    bytes.len()
                ),
            ));
        }
        Ok((bytes, at))
    }

    fn bytes(&self, p: Place, size: usize) -> Result<&[u8], Fault> {
        let (b, at) = self.range(p, size)?;
        Ok(&b[at..at + size])
    }

    fn bytes_mut(&mut self, p: Place, size: usize) -> Result<&mut [u8], Fault> {
        let at = self.range(p, size)?.1;
        let bytes = match p.base {
            Base::Static => &mut self.stat,
            Base::Elem { dv, .. } => &mut self.dv_mut(dv)?.data,
        };
        Ok(&mut bytes[at..at + size])
    }

    /// A dope vector.
    pub fn dv(&self, dv: u16) -> Result<&Dv, Fault> {
        match self.dvs.get(dv as usize) {
            Some(Some(d)) if dv != 0 => Ok(d),
            _ => Err(fault(
                FaultKind::BadPointer,
                format!("dope vector {dv} does not exist"),
            )),
        }
    }

    fn dv_mut(&mut self, dv: u16) -> Result<&mut Dv, Fault> {
        match self.dvs.get_mut(dv as usize) {
            Some(Some(d)) if dv != 0 => Ok(d),
            _ => Err(fault(
                FaultKind::BadPointer,
                format!("dope vector {dv} does not exist"),
            )),
        }
    }

    /// The raw bits of a scalar, zero-extended (no sign extension, no float conversion).
    fn raw(&self, p: Place, t: TypeCode) -> Result<u32, Fault> {
        let b = self.bytes(p, t.size())?;
        Ok(match b.len() {
            1 => b[0] as u32,
            2 => u16::from_le_bytes([b[0], b[1]]) as u32,
            4 => u32::from_le_bytes([b[0], b[1], b[2], b[3]]),
            _ => 0,
        })
    }

    fn put_raw(&mut self, p: Place, size: usize, v: u32) -> Result<(), Fault> {
        let b = self.bytes_mut(p, size)?;
        b.copy_from_slice(&v.to_le_bytes()[..size]);
        Ok(())
    }

    /// The firmware's generic getter (`GetProcArray`): integers extended by type, floats rounded
    /// half away from zero to an unsigned 32-bit value ([`round_to_ulong`]), aggregates and
    /// mutexes 0.
    pub fn get(&self, p: Place) -> Result<u32, Fault> {
        let t = self.type_of(p.id)?;
        let raw = || self.raw(p, t);
        Ok(match t {
            TypeCode::UByte | TypeCode::UWord | TypeCode::ULong => raw()?,
            TypeCode::SByte => raw()? as u8 as i8 as i32 as u32,
            TypeCode::SWord => raw()? as u16 as i16 as i32 as u32,
            TypeCode::SLong => raw()?,
            TypeCode::Float => round_to_ulong(f32::from_bits(raw()?)),
            _ => 0,
        })
    }

    /// The value as a float (`cCmdGetValFlt`).
    pub fn get_f32(&self, p: Place) -> Result<f32, Fault> {
        let t = self.type_of(p.id)?;
        let v = if t.is_int() || t == TypeCode::Float {
            self.raw(p, t)?
        } else {
            return Ok(0.0);
        };
        Ok(match t {
            TypeCode::UByte | TypeCode::UWord | TypeCode::ULong => v as f32,
            TypeCode::SByte => v as u8 as i8 as f32,
            TypeCode::SWord => v as u16 as i16 as f32,
            TypeCode::SLong => v as i32 as f32,
            _ => f32::from_bits(v),
        })
    }

    /// The generic setter: truncates to the destination's width. Aggregates and mutexes are
    /// left alone (the firmware's `cCmdSetError`). A float destination, which the firmware's
    /// table does not cover, receives the value as a signed integer.
    pub fn set(&mut self, p: Place, v: u32) -> Result<(), Fault> {
        let t = self.type_of(p.id)?;
        match t {
            t if t.is_int() => self.put_raw(p, t.size(), v),
            TypeCode::Float => self.put_raw(p, 4, (v as i32 as f32).to_bits()),
            _ => Ok(()),
        }
    }

    /// `cCmdSetValFlt`: floats stored; TC_ULONG and TC_SLONG through an unsigned 32-bit value
    /// ([`float_to_ulong`]); TC_UWORD, TC_SWORD, TC_UBYTE, TC_SBYTE through `(UWORD)` and
    /// `(UBYTE)`, truncating toward zero and keeping the low bits.
    pub fn set_f32(&mut self, p: Place, f: f32) -> Result<(), Fault> {
        let t = self.type_of(p.id)?;
        match t {
            TypeCode::Float => self.put_raw(p, 4, f.to_bits()),
            TypeCode::ULong | TypeCode::SLong => self.put_raw(p, 4, float_to_ulong(f)),
            t if t.is_int() => self.put_raw(p, t.size(), f as i32 as u32),
            _ => Ok(()),
        }
    }

    /// The DV index an array entry holds.
    pub fn dv_index(&self, p: Place) -> Result<u16, Fault> {
        if self.type_of(p.id)? != TypeCode::Array {
            return Err(fault(
                FaultKind::Arg,
                format!("dataspace id {} is not an array", p.id),
            ));
        }
        let v = self.raw(p, TypeCode::UWord)? as u16;
        self.dv(v)?;
        Ok(v)
    }

    /// Element count of an array entry.
    pub fn count(&self, p: Place) -> Result<u16, Fault> {
        Ok(self.dv(self.dv_index(p)?)?.count)
    }

    /// The place of element `i` of array `p` (its element entry inside the data).
    pub fn elem(&self, p: Place, i: u32) -> Result<Place, Fault> {
        let dv = self.dv_index(p)?;
        let size = self.dv(dv)?.elem_size as u32;
        Ok(Place {
            id: p.id + 1,
            base: Base::Elem {
                dv,
                offset: i * size,
            },
        })
    }

    /// The array's bytes (for byte arrays and strings).
    pub fn array_bytes(&self, p: Place) -> Result<&[u8], Fault> {
        Ok(&self.dv(self.dv_index(p)?)?.data)
    }

    /// The array's bytes, mutable.
    pub fn array_bytes_mut(&mut self, p: Place) -> Result<&mut [u8], Fault> {
        let dv = self.dv_index(p)?;
        Ok(&mut self.dv_mut(dv)?.data)
    }

    /// A string's text up to its NUL.
    pub fn string(&self, p: Place) -> Result<String, Fault> {
        let b = self.array_bytes(p)?;
        let end = b.iter().position(|&c| c == 0).unwrap_or(b.len());
        Ok(String::from_utf8_lossy(&b[..end]).into_owned())
    }

    /// Resizes array `p` to `count` elements (`cCmdDSArrayAlloc`): new bytes are zero, nested
    /// arrays inside new elements get fresh empty dope vectors, those of dropped elements are
    /// freed.
    pub fn resize(&mut self, p: Place, count: u16) -> Result<(), Fault> {
        let dv = self.dv_index(p)?;
        self.resize_dv(dv, Some(p.id + 1), count)
    }

    /// Resizes dope vector `dv` whose elements are described by entry `elem_id` (None: a
    /// byte array of the firmware's own, such as a mailbox message, with no entry).
    pub fn resize_dv(&mut self, dv: u16, elem_id: Option<u16>, count: u16) -> Result<(), Fault> {
        let (old, size) = {
            let d = self.dv(dv)?;
            (d.count, d.elem_size as usize)
        };
        if old == count {
            return Ok(());
        }
        let new_len = size * count as usize;
        let old_len = size * old as usize;
        let used = self.pool_bytes() - align4(old_len) + align4(new_len);
        if used > POOL_MAX_SIZE {
            return Err(fault(
                FaultKind::Memory,
                format!(
                    "an array of {count} x {size} bytes needs {used} bytes of the 32768-byte pool"
                ),
            ));
        }
        let nested = elem_id.filter(|&id| self.has_nested_arrays(id));
        if let Some(elem_id) = nested.filter(|_| count < old) {
            for i in count..old {
                self.free_nested(
                    elem_id,
                    Base::Elem {
                        dv,
                        offset: i as u32 * size as u32,
                    },
                )?;
            }
        }
        {
            let d = self.dv_mut(dv)?;
            d.data.resize(new_len, 0);
            d.count = count;
        }
        self.pool.resize(dv, count);
        self.array_bytes = self.array_bytes - align4(old_len) + align4(new_len);
        if let Some(elem_id) = nested.filter(|_| count > old) {
            for i in old..count {
                self.alloc_nested(
                    elem_id,
                    Base::Elem {
                        dv,
                        offset: i as u32 * size as u32,
                    },
                )?;
            }
        }
        Ok(())
    }

    fn has_nested_arrays(&self, id: u16) -> bool {
        let end = self.next[id as usize];
        (id..end).any(|i| self.toc[i as usize].type_code == TypeCode::Array)
    }

    /// Gives every array inside element entry `id` at `base` a new empty dope vector.
    fn alloc_nested(&mut self, id: u16, base: Base) -> Result<(), Fault> {
        match self.toc[id as usize].type_code {
            TypeCode::Array => {
                let dv = self.alloc_dv(self.elem_size[id as usize])?;
                self.put_raw(Place { id, base }, 2, dv as u32)
            }
            TypeCode::Cluster => {
                let mut m = id + 1;
                for _ in 0..self.toc[id as usize].desc {
                    self.alloc_nested(m, base)?;
                    m = self.next[m as usize];
                }
                Ok(())
            }
            _ => Ok(()),
        }
    }

    fn free_nested(&mut self, id: u16, base: Base) -> Result<(), Fault> {
        match self.toc[id as usize].type_code {
            TypeCode::Array => {
                let p = Place { id, base };
                let dv = self.dv_index(p)?;
                self.free_dv(dv, Some(id + 1))
            }
            TypeCode::Cluster => {
                let mut m = id + 1;
                for _ in 0..self.toc[id as usize].desc {
                    self.free_nested(m, base)?;
                    m = self.next[m as usize];
                }
                Ok(())
            }
            _ => Ok(()),
        }
    }

    /// Frees dope vector `dv` (its elements described by `elem_id`, as in [`Self::resize_dv`])
    /// and the arrays inside it (`cCmdFreeDopeVector`): it goes back on the free list.
    pub fn free_dv(&mut self, dv: u16, elem_id: Option<u16>) -> Result<(), Fault> {
        self.resize_dv(dv, elem_id, 0)?;
        self.dvs[dv as usize] = None;
        self.free.push(dv);
        self.pool.free(dv);
        Ok(())
    }

    /// Sets byte array `dv` (no entry describes it) to `bytes`.
    pub fn set_dv_bytes(&mut self, dv: u16, bytes: &[u8]) -> Result<(), Fault> {
        let count = u16::try_from(bytes.len()).map_err(|_| {
            fault(
                FaultKind::Memory,
                format!("a byte array of {} bytes is longer than 65535", bytes.len()),
            )
        })?;
        self.resize_dv(dv, None, count)?;
        self.dv_mut(dv)?.data.copy_from_slice(bytes);
        Ok(())
    }

    /// A new empty dope vector.
    pub fn alloc_dv(&mut self, elem_size: u16) -> Result<u16, Fault> {
        let dv = Dv {
            elem_size,
            count: 0,
            data: Vec::new(),
        };
        if let Some(i) = self.free.pop() {
            self.dvs[i as usize] = Some(dv);
            self.pool.alloc(i, elem_size);
            return Ok(i);
        }
        if self.dvs.len() >= 0xFFFE || self.pool_bytes() + DV_SIZE > POOL_MAX_SIZE {
            return Err(fault(
                FaultKind::Memory,
                "no room for another dope vector in the 32768-byte pool".into(),
            ));
        }
        self.dvs.push(Some(dv));
        let i = (self.dvs.len() - 1) as u16;
        self.pool.alloc(i, elem_size);
        Ok(i)
    }

    /// Copies an array's raw bytes into another of the same element type (`memmove` path).
    pub fn copy_array(&mut self, dst: Place, src: Place) -> Result<(), Fault> {
        let data = self.array_bytes(src)?.to_vec();
        let count = self.count(src)?;
        self.resize(dst, count)?;
        let out = self.array_bytes_mut(dst)?;
        let n = out.len().min(data.len());
        out[..n].copy_from_slice(&data[..n]);
        Ok(())
    }

    /// Stores `bytes` as the contents of byte array `p` (resized to fit).
    pub fn set_bytes(&mut self, p: Place, bytes: &[u8]) -> Result<(), Fault> {
        if bytes.len() > u16::MAX as usize {
            return Err(fault(
                FaultKind::Memory,
                "array longer than 65535 elements".into(),
            ));
        }
        self.resize(p, bytes.len() as u16)?;
        let out = self.array_bytes_mut(p)?;
        let n = out.len().min(bytes.len());
        out[..n].copy_from_slice(&bytes[..n]);
        Ok(())
    }

    /// The flattened bytes of an entry (`cCmdFlattenToByteArray`): scalars little-endian,
    /// arrays element by element, clusters member by member.
    pub fn flatten(&self, p: Place, out: &mut Vec<u8>) -> Result<(), Fault> {
        let t = self.type_of(p.id)?;
        match t {
            TypeCode::Array => {
                let n = self.count(p)?;
                for i in 0..n as u32 {
                    self.flatten(self.elem(p, i)?, out)?;
                }
            }
            TypeCode::Cluster => {
                let mut m = p.id + 1;
                for _ in 0..self.cluster_count(p.id) {
                    self.flatten(
                        Place {
                            id: m,
                            base: p.base,
                        },
                        out,
                    )?;
                    m = self.next_id(m);
                }
            }
            TypeCode::Void => {}
            t => out.extend_from_slice(self.bytes(p, t.size())?),
        }
        Ok(())
    }

    /// Size of the flattened form; arrays count their current elements.
    pub fn flattened_size(&self, p: Place) -> Result<usize, Fault> {
        let mut v = Vec::new();
        self.flatten(p, &mut v)?;
        Ok(v.len())
    }

    /// Reads the flattened form back (`cCmdUnflattenFromByteArray`): arrays keep their size.
    pub fn unflatten(&mut self, p: Place, bytes: &[u8], at: &mut usize) -> Result<(), Fault> {
        let t = self.type_of(p.id)?;
        match t {
            TypeCode::Array => {
                let n = self.count(p)?;
                for i in 0..n as u32 {
                    let e = self.elem(p, i)?;
                    self.unflatten(e, bytes, at)?;
                }
            }
            TypeCode::Cluster => {
                let mut m = p.id + 1;
                for _ in 0..self.cluster_count(p.id) {
                    self.unflatten(
                        Place {
                            id: m,
                            base: p.base,
                        },
                        bytes,
                        at,
                    )?;
                    m = self.next_id(m);
                }
            }
            TypeCode::Void => {}
            t => {
                let size = t.size();
                let src = bytes
                    .get(*at..*at + size)
                    .ok_or_else(|| fault(FaultKind::Arg, "unflatten source too short".into()))?;
                let src = src.to_vec();
                self.bytes_mut(p, size)?.copy_from_slice(&src);
                *at += size;
            }
        }
        Ok(())
    }

    /// The mutex bytes (owner, wait-queue head, tail) of a static mutex entry.
    pub fn mutex_offset(&self, id: u16) -> Result<usize, Fault> {
        if self.type_of(id)? != TypeCode::Mutex {
            return Err(fault(
                FaultKind::Instr,
                format!("dataspace id {id} is not a mutex"),
            ));
        }
        let at = self.toc[id as usize].desc as usize;
        if at + 4 > self.stat.len() {
            return Err(fault(
                FaultKind::BadPointer,
                format!("mutex {id} is outside the dataspace"),
            ));
        }
        Ok(at)
    }

    /// A static byte (mutex owner).
    pub fn static_byte(&self, at: usize) -> u8 {
        self.stat[at]
    }

    /// Sets a static byte.
    pub fn set_static_byte(&mut self, at: usize, v: u8) {
        self.stat[at] = v;
    }
}

/// A float converted to `ULONG` as LEGO's ARM build of 1.29 does (`cCmdSetValFlt`,
/// `cCmdGetFloat`), truncating toward zero.
///
/// From 0 to 2^32 C defines the result: values from 2^31 up keep their unsigned value (so an
/// SLONG reads them wrapped), where a signed conversion would stop at 2147483647. Above 2^32
/// and for NaN C leaves it undefined; this gives 0xFFFFFFFF and 0, as libgcc's
/// `__aeabi_f2uiz` does.
///
/// A negative float is undefined in C too, and the source cannot settle what IAR's helper
/// (LEGO built 1.29 with IAR EWARM) gives: libgcc's `__aeabi_f2uiz` answers 0, which would make
/// every negative float reach an integer (a motor power, a MOV into a long) as 0, and NXT-G
/// 2.0's float math and NXC's float programs rely on the contrary. nxtbal keeps the signed value
/// (−12.9 → −12, stored as 0xFFFFFFF4), as before; the golden checks leave negative values out.
pub fn float_to_ulong(f: f32) -> u32 {
    if f < 0.0 {
        f as i32 as u32
    } else {
        f as u32
    }
}

/// `cCmdGetFloat`: round half away from zero (`+ 0.5` or `- 0.5`), then `(ULONG)`
/// ([`float_to_ulong`]).
pub fn round_to_ulong(f: f32) -> u32 {
    let r = if f >= 0.0 { f + 0.5 } else { f - 0.5 };
    float_to_ulong(r)
}

#[cfg(test)]
mod tests {
    use super::{float_to_ulong, round_to_ulong};

    #[test]
    fn the_generic_getter_rounds_half_away_from_zero() {
        // schodet's float.expect: -12.9 read by SETOUT is -13.
        assert_eq!(round_to_ulong(-12.9) as i32, -13);
        assert_eq!(round_to_ulong(2.5), 3);
        assert_eq!(round_to_ulong(-2.5) as i32, -3);
        assert_eq!(round_to_ulong(0.49), 0);
        assert_eq!(round_to_ulong(f32::NAN), 0);
    }

    #[test]
    fn floats_reach_longs_through_an_unsigned_32_bit_value() {
        // c_cmd.c cCmdGetFloat returns (ULONG)tempVal, cCmdSetValFlt stores
        // *(ULONG*)pVal = NewVal: 3e9 (exact in a float) is 3000000000, not 2147483647.
        assert_eq!(round_to_ulong(3.0e9), 3_000_000_000);
        assert_eq!(float_to_ulong(3.0e9), 3_000_000_000);
        assert_eq!(float_to_ulong(2_147_483_648.0), 0x8000_0000);
        assert_eq!(float_to_ulong(4_294_967_040.0), 0xFFFF_FF00);
        assert_eq!(float_to_ulong(12.9), 12);
    }
}
