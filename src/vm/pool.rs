//! Command.mod's memory pool (`c_cmd.iom` IOMAPCMD.MemoryPool, 32,768 bytes at offset 52) as
//! the 1.29 firmware lays it out for the running program, for IOMapRead and IOMapWrite.
//!
//! The layout, from `c_cmd.c`:
//! - `cCmdInitPool` fills the whole pool with the word 0xDEADBEEF; a byte nothing has written
//!   since reads as that word's byte (little-endian: EF BE AD DE).
//! - `cCmdReadFileHeader` places the clump records first (`CLUMP_REC`, 28 bytes each on the
//!   ARM), then, aligned to POOL_ALIGN (4), the dataspace: OffsetDS = 52 + that offset, and
//!   the dope-vector array at OffsetDVA = OffsetDS + DVArrayOffset.
//! - `cCmdActivateProgram` inflates the static defaults entry by entry
//!   (`cCmdInflateDSDefaults`: the padding between entries keeps the pool's fill), copies the
//!   file's dynamic defaults (the arrays' initial data and the dope vectors) to the dataspace at
//!   DSStaticSize, links each dope vector back to the one before it, then grows the dope-vector
//!   array by min(Count / 2, 200) free entries (`cCmdGrowDopeVectorArray`): the array moves to
//!   the pool's end, aligned to 4, and the old copy stays where it was.
//! - At run time an array grows in place when the room before the next dope vector's offset
//!   (the dataspace's end for the tail) holds it, and otherwise moves to the pool's end,
//!   aligned to 4, its dope vector to the list's tail (`cCmdDVArrayAlloc`); a new dope vector
//!   comes off the free list, the array growing by DV_ARRAY_GROWTH_COUNT (25) when it is empty
//!   (`cCmdAllocDopeVector`); a freed one goes back on it (`cCmdFreeDopeVector`); when the pool
//!   is full the dataspace is compacted (`cCmdDSCompact`: every array in list order moved down
//!   to the next 4-byte boundary, the bytes it left filled with 0xFF).
//! - The mailboxes' messages and the datalog queue's are byte arrays of the pool too
//!   (`cCmdMessageWrite`, [`super::mailbox`]), allocated, reused and freed the same way.
//!
//! [`Pool`] keeps that bookkeeping (every dope vector's offset and links, the pool and
//! dataspace sizes) beside the [`Dataspace`](super::dataspace::Dataspace), which still holds the
//! values; an IOMapRead writes the static entries, each array and the dope vectors into the
//! image at their places, and an IOMapWrite into a static entry or an array's elements reaches
//! the program's variables. What is left out, and why:
//! - In a clump record only InitFireCount and CurrFireCount (as activated) and DependentCount
//!   are written, and pDependents when it is NULL: CodeStart, CodeEnd, PC and pDependents are
//!   addresses in the brick's flash, which the source cannot settle, and the VM's scheduler
//!   keeps its own state (the run-queue links, awakenTime); those bytes keep the pool's fill.
//! - A byte an array or the dope-vector array left behind when it moved keeps the value it had
//!   when the pool was last read, not the one it had when it moved.
//! - A write into the dope vectors or the clump records is kept in the image only (the next
//!   read rewrites the dope vectors): on a brick it would corrupt the memory manager or the
//!   scheduler, which the VM does not follow.
//! - ClumpScalarDispatchHints (a clump record's byte 15) is left out: the VM dispatches
//!   without it.

use super::dataspace::Dv;
use super::rxe::{
    Program, TocEntry, TypeCode, CLUMP_REC_SIZE, DV_SIZE, NOT_A_DS_ID, POOL_MAX_SIZE,
};

/// `c_cmd.h` NOT_AN_OFFSET: the offset of an array never allocated.
const NOT_AN_OFFSET: u16 = 0xFFFF;
/// `c_cmd.h` DV_ARRAY_GROWTH_COUNT.
const DV_ARRAY_GROWTH_COUNT: usize = 25;
/// `cCmdInitPool`'s fill word.
const FILL: u32 = 0xDEAD_BEEF;
/// The most free dope vectors `cCmdActivateProgram` primes.
const PRIMED_MAX: usize = 200;

/// One DOPE_VECTOR as the firmware keeps it.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
struct Node {
    offset: u16,
    elem_size: u16,
    count: u16,
    back: u16,
    link: u16,
}

impl Node {
    const FREE: Node = Node {
        offset: NOT_AN_OFFSET,
        elem_size: 0,
        count: 0,
        back: NOT_A_DS_ID,
        link: NOT_A_DS_ID,
    };
}

