//! The interpreter: one instruction at a time, with the firmware's semantics (`c_cmd.c`).
//!
//! Integer operations work on 32-bit values (each source extended by its type) and the result
//! is cut to the destination's width; division and modulo are signed only when both operands
//! are signed, x/0 = 0 and x%0 = x; comparisons are unsigned when either type is unsigned. If
//! any operand or the destination is a float, the operation is done in `f32`.

use super::dataspace::Place;
use super::io::{INPUT_FIELDS, INPUT_PORTS, OUTPUT_FIELDS, OUTPUT_PORTS};
use super::opcodes::{op, Instr, Short};
use super::rxe::{TypeCode, NOT_A_DS_ID};
use super::{Exec, Fault, FaultKind, Flow, Io, Queue};

const NA: u16 = NOT_A_DS_ID;

fn err(kind: FaultKind, msg: impl Into<String>) -> Fault {
    Fault::new(kind, msg.into())
}

fn top(id: u16) -> Place {
    Place::top(id)
}

/// `cCmdCompare`: unsigned if either type is unsigned (odd type code).
pub(super) fn compare(cc: u8, a: u32, b: u32, ta: TypeCode, tb: TypeCode) -> bool {
    if ta.compares_unsigned() || tb.compares_unsigned() {
        cmp_by(cc, a.cmp(&b))
    } else {
        cmp_by(cc, (a as i32).cmp(&(b as i32)))
    }
}

fn cmp_by(cc: u8, o: std::cmp::Ordering) -> bool {
    use std::cmp::Ordering::*;
    match cc {
        0 => o == Less,
        1 => o == Greater,
        2 => o != Greater,
        3 => o != Less,
        4 => o == Equal,
        5 => o != Equal,
        _ => false,
    }
}

fn cmp_f32(cc: u8, a: f32, b: f32) -> bool {
    match cc {
        0 => a < b,
        1 => a > b,
        2 => a <= b,
        3 => a >= b,
        4 => a == b,
        5 => a != b,
        _ => false,
    }
}

/// `cCmdBinop` on 32-bit integers.
fn binop_int(code: u8, cc: u8, l: u32, r: u32, tl: TypeCode, tr: TypeCode) -> u32 {
    match code {
        op::ADD => l.wrapping_add(r),
        op::SUB => l.wrapping_sub(r),
        op::MUL => l.wrapping_mul(r),
        op::DIV => {
            if r == 0 {
                0
            } else if tl.is_signed() && tr.is_signed() {
                (l as i32).wrapping_div(r as i32) as u32
            } else {
                // C converts the signed side to unsigned when the other is unsigned.
                l / r
            }
        }
        op::MOD => {
            if r == 0 {
                l
            } else if tl.is_signed() && tr.is_signed() {
                (l as i32).wrapping_rem(r as i32) as u32
            } else {
                l % r
            }
        }
        op::AND => l & r,
        op::OR => l | r,
        op::XOR => l ^ r,
        op::CMP => compare(cc, l, r, tl, tr) as u32,
        _ => 0,
    }
}

/// `cCmdBinopFlt`.
fn binop_f32(code: u8, cc: u8, l: f32, r: f32) -> f32 {
    match code {
        op::ADD => l + r,
        op::SUB => l - r,
        op::MUL => l * r,
        op::DIV => {
            if r == 0.0 {
                0.0
            } else {
                l / r
            }
        }
        op::MOD => {
            if r == 0.0 {
                l
            } else {
                let (a, b) = (l as i32, r as i32);
                if b == 0 {
                    // (SLONG)r truncated to 0: the ARM's division helper answers 0.
                    0.0
                } else {
                    a.wrapping_rem(b) as f32
                }
            }
        }
        op::AND => ((l as i32) & (r as i32)) as f32,
        op::OR => ((l as i32) | (r as i32)) as f32,
        op::XOR => ((l as i32) ^ (r as i32)) as f32,
        op::CMP => cmp_f32(cc, l, r) as u8 as f32,
        _ => 0.0,
    }
}