/// The memory pool of the running program.
#[derive(Debug, Clone)]
pub struct Pool {
    image: Vec<u8>,
    /// The dataspace's offset in the pool.
    ds_start: usize,
    /// VarsCmd.DataspaceSize.
    ds_size: usize,
    /// VarsCmd.PoolSize.
    pool_size: usize,
    /// Which static bytes belong to an entry (the rest is padding).
    statics: Vec<bool>,
    nodes: Vec<Node>,
    head: u16,
    tail: u16,
    free_head: u16,
}

/// `n` rounded up to a multiple of 4 (the firmware's ULONG alignment).
pub(super) fn align4(n: usize) -> usize {
    n.div_ceil(4) * 4
}

fn u16_at(bytes: &[u8], at: usize) -> u16 {
    match bytes.get(at..at + 2) {
        Some(b) => u16::from_le_bytes([b[0], b[1]]),
        None => 0,
    }
}

/// Marks the static bytes of entry `id` (a cluster through its members; an array holds its
/// dope-vector index), as `cCmdInflateDSDefaults` writes them.
fn cover(toc: &[TocEntry], next: &[u16], id: usize, mask: &mut [bool]) {
    let Some(e) = toc.get(id) else {
        return;
    };
    if e.type_code == TypeCode::Cluster {
        let mut m = id + 1;
        for _ in 0..e.desc {
            cover(toc, next, m, mask);
            m = next.get(m).map_or(toc.len(), |&n| n as usize);
        }
        return;
    }
    let at = e.desc as usize;
    let end = (at + e.type_code.size()).min(mask.len());
    for b in mask.iter_mut().take(end).skip(at) {
        *b = true;
    }
}

impl Pool {
    /// The pool as `cCmdActivateProgram` leaves it for `program`.
    pub fn new(program: &Program) -> Pool {
        let mut image: Vec<u8> = FILL.to_le_bytes().repeat(POOL_MAX_SIZE / 4);
        for (i, c) in program.clumps.iter().enumerate() {
            let rec = &mut image[i * CLUMP_REC_SIZE..(i + 1) * CLUMP_REC_SIZE];
            rec[12] = c.fire_count;
            rec[13] = c.fire_count;
            rec[24] = c.dependents.len() as u8;
            if c.dependents.is_empty() {
                rec[16..20].fill(0);
            }
        }
        let ds_start = align4(program.clumps.len() * CLUMP_REC_SIZE);
        let static_size = program.static_data.len();
        let mut statics = vec![false; static_size];
        let mut id = 0usize;
        while id < program.toc.len() {
            cover(&program.toc, &program.next, id, &mut statics);
            id = program
                .next
                .get(id)
                .map_or(program.toc.len(), |&n| n as usize);
        }
        let dynamic = &program.dynamic_defaults;
        let dyn_at = ds_start + static_size;
        let dyn_end = (dyn_at + dynamic.len()).min(POOL_MAX_SIZE);
        image[dyn_at.min(dyn_end)..dyn_end]
            .copy_from_slice(&dynamic[..dyn_end - dyn_at.min(dyn_end)]);
        let dva = usize::from(program.dv_array_offset).saturating_sub(static_size);
        let field = |i: usize, f: usize| u16_at(dynamic, dva + i * DV_SIZE + f * 2);
        let mut nodes: Vec<Node> = (0..program.dope_vectors.len())
            .map(|i| Node {
                offset: field(i, 0),
                elem_size: field(i, 1),
                count: field(i, 2),
                back: NOT_A_DS_ID,
                link: field(i, 4),
            })
            .collect();
        // "fix memmgr links": each BackLink the one before it in the list.
        let (mut prev, mut i, mut steps) = (NOT_A_DS_ID, program.mem_head, 0);
        while let Some(n) = nodes.get_mut(usize::from(i)) {
            if steps > program.dope_vectors.len() {
                break;
            }
            n.back = prev;
            prev = i;
            i = n.link;
            steps += 1;
        }
        let mut pool = Pool {
            image,
            ds_start,
            ds_size: usize::from(program.ds_size),
            pool_size: ds_start + usize::from(program.ds_size),
            statics,
            nodes,
            head: program.mem_head,
            tail: prev,
            free_head: NOT_A_DS_ID,
        };
        pool.render_statics(&program.static_data);
        let primed = (usize::from(pool.nodes.first().map_or(0, |n| n.count)) / 2).min(PRIMED_MAX);
        // An activation whose priming does not fit fails with ERR_MEM on a brick; the VM runs
        // the program, and the pool keeps the file's dope-vector array.
        pool.grow(primed);
        pool
    }

    /// OffsetDS: the dataspace's offset in IOMAPCMD.
    pub fn offset_ds(&self) -> usize {
        super::iomap::command::MEMORY_POOL + self.ds_start
    }

    /// OffsetDVA: the dope-vector array's offset in IOMAPCMD.
    pub fn offset_dva(&self) -> usize {
        self.offset_ds() + usize::from(self.nodes.first().map_or(0, |n| n.offset))
    }

    fn render_statics(&mut self, stat: &[u8]) {
        for (i, (&b, &s)) in stat.iter().zip(&self.statics).enumerate() {
            if s {
                self.image[self.ds_start + i] = b;
            }
        }
    }

    fn put(&mut self, at: usize, bytes: &[u8]) {
        let at = at.min(POOL_MAX_SIZE);
        let end = (at + bytes.len()).min(POOL_MAX_SIZE);
        self.image[at..end].copy_from_slice(&bytes[..end - at]);
    }

    fn render_nodes(&mut self) {
        let mut at = self.ds_start + usize::from(self.nodes.first().map_or(0, |n| n.offset));
        for i in 0..self.nodes.len() {
            let n = self.nodes[i];
            let mut b = [0u8; DV_SIZE];
            for (f, v) in [n.offset, n.elem_size, n.count, n.back, n.link]
                .iter()
                .enumerate()
            {
                b[f * 2..f * 2 + 2].copy_from_slice(&v.to_le_bytes());
            }
            self.put(at, &b);
            at += DV_SIZE;
        }
    }

    /// The pool's bytes now: the static entries' and the arrays' values and the dope vectors
    /// written at their places.
    pub fn render(&mut self, stat: &[u8], dvs: &[Option<Dv>]) -> &[u8] {
        self.render_statics(stat);
        for (i, dv) in dvs.iter().enumerate().skip(1) {
            if let (Some(d), Some(n)) = (dv, self.nodes.get(i))
                && n.offset != NOT_AN_OFFSET
            {
                self.put(self.ds_start + usize::from(n.offset), &d.data);
            }
        }
        self.render_nodes();
        &self.image
    }

    /// IOMapWrite's bytes at `at` in the pool: kept in the image; those of a static entry or
    /// an array's elements also reach the dataspace's values.
    pub fn write(&mut self, at: usize, bytes: &[u8], stat: &mut [u8], dvs: &mut [Option<Dv>]) {
        for (k, &b) in bytes.iter().enumerate() {
            let p = at + k;
            if let Some(slot) = self.image.get_mut(p) {
                *slot = b;
            }
            let Some(rel) = p.checked_sub(self.ds_start) else {
                continue;
            };
            if rel < stat.len() {
                if self.statics[rel] {
                    stat[rel] = b;
                }
                continue;
            }
            let hit = dvs.iter_mut().enumerate().skip(1).find_map(|(i, dv)| {
                let n = self.nodes.get(i)?;
                let d = dv.as_mut()?;
                let from = usize::from(n.offset);
                (n.offset != NOT_AN_OFFSET && rel >= from && rel < from + d.data.len())
                    .then(|| (d, rel - from))
            });
            if let Some((d, i)) = hit {
                d.data[i] = b;
            }
        }
    }

    fn unlink(&mut self, i: u16) {
        let n = self.nodes[usize::from(i)];
        if i == self.head {
            self.head = n.link;
            if let Some(h) = self.nodes.get_mut(usize::from(n.link)) {
                h.back = NOT_A_DS_ID;
            }
        } else {
            if let Some(p) = self.nodes.get_mut(usize::from(n.back)) {
                p.link = n.link;
            }
            if let Some(q) = self.nodes.get_mut(usize::from(n.link)) {
                q.back = n.back;
            }
        }
        if i == self.tail {
            self.tail = n.back;
        }
    }

    /// `cCmdMemMgrInsertAtTail`.
    fn insert_at_tail(&mut self, i: u16) {
        if let Some(t) = self.nodes.get_mut(usize::from(self.tail)) {
            t.link = i;
        }
        let n = &mut self.nodes[usize::from(i)];
        n.back = self.tail;
        n.link = NOT_A_DS_ID;
        self.tail = i;
    }

    /// `cCmdMemMgrMoveToTail`.
    fn move_to_tail(&mut self, i: u16) {
        if i != self.tail {
            self.unlink(i);
            self.insert_at_tail(i);
        }
    }