impl<I: Io> Exec<'_, I> {
    /// Executes the instruction at `pc` of clump `c`, whose code is `start..end`.
    pub(super) fn step(
        &mut self,
        c: u8,
        pc: usize,
        _start: usize,
        end: usize,
    ) -> Result<Flow, Fault> {
        let decoded = self.fetch(pc, end)?;
        let (instr, len) = &*decoded;
        let len = *len as i32;
        match instr {
            Instr::Short { op, args } => match op {
                Short::Mov => {
                    self.check_ids(args)?;
                    self.cmd_move(args[0], args[1])?;
                    Ok(Flow::Next(len))
                }
                Short::Acquire => self.acquire(c, args[0], len),
                Short::Release => self.release(args[0], len),
                Short::SubCall => self.subcall(c, args[0], args[1], len),
            },
            Instr::Long { info, cc, args } => {
                let cc = *cc;
                let a = |i: usize| args[i];
                match info.code {
                    // ---- size 4
                    op::JMP => Ok(Flow::Next(a(0) as i16 as i32)),
                    op::ACQUIRE => self.acquire(c, a(0), len),
                    op::RELEASE => self.release(a(0), len),
                    op::SUBRET => {
                        self.check_ids(&[a(0)])?;
                        let caller = self.ds.get(top(a(0)))? as u8;
                        self.dequeue_run(c);
                        if caller as usize >= self.clumps.len()
                            || self.queued[caller as usize] != Queue::None
                        {
                            return Err(err(
                                FaultKind::Instr,
                                format!("subret to clump {caller}, which does not exist or is already queued"),
                            ));
                        }
                        self.enqueue_run(caller);
                        Ok(Flow::Done)
                    }
                    op::FINCLUMPIMMED => {
                        self.dequeue_run(c);
                        self.fire(a(0) as u8)?;
                        if a(0) > 0xFF {
                            return Err(err(FaultKind::Instr, format!("exitto clump {}", a(0))));
                        }
                        Ok(Flow::Done)
                    }
                    op::GETTICK => {
                        self.check_ids(&[a(0)])?;
                        let tick = self.tick();
                        self.ds.set(top(a(0)), tick)?;
                        Ok(Flow::Next(len))
                    }
                    op::STOP => {
                        if a(0) == NA {
                            return Ok(Flow::Stop);
                        }
                        self.check_ids(&[a(0)])?;
                        if self.ds.get(top(a(0)))? > 0 {
                            Ok(Flow::Stop)
                        } else {
                            Ok(Flow::Next(len))
                        }
                    }
                    // ---- size 6
                    op::NEG | op::NOT | op::TST | op::SQRT | op::ABS => {
                        self.check_ids(&args[..2])?;
                        self.poly_unop2(info.code, cc, top(a(0)), top(a(1)))?;
                        Ok(Flow::Next(len))
                    }
                    op::MOV => {
                        self.check_ids(&args[..2])?;
                        self.cmd_move(a(0), a(1))?;
                        Ok(Flow::Next(len))
                    }
                    op::SET => {
                        self.check_ids(&[a(0)])?;
                        self.ds.set(top(a(0)), a(1) as u32)?;
                        Ok(Flow::Next(len))
                    }
                    op::BRTST => {
                        let branch = if a(1) == NA {
                            matches!(cc, 2..=4)
                        } else {
                            self.check_ids(&[a(1)])?;
                            let v = self.ds.get(top(a(1)))? as i32;
                            cmp_by(cc, v.cmp(&0))
                        };
                        Ok(Flow::Next(if branch { a(0) as i16 as i32 } else { len }))
                    }
                    op::FINCLUMP => {
                        self.dequeue_run(c);
                        self.schedule_dependents(c, a(0) as i16, a(1) as i16)?;
                        Ok(Flow::Done)
                    }
                    op::SUBCALL => self.subcall(c, a(0), a(1), len),
                    op::ARRSIZE => {
                        self.check_ids(&args[..2])?;
                        let n = self.ds.count(top(a(1)))?;
                        self.ds.set(top(a(0)), n as u32)?;
                        Ok(Flow::Next(len))
                    }
                    op::SYSCALL => {
                        self.check_ids(&[a(1)])?;
                        self.syscall(a(0), a(1))?;
                        Ok(Flow::Next(len))
                    }
                    op::FLATTEN => {
                        self.check_ids(&args[..2])?;
                        let mut bytes = Vec::new();
                        self.ds.flatten(top(a(1)), &mut bytes)?;
                        bytes.push(0);
                        self.ds.set_bytes(top(a(0)), &bytes)?;
                        Ok(Flow::Next(len))
                    }
                    op::NUMTOSTRING => {
                        self.check_ids(&args[..2])?;
                        let text = self.num_to_string(top(a(1)))?;
                        let mut bytes = text.into_bytes();
                        bytes.push(0);
                        self.ds.set_bytes(top(a(0)), &bytes)?;
                        Ok(Flow::Next(len))
                    }
                    op::STRTOBYTEARR => {
                        self.check_ids(&args[..2])?;
                        let src = self.ds.array_bytes(top(a(1)))?.to_vec();
                        if !src.is_empty() {
                            self.ds.set_bytes(top(a(0)), &src[..src.len() - 1])?;
                        }
                        Ok(Flow::Next(len))
                    }
                    op::BYTEARRTOSTR => {
                        self.check_ids(&args[..2])?;
                        let mut src = self.ds.array_bytes(top(a(1)))?.to_vec();
                        src.push(0);
                        self.ds.set_bytes(top(a(0)), &src)?;
                        Ok(Flow::Next(len))
                    }
                    op::WAIT => {
                        let ms = if a(1) == NA {
                            0
                        } else {
                            self.check_ids(&[a(1)])?;
                            self.ds.get(top(a(1)))?
                        };
                        if a(0) != NA {
                            self.check_ids(&[a(0)])?;
                            let tick = self.tick();
                            self.ds.set(top(a(0)), tick)?;
                        }
                        if ms == 0 {
                            Ok(Flow::Rotate(len))
                        } else {
                            self.dequeue_run(c);
                            self.clumps[c as usize].wake_ms = self.tick().wrapping_add(ms);
                            self.rest_q.push(c);
                            self.queued[c as usize] = Queue::Rest;
                            Ok(Flow::Suspend(len))
                        }
                    }
                    // ---- size 8
                    op::ADD
                    | op::SUB
                    | op::MUL
                    | op::DIV
                    | op::MOD
                    | op::AND
                    | op::OR
                    | op::XOR => {
                        self.check_ids(&args[..3])?;
                        self.poly_binop(info.code, cc, top(a(0)), top(a(1)), top(a(2)))?;
                        Ok(Flow::Next(len))
                    }
                    op::CMP => {
                        self.check_ids(&args[..3])?;
                        let (t1, t2, t3) = (
                            self.ds.type_of(a(0))?,
                            self.ds.type_of(a(1))?,
                            self.ds.type_of(a(2))?,
                        );
                        if t2.is_aggregate() && t3.is_aggregate() && !t1.is_aggregate() {
                            let b = self.compare_aggregates(cc, top(a(1)), top(a(2)))?;
                            self.ds.set(top(a(0)), b as u32)?;
                        } else {
                            self.poly_binop(op::CMP, cc, top(a(0)), top(a(1)), top(a(2)))?;
                        }
                        Ok(Flow::Next(len))
                    }
                    op::BRCMP => {
                        self.check_ids(&args[1..3])?;
                        let b = self.compare_aggregates(cc, top(a(1)), top(a(2)))?;
                        Ok(Flow::Next(if b { a(0) as i16 as i32 } else { len }))
                    }
                    op::INDEX => {
                        self.check_ids(&args[..2])?;
                        let i = if a(2) == NA {
                            0
                        } else {
                            self.check_ids(&[a(2)])?;
                            self.ds.get(top(a(2)))?
                        };
                        let n = self.ds.count(top(a(1)))? as u32;
                        if i >= n {
                            return Err(err(
                                FaultKind::Arg,
                                format!("index {i} of an array of {n} elements"),
                            ));
                        }
                        let e = self.ds.elem(top(a(1)), i)?;
                        self.poly_unop2(op::MOV, 0, top(a(0)), e)?;
                        Ok(Flow::Next(len))
                    }
                    op::ARRINIT => {
                        self.check_ids(&args[..2])?;
                        let n = if a(2) == NA {
                            0
                        } else {
                            self.check_ids(&[a(2)])?;
                            self.ds.get(top(a(2)))?
                        };
                        let dst = top(a(0));
                        if self.ds.type_of(a(0))? != TypeCode::Array {
                            return Err(err(FaultKind::Arg, "arrinit into a non-array"));
                        }
                        self.ds.resize(dst, n as u16)?;
                        for i in 0..n as u16 as u32 {
                            let e = self.ds.elem(dst, i)?;
                            if self.ds.type_of(a(1))?.is_int() {
                                let v = self.ds.get(top(a(1)))?;
                                self.ds.set(e, v)?;
                            } else {
                                self.poly_unop2(op::MOV, 0, e, top(a(1)))?;
                            }
                        }
                        Ok(Flow::Next(len))
                    }
                    op::SETIN | op::GETIN | op::GETOUT => {
                        self.check_ids(&args[..2])?;
                        self.io_get_set(info.code, a(0), a(1), a(2))?;
                        Ok(Flow::Next(len))
                    }
                    // ---- size 10 and more
                    op::REPLACE => {
                        self.replace(args)?;
                        Ok(Flow::Next(len))
                    }
                    op::ARRSUBSET => {
                        self.arrsubset(args)?;
                        Ok(Flow::Next(len))
                    }
                    op::STRSUBSET => {
                        self.strsubset(args)?;
                        Ok(Flow::Next(len))
                    }
                    op::SETOUT => {
                        self.setout(args)?;
                        Ok(Flow::Next(len))
                    }
                    op::ARRBUILD => {
                        self.arrbuild(args)?;
                        Ok(Flow::Next(len))
                    }
                    op::STRCAT => {
                        self.strcat(args)?;
                        Ok(Flow::Next(len))
                    }
                    op::UNFLATTEN => {
                        self.unflatten(args)?;
                        Ok(Flow::Next(len))
                    }
                    op::STRINGTONUM => {
                        self.string_to_num(args)?;
                        Ok(Flow::Next(len))
                    }
                    other => Err(err(
                        FaultKind::Instr,
                        format!("opcode {other:#04x} is not implemented"),
                    )),
                }
            }
        }
    }

    /// Every id must be a TOC entry (the firmware would read stray memory otherwise).
    fn check_ids(&self, ids: &[u16]) -> Result<(), Fault> {
        for &id in ids {
            self.ds.type_of(id)?;
        }
        Ok(())
    }

    fn acquire(&mut self, c: u8, id: u16, len: i32) -> Result<Flow, Fault> {
        let at = self.ds.mutex_offset(id)?;
        if self.ds.static_byte(at) == super::NOT_A_CLUMP {
            self.ds.set_static_byte(at, c);
            Ok(Flow::Next(len))
        } else {
            self.dequeue_run(c);
            self.waits.entry(at).or_default().push_back(c);
            self.queued[c as usize] = Queue::Mutex;
            Ok(Flow::Suspend(len))
        }
    }

    fn release(&mut self, id: u16, len: i32) -> Result<Flow, Fault> {
        let at = self.ds.mutex_offset(id)?;
        let next = self.waits.get_mut(&at).and_then(|q| q.pop_front());
        match next {
            Some(w) => {
                self.ds.set_static_byte(at, w);
                self.enqueue_run(w);
            }
            None => self.ds.set_static_byte(at, super::NOT_A_CLUMP),
        }
        Ok(Flow::Next(len))
    }

    fn subcall(&mut self, c: u8, callee: u16, ret: u16, len: i32) -> Result<Flow, Fault> {
        self.check_ids(&[ret])?;
        if callee as usize >= self.clumps.len() || self.queued[callee as usize] != Queue::None {
            return Err(err(
                FaultKind::Instr,
                format!("subcall to clump {callee}, which does not exist or is already queued"),
            ));
        }
        self.ds.set(top(ret), c as u32)?;
        self.dequeue_run(c);
        self.enqueue_run(callee as u8);
        Ok(Flow::Suspend(len))
    }

    /// `cCmdMove`: same-type integers copied, different integers extended then cut, floats to
    /// integers **truncated**, arrays of integers copied, other aggregates element by element.
    pub(super) fn cmd_move(&mut self, dst: u16, src: u16) -> Result<(), Fault> {
        let (t1, t2) = (self.ds.type_of(dst)?, self.ds.type_of(src)?);
        let (d, s) = (top(dst), top(src));
        if (t1.is_int() || t1 == TypeCode::Float) && (t2.is_int() || t2 == TypeCode::Float) {
            if t1 == TypeCode::Float || t2 == TypeCode::Float {
                let f = self.ds.get_f32(s)?;
                return self.ds.set_f32(d, f);
            }
            let v = self.ds.get(s)?;
            return self.ds.set(d, v);
        }
        if t1 == TypeCode::Array && t2 == TypeCode::Array {
            let (e1, e2) = (self.ds.type_of(dst + 1)?, self.ds.type_of(src + 1)?);
            if e1.is_int() && e1 == e2 {
                return self.ds.copy_array(d, s);
            }
        }
        self.poly_unop2(op::MOV, 0, d, s)
    }

    /// `cCmdInterpPolyUnop2`: MOV, NEG, NOT, TST, SQRT, ABS on scalars, and element by element
    /// on aggregates.
    pub(super) fn poly_unop2(&mut self, code: u8, cc: u8, d: Place, s: Place) -> Result<(), Fault> {
        let (t1, t2) = (self.ds.type_of(d.id)?, self.ds.type_of(s.id)?);
        if !t2.is_aggregate() {
            if t1.is_aggregate() {
                // c_cmd.c cCmdInterpPolyUnop2: the scalar case resolves the aggregate's own
                // entry and sets it through SetProcArray[TC_ARRAY or TC_CLUSTER], which is
                // cCmdSetError: NXT_BREAK, empty in release builds (c_cmd.h). Nothing changes.
                return Ok(());
            }
            if t1 == TypeCode::Float || t2 == TypeCode::Float {
                let x = self.ds.get_f32(s)?;
                let y = match code {
                    op::MOV => x,
                    op::NEG => -x,
                    op::NOT => (x == 0.0) as u8 as f32,
                    op::TST => cmp_f32(cc, x, 0.0) as u8 as f32,
                    op::ABS => x.abs(),
                    op::SQRT => x.sqrt(),
                    _ => 0.0,
                };
                return self.ds.set_f32(d, y);
            }
            let x = self.ds.get(s)?;
            let y = match code {
                op::MOV => x,
                op::NEG => (x as i32).wrapping_neg() as u32,
                op::NOT => (x == 0) as u32,
                op::TST => compare(cc, x, 0, t2, t2) as u32,
                op::ABS => (x as i32).wrapping_abs() as u32,
                // SQRT of an integer: the firmware's integer table has no SQRT (answers 0).
                _ => 0,
            };
            return self.ds.set(d, y);
        }
        if t1 == TypeCode::Array && t2 == TypeCode::Array {
            let (e1, e2) = (self.ds.type_of(d.id + 1)?, self.ds.type_of(s.id + 1)?);
            if e1.is_int() && e1 == e2 && code == op::MOV {
                return self.ds.copy_array(d, s);
            }
        }
        let count = match t2 {
            TypeCode::Array => self.ds.count(s)?,
            _ => self.ds.cluster_count(s.id),
        };
        match t1 {
            TypeCode::Array => {
                if t2 != TypeCode::Array {
                    return Err(err(FaultKind::Arg, "a cluster into an array"));
                }
                self.ds.resize(d, count)?;
                for i in 0..count as u32 {
                    let (de, se) = (self.ds.elem(d, i)?, self.ds.elem(s, i)?);
                    self.poly_unop2(code, cc, de, se)?;
                }
            }
            TypeCode::Cluster => {
                // Cluster members pair up with the source's members (or its elements).
                let n = self.ds.cluster_count(d.id);
                let mut dm = d.id + 1;
                let mut sm = s.id + 1;
                for i in 0..n {
                    let se = if t2 == TypeCode::Array {
                        if i as u32 >= count as u32 {
                            break;
                        }
                        self.ds.elem(s, i as u32)?
                    } else {
                        if i >= count {
                            break;
                        }
                        Place {
                            id: sm,
                            base: s.base,
                        }
                    };
                    self.poly_unop2(
                        code,
                        cc,
                        Place {
                            id: dm,
                            base: d.base,
                        },
                        se,
                    )?;
                    dm = self.ds.next_id(dm);
                    // An array's elements are reached by index: only a cluster's members walk.
                    if t2 != TypeCode::Array {
                        sm = self.ds.next_id(sm);
                    }
                }
            }
            _ => return Err(err(FaultKind::Arg, "an aggregate into a scalar")),
        }
        Ok(())
    }

    /// `cCmdInterpPolyBinop` for scalars and arrays (element-wise, to the shorter length).
    pub(super) fn poly_binop(
        &mut self,
        code: u8,
        cc: u8,
        d: Place,
        l: Place,
        r: Place,
    ) -> Result<(), Fault> {
        let (t1, t2, t3) = (
            self.ds.type_of(d.id)?,
            self.ds.type_of(l.id)?,
            self.ds.type_of(r.id)?,
        );
        if !t2.is_aggregate() && !t3.is_aggregate() {
            if t1.is_aggregate() {
                return Err(err(FaultKind::Arg, "a scalar result into an aggregate"));
            }
            if t1 == TypeCode::Float || t2 == TypeCode::Float || t3 == TypeCode::Float {
                let (x, y) = (self.ds.get_f32(l)?, self.ds.get_f32(r)?);
                return self.ds.set_f32(d, binop_f32(code, cc, x, y));
            }
            let (x, y) = (self.ds.get(l)?, self.ds.get(r)?);
            return self.ds.set(d, binop_int(code, cc, x, y, t2, t3));
        }
        if t1 != TypeCode::Array {
            return Err(err(
                FaultKind::Arg,
                "aggregate arithmetic into a non-array is not supported",
            ));
        }
        let n2 = (t2 == TypeCode::Array)
            .then(|| self.ds.count(l))
            .transpose()?;
        let n3 = (t3 == TypeCode::Array)
            .then(|| self.ds.count(r))
            .transpose()?;
        if t2 == TypeCode::Cluster || t3 == TypeCode::Cluster {
            return Err(err(FaultKind::Arg, "cluster arithmetic is not supported"));
        }
        let n = match (n2, n3) {
            (Some(a), Some(b)) => a.min(b),
            (Some(a), None) | (None, Some(a)) => a,
            (None, None) => 0,
        };
        self.ds.resize(d, n)?;
        for i in 0..n as u32 {
            let de = self.ds.elem(d, i)?;
            let le = if n2.is_some() { self.ds.elem(l, i)? } else { l };
            let re = if n3.is_some() { self.ds.elem(r, i)? } else { r };
            self.poly_binop(code, cc, de, le, re)?;
        }
        Ok(())
    }

    /// `cCmdCompareAggregates` (also BRCMP on scalars: values read by the generic getter, so
    /// floats compare rounded).
    fn compare_aggregates(&self, cc: u8, a: Place, b: Place) -> Result<bool, Fault> {
        let mut finished = None;
        self.compare_rec(cc, a, b, &mut finished)?;
        Ok(finished.unwrap_or(matches!(cc, 2..=4)))
    }

    fn compare_rec(&self, cc: u8, a: Place, b: Place, out: &mut Option<bool>) -> Result<(), Fault> {
        let (ta, tb) = (self.ds.type_of(a.id)?, self.ds.type_of(b.id)?);
        if ta.is_aggregate() && ta != tb {
            return Err(err(
                FaultKind::Arg,
                "comparing an aggregate with another type",
            ));
        }
        if !ta.is_aggregate() {
            let (x, y) = (self.ds.get(a)?, self.ds.get(b)?);
            if compare(5, x, y, ta, tb) {
                *out = Some(compare(cc, x, y, ta, tb));
            }
            return Ok(());
        }
        let (na, nb) = if ta == TypeCode::Array {
            (self.ds.count(a)?, self.ds.count(b)?)
        } else {
            (self.ds.cluster_count(a.id), self.ds.cluster_count(b.id))
        };
        if na != nb && (cc == 4 || cc == 5) {
            *out = Some(cc == 5);
            return Ok(());
        }
        let (mut ma, mut mb) = (a.id + 1, b.id + 1);
        for i in 0..na.min(nb) as u32 {
            let (ea, eb) = if ta == TypeCode::Array {
                (self.ds.elem(a, i)?, self.ds.elem(b, i)?)
            } else {
                (
                    Place {
                        id: ma,
                        base: a.base,
                    },
                    Place {
                        id: mb,
                        base: b.base,
                    },
                )
            };
            self.compare_rec(cc, ea, eb, out)?;
            if out.is_some() {
                return Ok(());
            }
            if ta == TypeCode::Cluster {
                ma = self.ds.next_id(ma);
                mb = self.ds.next_id(mb);
            }
        }
        if na != nb {
            *out = Some(compare(
                cc,
                na as u32,
                nb as u32,
                TypeCode::UWord,
                TypeCode::UWord,
            ));
        }
        Ok(())
    }

    /// NUMTOSTRING: integers `%d`/`%u`; floats `%.2f` with one or two trailing zeros dropped
    /// (`%.1f`, `%.0f`), `%.6g` beyond the display's width.
    fn num_to_string(&self, s: Place) -> Result<String, Fault> {
        let t = self.ds.type_of(s.id)?;
        if t == TypeCode::Float {
            let x = self.ds.get_f32(s)?;
            if x.is_nan() {
                return Ok("nan".into()); // C's printf; the range test below is false for NaN
            }
            if !(-999_999_999_999.99f32..=9_999_999_999_999.99f32).contains(&x) {
                return Ok(format_g6(x as f64));
            }
            let two = format!("{:.2}", x as f64);
            let b = two.as_bytes();
            return Ok(if b[b.len() - 1] == b'0' {
                if b[b.len() - 2] == b'0' {
                    format!("{:.0}", x as f64)
                } else {
                    format!("{:.1}", x as f64)
                }
            } else {
                two
            });
        }
        let v = self.ds.get(s)?;
        Ok(if t.is_signed() {
            (v as i32).to_string()
        } else {
            v.to_string()
        })
    }

    /// GETOUT, SETIN, GETIN (`cCmdIOGetSet`). A port and field in range are the field; any
    /// other pair is resolved as the firmware does: `c_cmd.c` cCmdIOGetSet forms the UWORD
    /// `field + port * IO_x_FPP` (GETOUT also sets the module bit 0x200) and
    /// cCmdResolveIODataArg takes its module ((arg & 0x3FFF) >> 9) and field (arg & 0x1FF): a
    /// module past MOD_OUTPUT or a field index >= IO_OUT_FIELD_COUNT (45) is NULL, which
    /// cCmdGetVal reads as 0 and cCmdSetVal skips; a lower index is another port's field
    /// (LEGO's 15 output, 6 input fields a port). Input indices 24..45 read past the firmware's
    /// input table (stray memory): they are refused.
    fn io_get_set(&mut self, code: u8, a1: u16, a2: u16, field: u16) -> Result<(), Fault> {
        let port_value = self.ds.get(top(a2))?;
        let mut port = port_value as usize;
        let mut f = field as usize;
        let (ports, fields) = if code == op::GETOUT {
            (OUTPUT_PORTS, OUTPUT_FIELDS.len())
        } else {
            (INPUT_PORTS, INPUT_FIELDS.len())
        };
        if port >= ports || f >= fields {
            let (fpp, module_bit) = if code == op::GETOUT {
                (15, 0x200)
            } else {
                (6, 0)
            };
            let arg = module_bit | field.wrapping_add((port_value as u16).wrapping_mul(fpp));
            let module = (arg & 0x3FFF) >> 9;
            let index = usize::from(arg & 0x1FF);
            let is_output = module == 1;
            if module > 1 || index >= 45 {
                // NULL: GETOUT/GETIN read 0, SETIN writes nothing.
                return if code == op::SETIN {
                    Ok(())
                } else {
                    self.ds.set(top(a1), 0)
                };
            }
            if !is_output && index >= 24 {
                return Err(err(
                    FaultKind::Arg,
                    format!(
                        "IO map port {port}, field {f}: input field index {index} is past the \
                         firmware's 24 (its pointer would come from stray memory)"
                    ),
                ));
            }
            if is_output && code != op::GETOUT {
                // SETIN/GETIN reaching the output module's table (an index past 511).
                let (p, of) = (index / 15, index % 15);
                if code == op::SETIN {
                    let v = self.ds.get(top(a1))?;
                    self.io.set_output(p, of, cut(v, OUTPUT_FIELDS[of].1));
                    return Ok(());
                }
                let v = extend(self.io.output(p, of), OUTPUT_FIELDS[of].1);
                return self.ds.set(top(a1), v);
            }
            let per = if is_output { 15 } else { 6 };
            (port, f) = (index / per, index % per);
        }
        match code {
            op::GETOUT => {
                let v = extend(self.io.output(port, f), OUTPUT_FIELDS[f].1);
                self.ds.set(top(a1), v)
            }
            op::SETIN => {
                let v = self.ds.get(top(a1))?;
                self.io.set_input(port, f, cut(v, INPUT_FIELDS[f].1));
                Ok(())
            }
            _ => {
                let raw = self.io.input(port, f);
                let t1 = self.ds.type_of(a1)?;
                if matches!(t1, TypeCode::UByte | TypeCode::SByte) {
                    // The firmware copies the field's first (low) byte.
                    self.ds.set(top(a1), raw & 0xFF)
                } else {
                    self.ds.set(top(a1), extend(raw, INPUT_FIELDS[f].1))
                }
            }
        }
    }

    /// SETOUT: a port or an array of ports, then (field, source) pairs; sources read by the
    /// generic getter (floats **rounded**). Ports ≥ 3 are skipped, as in the firmware.
    fn setout(&mut self, args: &[u16]) -> Result<(), Fault> {
        let port_arg = args[0];
        self.check_ids(&[port_arg])?;
        let pairs = &args[1..];
        if !pairs.len().is_multiple_of(2) {
            return Err(err(
                FaultKind::Instr,
                "setout with an odd number of field/source words",
            ));
        }
        let ports: Vec<u32> = if self.ds.type_of(port_arg)? == TypeCode::Array {
            let n = self.ds.count(top(port_arg))?;
            (0..n as u32)
                .map(|i| self.ds.elem(top(port_arg), i).and_then(|e| self.ds.get(e)))
                .collect::<Result<_, _>>()?
        } else {
            vec![self.ds.get(top(port_arg))?]
        };
        for port in ports {
            if port as usize >= OUTPUT_PORTS {
                continue;
            }
            for pair in pairs.chunks(2) {
                let mut f = pair[0] as usize;
                let mut p = port as usize;
                if f >= OUTPUT_FIELDS.len() {
                    // c_cmd.c cCmdExecuteSetOut: FieldTableIndex = Port * IO_OUT_FPP + field;
                    // below IO_OUT_FIELD_COUNT it is another port's field, else ERR_INSTR.
                    let index = p * 15 + f;
                    if index >= 45 {
                        return Err(err(
                            FaultKind::Instr,
                            format!(
                                "setout field {f} of port {p}: field index {index} is past the \
                                 firmware's 45 (c_cmd.c cCmdExecuteSetOut's ERR_INSTR)"
                            ),
                        ));
                    }
                    (p, f) = (index / 15, index % 15);
                }
                self.check_ids(&[pair[1]])?;
                let v = self.ds.get(top(pair[1]))?;
                self.io.set_output(p, f, cut(v, OUTPUT_FIELDS[f].1));
            }
        }
        Ok(())
    }

    fn replace(&mut self, a: &[u16]) -> Result<(), Fault> {
        self.check_ids(&[a[0], a[1], a[3]])?;
        if a[0] != a[1] {
            self.cmd_move(a[0], a[1])?;
        }
        let i = if a[2] == NA {
            0
        } else {
            self.check_ids(&[a[2]])?;
            self.ds.get(top(a[2]))?
        };
        let dst = top(a[0]);
        let n = self.ds.count(dst)? as u32;
        if i >= n {
            return Ok(());
        }
        if self.ds.type_of(a[3])? != TypeCode::Array {
            let e = self.ds.elem(dst, i)?;
            return self.poly_unop2(op::MOV, 0, e, top(a[3]));
        }
        let src = top(a[3]);
        let m = (self.ds.count(src)? as u32).min(n - i);
        for k in 0..m {
            let (de, se) = (self.ds.elem(dst, i + k)?, self.ds.elem(src, k)?);
            self.poly_unop2(op::MOV, 0, de, se)?;
        }
        Ok(())
    }

    fn opt_index(&self, id: u16) -> Result<Option<u32>, Fault> {
        if id == NA {
            return Ok(None);
        }
        self.check_ids(&[id])?;
        Ok(Some(self.ds.get(top(id))?))
    }

    fn arrsubset(&mut self, a: &[u16]) -> Result<(), Fault> {
        self.check_ids(&a[..2])?;
        let (dst, src) = (top(a[0]), top(a[1]));
        let n = self.ds.count(src)? as u32;
        let i = self.opt_index(a[2])?.unwrap_or(0);
        let len = self
            .opt_index(a[3])?
            .unwrap_or((n.wrapping_sub(i)) as u16 as u32);
        if i > n {
            return self.ds.resize(dst, 0);
        }
        let m = (n - i).min(len) as u16;
        self.ds.resize(dst, m)?;
        for k in 0..m as u32 {
            let (de, se) = (self.ds.elem(dst, k)?, self.ds.elem(src, i + k)?);
            self.poly_unop2(op::MOV, 0, de, se)?;
        }
        Ok(())
    }

    fn strsubset(&mut self, a: &[u16]) -> Result<(), Fault> {
        self.check_ids(&a[..2])?;
        let src = self.ds.array_bytes(top(a[1]))?.to_vec();
        let n = (src.len() as u32).wrapping_sub(1) as u16 as u32;
        let i = self.opt_index(a[2])?.unwrap_or(0);
        let len = self
            .opt_index(a[3])?
            .unwrap_or((n.wrapping_sub(i)) as u16 as u32);
        let mut out = if i > n {
            Vec::new()
        } else {
            let m = (n - i).min(len) as usize;
            src.get(i as usize..i as usize + m)
                .ok_or_else(|| err(FaultKind::Arg, "strsubset of an empty string"))?
                .to_vec()
        };
        out.push(0);
        self.ds.set_bytes(top(a[0]), &out)
    }

    fn arrbuild(&mut self, a: &[u16]) -> Result<(), Fault> {
        self.check_ids(a)?;
        let dst = top(a[0]);
        if self.ds.type_of(a[0])? != TypeCode::Array {
            return Err(err(FaultKind::Arg, "arrbuild into a non-array"));
        }
        // Each source is either an array like the destination or one element.
        let mut items: Vec<(Place, bool)> = Vec::new();
        let mut total = 0u32;
        for &s in &a[1..] {
            let whole = self.same_type(a[0], s)?;
            if whole {
                total += self.ds.count(top(s))? as u32;
            } else {
                total += 1;
            }
            items.push((top(s), whole));
        }
        if total > u16::MAX as u32 {
            return Err(err(FaultKind::Memory, "arrbuild result too long"));
        }
        // Sources may alias the destination: take their values first.
        let mut scratch = Vec::new();
        for (p, whole) in &items {
            if *whole {
                let n = self.ds.count(*p)?;
                for i in 0..n as u32 {
                    scratch.push(self.snapshot(self.ds.elem(*p, i)?)?);
                }
            } else {
                scratch.push(self.snapshot(*p)?);
            }
        }
        self.ds.resize(dst, total as u16)?;
        for (i, v) in scratch.into_iter().enumerate() {
            let e = self.ds.elem(dst, i as u32)?;
            self.restore(e, v)?;
        }
        Ok(())
    }

    /// `cCmdCompareDSType`: the same type tree.
    fn same_type(&self, a: u16, b: u16) -> Result<bool, Fault> {
        let (ea, eb) = (self.ds.next_id(a), self.ds.next_id(b));
        if ea - a != eb - b {
            return Ok(false);
        }
        for k in 0..(ea - a) {
            let (x, y) = (self.ds.toc[(a + k) as usize], self.ds.toc[(b + k) as usize]);
            if x.type_code != y.type_code || (x.type_code == TypeCode::Cluster && x.desc != y.desc)
            {
                return Ok(false);
            }
        }
        Ok(true)
    }

    fn snapshot(&self, p: Place) -> Result<Snap, Fault> {
        let t = self.ds.type_of(p.id)?;
        Ok(match t {
            TypeCode::Float => Snap::F(self.ds.get_f32(p)?),
            t if t.is_int() => Snap::I(self.ds.get(p)?),
            TypeCode::Array => {
                let n = self.ds.count(p)?;
                let mut v = Vec::with_capacity(n as usize);
                for i in 0..n as u32 {
                    v.push(self.snapshot(self.ds.elem(p, i)?)?);
                }
                Snap::A(v)
            }
            TypeCode::Cluster => {
                let mut v = Vec::new();
                let mut m = p.id + 1;
                for _ in 0..self.ds.cluster_count(p.id) {
                    v.push(self.snapshot(Place {
                        id: m,
                        base: p.base,
                    })?);
                    m = self.ds.next_id(m);
                }
                Snap::C(v)
            }
            _ => Snap::I(0),
        })
    }

    fn restore(&mut self, p: Place, v: Snap) -> Result<(), Fault> {
        match v {
            Snap::F(f) => self.ds.set_f32(p, f),
            Snap::I(i) => {
                if self.ds.type_of(p.id)? == TypeCode::Float {
                    self.ds.set_f32(p, i as i32 as f32)
                } else {
                    self.ds.set(p, i)
                }
            }
            Snap::A(items) => {
                self.ds.resize(p, items.len() as u16)?;
                for (i, x) in items.into_iter().enumerate() {
                    let e = self.ds.elem(p, i as u32)?;
                    self.restore(e, x)?;
                }
                Ok(())
            }
            Snap::C(items) => {
                let mut m = p.id + 1;
                for x in items {
                    self.restore(
                        Place {
                            id: m,
                            base: p.base,
                        },
                        x,
                    )?;
                    m = self.ds.next_id(m);
                }
                Ok(())
            }
        }
    }

    fn strcat(&mut self, a: &[u16]) -> Result<(), Fault> {
        self.check_ids(a)?;
        let mut out = Vec::new();
        for &s in &a[1..] {
            if self.ds.type_of(s)? != TypeCode::Array || self.ds.type_of(s + 1)? != TypeCode::UByte
            {
                return Err(err(
                    FaultKind::Arg,
                    format!("strcat source {s} is not a string"),
                ));
            }
            let b = self.ds.array_bytes(top(s))?;
            out.extend_from_slice(&b[..b.len().saturating_sub(1)]);
        }
        out.push(0);
        self.ds.set_bytes(top(a[0]), &out)
    }

    fn unflatten(&mut self, a: &[u16]) -> Result<(), Fault> {
        self.check_ids(a)?;
        self.cmd_move(a[0], a[3])?;
        let src = self.ds.array_bytes(top(a[2]))?.to_vec();
        let size = self.ds.flattened_size(top(a[3]))?;
        if src.len().saturating_sub(1) == size {
            let mut at = 0;
            self.ds.unflatten(top(a[0]), &src, &mut at)?;
            self.ds.set(top(a[1]), 0)
        } else {
            self.ds.set(top(a[1]), 1)
        }
    }

    fn string_to_num(&mut self, a: &[u16]) -> Result<(), Fault> {
        self.check_ids(&a[..3])?;
        let text = self.ds.array_bytes(top(a[2]))?.to_vec();
        let off = self.opt_index(a[3])?.unwrap_or(0) as usize;
        let dflt = match a[4] {
            NA => 0.0,
            id => {
                self.check_ids(&[id])?;
                self.ds.get(top(id))? as f32
            }
        };
        let tail = text.get(off..).unwrap_or(&[]);
        let (value, past) = match scan_float(tail) {
            Some(v) => {
                // The firmware's end index: skip to the first digit, then digits and one '.'.
                let mut i = off;
                while i < text.len() && !text[i].is_ascii_digit() {
                    i += 1;
                }
                let mut dot = false;
                while i < text.len() {
                    if text[i].is_ascii_digit() {
                        i += 1;
                    } else if text[i] == b'.' && !dot {
                        dot = true;
                        i += 1;
                    } else {
                        break;
                    }
                }
                (v, i as u32)
            }
            None => (dflt, 0),
        };
        self.ds.set_f32(top(a[0]), value)?;
        self.ds.set(top(a[1]), past)
    }
}