    /// Room for `size` more bytes at the pool's end, aligned to 4 (the pool and the dataspace
    /// both): their offset in the dataspace, or None (ERR_MEM).
    fn take(&mut self, size: usize) -> Option<u16> {
        self.pool_size = align4(self.pool_size);
        self.ds_size = align4(self.ds_size);
        if self.pool_size + size >= POOL_MAX_SIZE {
            return None;
        }
        let at = self.pool_size - self.ds_start;
        self.pool_size += size;
        self.ds_size += size;
        Some(at as u16)
    }

    /// `cCmdGrowDopeVectorArray`: `n` more free dope vectors, the array moved to the pool's end.
    fn grow(&mut self, n: usize) -> bool {
        let old = self.nodes.len();
        if old == 0 {
            return false;
        }
        let Some(at) = self.take((old + n) * DV_SIZE) else {
            return false;
        };
        // The old copy stays behind as it was.
        self.render_nodes();
        self.nodes[0].offset = at;
        self.nodes[0].count = (old + n) as u16;
        self.nodes.resize(old + n, Node::FREE);
        for i in (old..old + n).rev() {
            if let Some(f) = self.nodes.get_mut(usize::from(self.free_head)) {
                f.back = i as u16;
            }
            self.nodes[i].link = self.free_head;
            self.free_head = i as u16;
        }
        self.move_to_tail(0);
        true
    }

    /// `cCmdAllocDopeVector` of the dope vector the VM took (`index`, the free list's head).
    pub fn alloc(&mut self, index: u16, elem_size: u16) {
        if self.free_head == NOT_A_DS_ID && !self.grow(DV_ARRAY_GROWTH_COUNT) {
            self.compact();
            self.grow(DV_ARRAY_GROWTH_COUNT);
        }
        let i = usize::from(index);
        if index != self.free_head || i >= self.nodes.len() {
            // Not the firmware's choice (the VM's pool check refused where the firmware's did
            // not): a dope vector of its own, outside the lists.
            self.nodes.resize(self.nodes.len().max(i + 1), Node::FREE);
        } else {
            self.free_head = self.nodes[i].link;
            if let Some(f) = self.nodes.get_mut(usize::from(self.free_head)) {
                f.back = NOT_A_DS_ID;
            }
            self.insert_at_tail(index);
        }
        let n = &mut self.nodes[i];
        n.offset = NOT_AN_OFFSET;
        n.elem_size = elem_size;
        n.count = 0;
    }

    /// `cCmdFreeDopeVector`.
    pub fn free(&mut self, index: u16) {
        if usize::from(index) >= self.nodes.len() {
            return;
        }
        self.unlink(index);
        if let Some(f) = self.nodes.get_mut(usize::from(self.free_head)) {
            f.back = index;
        }
        self.nodes[usize::from(index)] = Node {
            link: self.free_head,
            ..Node::FREE
        };
        self.free_head = index;
    }

    /// `cCmdDVArrayAlloc` to `count` elements, compacting and trying again when the pool is
    /// full (`cCmdInterpFromClump` on ERR_MEM).
    pub fn resize(&mut self, index: u16, count: u16) {
        if !self.array_alloc(index, count) {
            self.compact();
            self.array_alloc(index, count);
        }
    }

    fn array_alloc(&mut self, index: u16, count: u16) -> bool {
        let Some(&n) = self.nodes.get(usize::from(index)) else {
            return true;
        };
        if count <= n.count {
            self.nodes[usize::from(index)].count = count;
            return true;
        }
        let size = usize::from(count) * usize::from(n.elem_size);
        if n.offset != NOT_AN_OFFSET {
            // UWORD arithmetic, as the firmware's: a next dope vector never allocated
            // (NOT_AN_OFFSET) leaves all the room up to 0xFFFF.
            let room = match self.nodes.get(usize::from(n.link)) {
                Some(next) => next.offset.wrapping_sub(n.offset),
                None => (self.ds_size as u16).wrapping_sub(n.offset),
            };
            if size <= usize::from(room) {
                self.nodes[usize::from(index)].count = count;
                return true;
            }
        }
        let Some(at) = self.take(size) else {
            return false;
        };
        let node = &mut self.nodes[usize::from(index)];
        node.offset = at;
        node.count = count;
        self.move_to_tail(index);
        true
    }