#[derive(Debug, Clone)]
enum Snap {
    I(u32),
    F(f32),
    A(Vec<Snap>),
    C(Vec<Snap>),
}

/// Sign-extends a field's raw bits by its type.
fn extend(raw: u32, t: TypeCode) -> u32 {
    match t {
        TypeCode::SByte => raw as u8 as i8 as i32 as u32,
        TypeCode::SWord => raw as u16 as i16 as i32 as u32,
        TypeCode::UByte => raw & 0xFF,
        TypeCode::UWord => raw & 0xFFFF,
        _ => raw,
    }
}

/// Cuts a value to a field's width.
fn cut(v: u32, t: TypeCode) -> u32 {
    match t.size() {
        1 => v & 0xFF,
        2 => v & 0xFFFF,
        _ => v,
    }
}

/// `sscanf("%f")`: leading white space, an optional sign, digits with one '.', an optional
/// exponent.
fn scan_float(b: &[u8]) -> Option<f32> {
    let end0 = b.iter().position(|&c| c == 0).unwrap_or(b.len());
    let s = std::str::from_utf8(&b[..end0]).ok()?.trim_start();
    let bytes = s.as_bytes();
    let mut i = 0;
    if i < bytes.len() && (bytes[i] == b'+' || bytes[i] == b'-') {
        i += 1;
    }
    let digits_start = i;
    let mut seen_digit = false;
    while i < bytes.len() && bytes[i].is_ascii_digit() {
        i += 1;
        seen_digit = true;
    }
    if i < bytes.len() && bytes[i] == b'.' {
        i += 1;
        while i < bytes.len() && bytes[i].is_ascii_digit() {
            i += 1;
            seen_digit = true;
        }
    }
    if !seen_digit || i == digits_start {
        return None;
    }
    let mut end = i;
    if i < bytes.len() && (bytes[i] == b'e' || bytes[i] == b'E') {
        let mut j = i + 1;
        if j < bytes.len() && (bytes[j] == b'+' || bytes[j] == b'-') {
            j += 1;
        }
        let exp_start = j;
        while j < bytes.len() && bytes[j].is_ascii_digit() {
            j += 1;
        }
        if j > exp_start {
            end = j;
        }
    }
    s[..end].parse::<f32>().ok()
}

/// C's `%.6g`.
pub(super) fn format_g6(x: f64) -> String {
    if x == 0.0 {
        return "0".into();
    }
    if !x.is_finite() {
        return if x.is_nan() {
            "nan".into()
        } else if x > 0.0 {
            "inf".into()
        } else {
            "-inf".into()
        };
    }
    let sci = format!("{:.5e}", x);
    let (mant, exp) = sci.split_once('e').unwrap_or((&sci, "0"));
    let exp: i32 = exp.parse().unwrap_or(0);
    if !(-4..6).contains(&exp) {
        let mant = trim_zeros(mant);
        format!("{mant}e{}{:02}", if exp < 0 { '-' } else { '+' }, exp.abs())
    } else {
        let decimals = (5 - exp).max(0) as usize;
        trim_zeros(&format!("{:.*}", decimals, x)).to_string()
    }
}

fn trim_zeros(s: &str) -> &str {
    if s.contains('.') {
        s.trim_end_matches('0').trim_end_matches('.')
    } else {
        s
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn unsigned_wins_in_mixed_comparisons() {
        // SLONG -1 > UBYTE 0 when either side is unsigned.
        assert!(compare(1, u32::MAX, 0, TypeCode::SLong, TypeCode::UByte));
        assert!(!compare(1, u32::MAX, 0, TypeCode::SLong, TypeCode::SByte));
    }

    #[test]
    fn division_and_modulo_by_zero_and_signedness() {
        let s = TypeCode::SWord;
        let u = TypeCode::UWord;
        assert_eq!(binop_int(op::DIV, 0, 7, 0, s, s), 0);
        assert_eq!(binop_int(op::MOD, 0, 7, 0, s, s), 7);
        assert_eq!(binop_int(op::DIV, 0, (-7i32) as u32, 2, s, s) as i32, -3);
        // Mixed signedness divides unsigned: (2^32 - 7) / 2.
        assert_eq!(
            binop_int(op::DIV, 0, (-7i32) as u32, 2, s, u),
            2_147_483_644
        );
        assert_eq!(binop_f32(op::DIV, 0, 1.0, 0.0), 0.0);
        assert_eq!(binop_f32(op::MOD, 0, 7.5, 0.0), 7.5);
    }

    #[test]
    fn g6_matches_c() {
        // Values checked against glibc printf("%.6g").
        assert_eq!(format_g6(1.0e13), "1e+13");
        assert_eq!(format_g6(-1.234567e14), "-1.23457e+14");
        assert_eq!(format_g6(123456.0), "123456");
    }

    #[test]
    fn scan_float_reads_a_prefix() {
        assert_eq!(scan_float(b"  -12.5abc\0"), Some(-12.5));
        assert_eq!(scan_float(b"abc\0"), None);
        assert_eq!(scan_float(b"3e2\0"), Some(300.0));
    }
}