    /// `cCmdDSCompact`.
    fn compact(&mut self) {
        let mut new_offset = self.statics.len();
        let (mut i, mut steps) = (self.head, 0);
        while let Some(&n) = self.nodes.get(usize::from(i)) {
            if steps > self.nodes.len() {
                break;
            }
            steps += 1;
            new_offset = align4(new_offset);
            if n.offset != NOT_AN_OFFSET {
                let size = usize::from(n.elem_size) * usize::from(n.count);
                let cur = usize::from(n.offset);
                if cur != new_offset {
                    // The bytes left behind that the moved copy does not cover: 0xFF.
                    let (from, len) = if new_offset + size > cur {
                        (
                            new_offset + size,
                            size.saturating_sub(new_offset + size - cur),
                        )
                    } else {
                        (cur, size)
                    };
                    let at = (self.ds_start + from).min(POOL_MAX_SIZE);
                    let end = (at + len).min(POOL_MAX_SIZE);
                    self.image[at..end].fill(0xFF);
                    self.nodes[usize::from(i)].offset = new_offset as u16;
                }
                new_offset += size;
            }
            i = n.link;
        }
        let delta = self.ds_size.saturating_sub(new_offset);
        self.pool_size -= delta;
        self.ds_size -= delta;
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::vm::rxe::{ClumpRecord, DopeVector};

    fn word(v: u16) -> [u8; 2] {
        v.to_le_bytes()
    }

    /// A program of one clump and a dataspace of 32 bytes: an array of UBYTE at 0 (dope vector
    /// 1, three bytes at 8), padding at 2..4, an SLONG at 4; the dynamic part the array's data
    /// and, at 12, the DV array (DV 1 then DV 0 in the memory manager's list).
    fn program() -> Program {
        let entry = |type_code, desc| TocEntry {
            type_code,
            flags: 0,
            desc,
        };
        let dv = |elem_size, count| DopeVector {
            elem_size,
            count,
            data: Vec::new(),
        };
        let mut dynamic = vec![0xA, 0xB, 0xC, 0];
        for node in [[12, 10, 2, 0xFFFF, 0xFFFF], [8, 1, 3, 0xFFFF, 0]] {
            for f in node {
                dynamic.extend(word(f));
            }
        }
        Program {
            version: (0, 6),
            toc: vec![
                entry(TypeCode::Array, 0),
                entry(TypeCode::UByte, 0),
                entry(TypeCode::SLong, 4),
            ],
            next: vec![2, 2, 3],
            elem_size: vec![1, 0, 0],
            ds_size: 32,
            static_data: vec![1, 0, 0, 0, 0x11, 0x22, 0x33, 0x44],
            dope_vectors: vec![dv(10, 0), dv(1, 3)],
            dynamic_defaults: dynamic,
            dv_array_offset: 12,
            mem_head: 1,
            clumps: vec![ClumpRecord {
                fire_count: 0,
                code_start: 0,
                code_end: 1,
                dependents: Vec::new(),
            }],
            code: vec![0],
        }
    }

    fn dvs(counts: &[(u16, u16)]) -> Vec<Option<Dv>> {
        counts
            .iter()
            .map(|&(elem_size, count)| {
                Some(Dv {
                    elem_size,
                    count,
                    data: vec![0x5A; usize::from(elem_size * count)],
                })
            })
            .collect()
    }

    #[test]
    fn activation_lays_out_the_pool_as_the_loader_does() {
        let p = program();
        let mut pool = Pool::new(&p);
        // cCmdReadFileHeader: one CLUMP_REC (28 bytes), the dataspace at 28; OffsetDS from
        // IOMapCmd's start (MemoryPool at 52).
        assert_eq!(pool.offset_ds(), 80);
        // cCmdGrowDopeVectorArray(2 / 2): PoolSize 28 + 32 = 60, the DV array (3 x 10 bytes)
        // moved there, DataspaceSize 62, PoolSize 90; the new DV 2 the free list's head.
        assert_eq!(pool.offset_dva(), 80 + 32);
        assert_eq!((pool.ds_size, pool.pool_size, pool.free_head), (62, 90, 2));
        assert_eq!((pool.head, pool.tail), (1, 0));
        assert_eq!(pool.nodes[1].back, NOT_A_DS_ID);
        assert_eq!(pool.nodes[0].back, 1, "fix memmgr links");
        let stat = p.static_data.clone();
        let img = pool.render(&stat, &dvs(&[(10, 0), (1, 3)])).to_vec();
        let fill = FILL.to_le_bytes();
        // The clump record: InitFireCount, CurrFireCount, DependentCount 0, pDependents NULL;
        // CodeStart (a flash address) keeps cCmdInitPool's fill.
        assert_eq!(img[12..14], [0, 0]);
        assert_eq!((img[24], &img[16..20]), (0, &[0u8; 4][..]));
        assert_eq!(img[0..4], fill);
        // cCmdInflateDSDefaults writes the entries, not the padding between them.
        assert_eq!(img[28..30], [1, 0]);
        assert_eq!(img[30..32], fill[2..4]);
        assert_eq!(img[32..36], [0x11, 0x22, 0x33, 0x44]);
        // The array's data where its dope vector puts it; the old DV array's copy stays.
        assert_eq!(img[36..39], [0x5A; 3]);
        assert_eq!(img[40..42], word(12));
        // The DV array at OffsetDVA: DV 0 (Offset 32, ElemSize 10, Count 3, BackLink 1, Link
        // none), then the free DV 2 (NOT_AN_OFFSET, 0, 0).
        assert_eq!(img[60..70], [32, 0, 10, 0, 3, 0, 1, 0, 0xFF, 0xFF]);
        assert_eq!(img[80..86], [0xFF, 0xFF, 0, 0, 0, 0]);
    }

    #[test]
    fn arrays_grow_in_place_move_to_the_end_and_compact_as_the_memory_manager_does() {
        let p = program();
        let mut pool = Pool::new(&p);
        // cCmdAllocDopeVector: DV 2 off the free list, at the list's tail.
        pool.alloc(2, 4);
        assert_eq!(
            (pool.free_head, pool.tail, pool.nodes[2].back),
            (NOT_A_DS_ID, 2, 0)
        );
        // cCmdDVArrayAlloc, never allocated: PoolSize 90 -> 92 and DataspaceSize 62 -> 64
        // (SIZE_ULONG), the array at 64.
        pool.resize(2, 2);
        assert_eq!((pool.nodes[2].offset, pool.ds_size), (64, 72));
        // DV 1 at 8, the next DV (0) at 32: 24 bytes in place.
        pool.resize(1, 24);
        assert_eq!(pool.nodes[1].offset, 8);
        // 30 do not fit: to the pool's end (100 - 28 = 72), DV 1 to the tail.
        pool.resize(1, 30);
        assert_eq!(
            (pool.nodes[1].offset, pool.ds_size, pool.pool_size),
            (72, 102, 130)
        );
        assert_eq!((pool.head, pool.tail), (0, 1));
        // cCmdDSCompact from DSStaticSize 8, in list order: DV 0 (30 bytes) to 8, DV 2 to 40,
        // DV 1 to 48; DataspaceSize 78, PoolSize 106; the bytes left behind 0xFF.
        pool.compact();
        let offsets = [0, 2, 1].map(|i| pool.nodes[i].offset);
        assert_eq!(offsets, [8, 40, 48]);
        assert_eq!((pool.ds_size, pool.pool_size), (78, 106));
        assert_eq!(pool.offset_dva(), 80 + 8);
        let img = pool
            .render(&p.static_data, &dvs(&[(10, 0), (1, 30), (4, 2)]))
            .to_vec();
        assert_eq!(img[28 + 38..28 + 40], [0xFF, 0xFF], "DV 0's old bytes");
        assert!(img[28 + 78..28 + 102].iter().all(|&b| b == 0xFF), "DV 1's");
        assert_eq!(img[28 + 102..28 + 104], FILL.to_le_bytes()[2..4]);
        // cCmdFreeDopeVector: out of the list, onto the free list.
        pool.free(2);
        assert_eq!(
            (pool.free_head, pool.nodes[0].link, pool.nodes[1].back),
            (2, 1, 0)
        );
        assert_eq!(pool.nodes[2].offset, NOT_AN_OFFSET);
    }

    #[test]
    fn a_write_reaches_the_entries_and_the_arrays_but_not_the_padding() {
        let p = program();
        let mut pool = Pool::new(&p);
        let mut stat = p.static_data.clone();
        let mut arrays = dvs(&[(10, 0), (1, 3)]);
        // Pool offsets: the SLONG at 28 + 4, the padding at 28 + 2, DV 1's data at 28 + 8.
        pool.write(28 + 2, &[7, 7, 1, 2, 3, 4, 9], &mut stat, &mut arrays);
        assert_eq!(stat, [1, 0, 0, 0, 1, 2, 3, 4]);
        assert_eq!(arrays[1].as_ref().unwrap().data, [9, 0x5A, 0x5A]);
    }
}
