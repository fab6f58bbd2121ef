//! The one table of NXT bytecode opcodes (standard firmware, what nbc emits without `-EF`), the
//! instruction decoder built on it, and the NBC-style disassembler.
//!
//! A long instruction's first word holds its size in bytes (bits 15–12; 0xE = the next word
//! holds the size), the comparison code (bits 10–8) and the opcode (bits 7–0). A short
//! instruction (bit 11 set) is one of MOV, ACQUIRE, RELEASE, SUBCALL with an 8-bit argument.
//! The firmware dispatches a long instruction on its size first and then on its opcode, so an
//! opcode given the wrong size is an illegal instruction; the table gives each opcode its size.

/// What an argument word means.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum Arg {
    /// A dataspace entry id (0xFFFF = unwired).
    Ds,
    /// A jump offset in words, relative to the instruction's first word.
    Offset,
    /// A 16-bit immediate.
    Imm,
    /// A clump id.
    Clump,
    /// An index into the clump's dependent list (FINCLUMP; −1 = none).
    DepIndex,
    /// A system call id.
    Syscall,
    /// An IO-map field id.
    Field,
}

/// The opcode's class: what the timing estimate charges it (`vm::timing`; the cost of each
/// class is in [`crate::vm::timing::CostTable`]). A math, compare or branch instruction with a
/// float operand is charged as float arithmetic instead, and a system call by its kind.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Hash)]
pub enum Class {
    /// Arithmetic and logic.
    Math,
    /// Comparisons and tests.
    Compare,
    /// Array and string operations.
    Aggregate,
    /// NUMTOSTRING (the first half of NumOut).
    NumToStr,
    /// Moves and immediates.
    Move,
    /// Jumps and branches.
    Branch,
    /// Clump control: finish, call, return, mutexes, stop, wait.
    Control,
    /// IO map access by one field (GETIN, SETIN, GETOUT) and the tick.
    Io,
    /// SETOUT: charged per field pair besides its base cost.
    SetOut,
    /// System calls.
    Syscall,
}

/// Instruction size in bytes, or variable (the next word holds it).
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum Size {
    /// Fixed size in bytes, the opcode word included.
    Fixed(u8),
    /// Variable: the word after the opcode holds the size in bytes.
    Var,
}

/// One opcode of the standard set.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub struct OpInfo {
    /// Opcode number (low byte of the first word).
    pub code: u8,
    /// NBC mnemonic.
    pub name: &'static str,
    /// Size of the long form.
    pub size: Size,
    /// Meaning of the fixed argument words (for variable-size ones: those after the size word).
    pub args: &'static [Arg],
    /// Class.
    pub class: Class,
    /// Takes a comparison code in bits 10–8.
    pub compares: bool,
}

use Arg::*;

macro_rules! op {
    ($code:expr_2021, $name:expr_2021, $size:expr_2021, [$($a:expr_2021),*], $class:ident, $cmp:expr_2021) => {
        OpInfo { code: $code, name: $name, size: $size, args: &[$($a),*], class: Class::$class, compares: $cmp }
    };
}

const fn sz(args: u8) -> Size {
    Size::Fixed(2 + 2 * args)
}

/// Every opcode the standard firmware (LEGO 1.28–1.31, NXT Improved Firmware 1.29) executes.
/// Opcodes 0x0A–0x10, 0x13, 0x14 are defined but not implemented there, so they are absent.
pub const OPCODES: &[OpInfo] = &[
    op!(0x00, "add", sz(3), [Ds, Ds, Ds], Math, false),
    op!(0x01, "sub", sz(3), [Ds, Ds, Ds], Math, false),
    op!(0x02, "neg", sz(2), [Ds, Ds], Math, false),
    op!(0x03, "mul", sz(3), [Ds, Ds, Ds], Math, false),
    op!(0x04, "div", sz(3), [Ds, Ds, Ds], Math, false),
    op!(0x05, "mod", sz(3), [Ds, Ds, Ds], Math, false),
    op!(0x06, "and", sz(3), [Ds, Ds, Ds], Math, false),
    op!(0x07, "or", sz(3), [Ds, Ds, Ds], Math, false),
    op!(0x08, "xor", sz(3), [Ds, Ds, Ds], Math, false),
    op!(0x09, "not", sz(2), [Ds, Ds], Math, false),
    op!(0x11, "cmp", sz(3), [Ds, Ds, Ds], Compare, true),
    op!(0x12, "tst", sz(2), [Ds, Ds], Compare, true),
    op!(0x15, "index", sz(3), [Ds, Ds, Ds], Aggregate, false),
    op!(0x16, "replace", sz(4), [Ds, Ds, Ds, Ds], Aggregate, false),
    op!(0x17, "arrsize", sz(2), [Ds, Ds], Aggregate, false),
    op!(0x18, "arrbuild", Size::Var, [Ds], Aggregate, false),
    op!(0x19, "arrsubset", sz(4), [Ds, Ds, Ds, Ds], Aggregate, false),
    op!(0x1A, "arrinit", sz(3), [Ds, Ds, Ds], Aggregate, false),
    op!(0x1B, "mov", sz(2), [Ds, Ds], Move, false),
    op!(0x1C, "set", sz(2), [Ds, Imm], Move, false),
    op!(0x1D, "flatten", sz(2), [Ds, Ds], Aggregate, false),
    op!(0x1E, "unflatten", sz(4), [Ds, Ds, Ds, Ds], Aggregate, false),
    op!(0x1F, "numtostr", sz(2), [Ds, Ds], NumToStr, false),
    op!(
        0x20,
        "strtonum",
        sz(5),
        [Ds, Ds, Ds, Ds, Ds],
        Aggregate,
        false
    ),
    op!(0x21, "strcat", Size::Var, [Ds], Aggregate, false),
    op!(0x22, "strsubset", sz(4), [Ds, Ds, Ds, Ds], Aggregate, false),
    op!(0x23, "strtoarr", sz(2), [Ds, Ds], Aggregate, false),
    op!(0x24, "arrtostr", sz(2), [Ds, Ds], Aggregate, false),
    op!(0x25, "jmp", sz(1), [Offset], Branch, false),
    op!(0x26, "brcmp", sz(3), [Offset, Ds, Ds], Branch, true),
    op!(0x27, "brtst", sz(2), [Offset, Ds], Branch, true),
    op!(0x28, "syscall", sz(2), [Syscall, Ds], Syscall, false),
    op!(0x29, "stop", sz(1), [Ds], Control, false),
    op!(0x2A, "exit", sz(2), [DepIndex, DepIndex], Control, false),
    op!(0x2B, "exitto", sz(1), [Clump], Control, false),
    op!(0x2C, "acquire", sz(1), [Ds], Control, false),
    op!(0x2D, "release", sz(1), [Ds], Control, false),
    op!(0x2E, "subcall", sz(2), [Clump, Ds], Control, false),
    op!(0x2F, "subret", sz(1), [Ds], Control, false),
    op!(0x30, "setin", sz(3), [Ds, Ds, Field], Io, false),
    op!(0x31, "setout", Size::Var, [Ds], SetOut, false),
    op!(0x32, "getin", sz(3), [Ds, Ds, Field], Io, false),
    op!(0x33, "getout", sz(3), [Ds, Ds, Field], Io, false),
    op!(0x34, "wait2", sz(2), [Ds, Ds], Control, false),
    op!(0x35, "gettick", sz(1), [Ds], Io, false),
    op!(0x36, "sqrt", sz(2), [Ds, Ds], Math, false),
    op!(0x37, "abs", sz(2), [Ds, Ds], Math, false),
];

/// Opcode numbers, named once for the interpreter's dispatch.
#[allow(missing_docs)]
pub mod op {
    pub const ADD: u8 = 0x00;
    pub const SUB: u8 = 0x01;
    pub const NEG: u8 = 0x02;
    pub const MUL: u8 = 0x03;
    pub const DIV: u8 = 0x04;
    pub const MOD: u8 = 0x05;
    pub const AND: u8 = 0x06;
    pub const OR: u8 = 0x07;
    pub const XOR: u8 = 0x08;
    pub const NOT: u8 = 0x09;
    pub const CMP: u8 = 0x11;
    pub const TST: u8 = 0x12;
    pub const INDEX: u8 = 0x15;
    pub const REPLACE: u8 = 0x16;
    pub const ARRSIZE: u8 = 0x17;
    pub const ARRBUILD: u8 = 0x18;
    pub const ARRSUBSET: u8 = 0x19;
    pub const ARRINIT: u8 = 0x1A;
    pub const MOV: u8 = 0x1B;
    pub const SET: u8 = 0x1C;
    pub const FLATTEN: u8 = 0x1D;
    pub const UNFLATTEN: u8 = 0x1E;
    pub const NUMTOSTRING: u8 = 0x1F;
    pub const STRINGTONUM: u8 = 0x20;
    pub const STRCAT: u8 = 0x21;
    pub const STRSUBSET: u8 = 0x22;
    pub const STRTOBYTEARR: u8 = 0x23;
    pub const BYTEARRTOSTR: u8 = 0x24;
    pub const JMP: u8 = 0x25;
    pub const BRCMP: u8 = 0x26;
    pub const BRTST: u8 = 0x27;
    pub const SYSCALL: u8 = 0x28;
    pub const STOP: u8 = 0x29;
    pub const FINCLUMP: u8 = 0x2A;
    pub const FINCLUMPIMMED: u8 = 0x2B;
    pub const ACQUIRE: u8 = 0x2C;
    pub const RELEASE: u8 = 0x2D;
    pub const SUBCALL: u8 = 0x2E;
    pub const SUBRET: u8 = 0x2F;
    pub const SETIN: u8 = 0x30;
    pub const SETOUT: u8 = 0x31;
    pub const GETIN: u8 = 0x32;
    pub const GETOUT: u8 = 0x33;
    pub const WAIT: u8 = 0x34;
    pub const GETTICK: u8 = 0x35;
    pub const SQRT: u8 = 0x36;
    pub const ABS: u8 = 0x37;
}

/// The table entry of a long opcode.
pub fn info(code: u8) -> Option<&'static OpInfo> {
    // The table is sorted by code; it is short enough for a linear scan to be cheap, but the
    // interpreter goes through `LOOKUP` instead.
    LOOKUP.get(code as usize).copied().flatten()
}

/// Index by opcode number.
static LOOKUP: [Option<&'static OpInfo>; 0x38] = build_lookup();

const fn build_lookup() -> [Option<&'static OpInfo>; 0x38] {
    let mut table: [Option<&'static OpInfo>; 0x38] = [None; 0x38];
    let mut i = 0;
    while i < OPCODES.len() {
        table[OPCODES[i].code as usize] = Some(&OPCODES[i]);
        i += 1;
    }
    table
}

/// The comparison codes (bits 10–8), NBC's spelling.
pub const COMPARISONS: [&str; 6] = ["LT", "GT", "LTEQ", "GTEQ", "EQ", "NEQ"];

/// Short-form operations (bits 10–8 with bit 11 set).
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum Short {
    /// `mov dst, src`, dst = src + delta.
    Mov,
    /// `acquire mutex`.
    Acquire,
    /// `release mutex`.
    Release,
    /// `subcall clump, retbyte`, clump = retbyte + delta.
    SubCall,
}

/// One decoded instruction.
#[derive(Debug, Clone, PartialEq, Eq)]
pub enum Instr {
    /// A long instruction: its table entry, comparison code and argument words (for variable
    /// size ones, the words after the size word).
    Long {
        /// The opcode.
        info: &'static OpInfo,
        /// Comparison code (0–7; meaningful for compares).
        cc: u8,
        /// Argument words.
        args: Vec<u16>,
    },
    /// A short instruction with its resolved arguments: (dst, src) for MOV, (mutex) for
    /// ACQUIRE/RELEASE, (clump, retbyte) for SUBCALL.
    Short {
        /// Which one.
        op: Short,
        /// Resolved arguments.
        args: Vec<u16>,
    },
}

/// Why a code word cannot be decoded.
#[derive(Debug, Clone, PartialEq, Eq, thiserror::Error)]
pub enum DecodeError {
    /// Not an opcode of the standard firmware (or not with this size).
    #[error("word {pc}: {word:#06x} is not an instruction of the standard firmware (opcode {opcode:#04x}, size {size} bytes)")]
    Illegal {
        /// Word index.
        pc: usize,
        /// The word.
        word: u16,
        /// Its opcode byte.
        opcode: u8,
        /// Its size field.
        size: u16,
    },
    /// Short-form kinds 4–7 do not exist.
    #[error("word {pc}: {word:#06x} is an undefined short instruction")]
    IllegalShort {
        /// Word index.
        pc: usize,
        /// The word.
        word: u16,
    },
    /// The instruction runs past the end of its code.
    #[error("word {pc}: the instruction needs {need} words but only {have} are left")]
    Truncated {
        /// Word index.
        pc: usize,
        /// Words needed.
        need: usize,
        /// Words left.
        have: usize,
    },
}

/// Decodes the instruction at `code[pc]`; returns it and its length in words.
pub fn decode(code: &[u16], pc: usize) -> Result<(Instr, usize), DecodeError> {
    let have = code.len().saturating_sub(pc);
    let truncated = |need: usize| DecodeError::Truncated { pc, need, have };
    let word = *code.get(pc).ok_or(truncated(1))?;
    if word & 0x0800 != 0 {
        let kind = (word >> 8) & 0x7;
        let delta = (word & 0xFF) as u8 as i8;
        let op = match kind {
            0 => Short::Mov,
            1 => Short::Acquire,
            2 => Short::Release,
            3 => Short::SubCall,
            _ => return Err(DecodeError::IllegalShort { pc, word }),
        };
        return Ok(match op {
            Short::Acquire | Short::Release => (
                Instr::Short {
                    op,
                    args: vec![delta as u8 as u16],
                },
                1,
            ),
            Short::Mov | Short::SubCall => {
                let base = *code.get(pc + 1).ok_or(truncated(2))?;
                let target = base.wrapping_add(delta as i16 as u16);
                (
                    Instr::Short {
                        op,
                        args: vec![target, base],
                    },
                    2,
                )
            }
        });
    }
    let opcode = (word & 0xFF) as u8;
    let size_field = word >> 12;
    let illegal = DecodeError::Illegal {
        pc,
        word,
        opcode,
        size: size_field,
    };
    let info = info(opcode).ok_or(illegal.clone())?;
    let cc = ((word >> 8) & 0x7) as u8;
    let (len_words, first_arg) = match info.size {
        Size::Fixed(bytes) => {
            if size_field != bytes as u16 {
                return Err(illegal);
            }
            (bytes as usize / 2, 1)
        }
        Size::Var => {
            if size_field != 0xE {
                return Err(illegal);
            }
            let bytes = *code.get(pc + 1).ok_or(truncated(2))? as usize;
            // The size word counts the opcode word, itself and at least the destination.
            if bytes < 6 || !bytes.is_multiple_of(2) {
                return Err(illegal);
            }
            (bytes / 2, 2)
        }
    };
    if len_words > have {
        return Err(truncated(len_words));
    }
    let args = code[pc + first_arg..pc + len_words].to_vec();
    Ok((Instr::Long { info, cc, args }, len_words))
}

/// Names of dataspace entries and clumps for the listing (from nbc's `-Y` symbol file).
#[derive(Debug, Clone, Default)]
pub struct Symbols {
    /// Dataspace entry names by id.
    pub entries: Vec<Option<String>>,
    /// Clump names by id.
    pub clumps: Vec<Option<String>>,
}

impl Symbols {
    /// Parses nbc's `-Y` symbol file: the `#SYMBOLS` table (index, identifier, ...) and the
    /// `#CLUMPS` table (clump, name, offset, file). Other sections are ignored.
    pub fn parse(text: &str) -> Symbols {
        let mut symbols = Symbols::default();
        let mut section = "";
        for line in text.lines() {
            if let Some(name) = line.strip_prefix('#') {
                section = if name.starts_with("SYMBOLS") {
                    "symbols"
                } else if name.starts_with("CLUMPS") {
                    "clumps"
                } else {
                    ""
                };
                continue;
            }
            let mut cols = line.split('\t');
            let (Some(index), Some(name)) = (cols.next(), cols.next()) else {
                continue;
            };
            let Ok(index) = index.trim().parse::<usize>() else {
                continue; // the header line
            };
            let list = match section {
                "symbols" => &mut symbols.entries,
                "clumps" => &mut symbols.clumps,
                _ => continue,
            };
            if list.len() <= index {
                list.resize(index + 1, None);
            }
            list[index] = Some(name.trim().to_string());
        }
        symbols
    }

    fn entry(&self, id: u16) -> String {
        if id == 0xFFFF {
            return "NA".into();
        }
        match self.entries.get(id as usize) {
            Some(Some(name)) => name.clone(),
            _ => format!("ds{id}"),
        }
    }

    fn clump(&self, id: u16) -> String {
        match self.clumps.get(id as usize) {
            Some(Some(name)) => name.clone(),
            _ => format!("clump{id}"),
        }
    }
}

/// Formats one decoded instruction at word `pc` in NBC's assembly syntax; jump targets are
/// printed as `lblNNNN` (their word index).
pub fn format_instr(instr: &Instr, pc: usize, symbols: &Symbols) -> String {
    match instr {
        Instr::Short { op, args } => match op {
            Short::Mov => format!("mov {}, {}", symbols.entry(args[0]), symbols.entry(args[1])),
            Short::Acquire => format!("acquire {}", symbols.entry(args[0])),
            Short::Release => format!("release {}", symbols.entry(args[0])),
            Short::SubCall => format!(
                "subcall {}, {}",
                symbols.clump(args[0]),
                symbols.entry(args[1])
            ),
        },
        Instr::Long { info, cc, args } => {
            let mut text = info.name.to_string();
            if info.compares {
                let name = COMPARISONS.get(*cc as usize).copied().unwrap_or("CC?");
                text.push(' ');
                text.push_str(name);
            }
            let parts: Vec<String> = args
                .iter()
                .enumerate()
                .map(|(i, &word)| {
                    let kind = info
                        .args
                        .get(i)
                        .copied()
                        .unwrap_or(if info.code == op::SETOUT {
                            if i % 2 == 1 {
                                Field
                            } else {
                                Ds
                            }
                        } else {
                            Ds
                        });
                    match kind {
                        Ds => symbols.entry(word),
                        Offset => format!("lbl{:04}", (pc as i64 + word as i16 as i64).max(0)),
                        Imm | Syscall | Field => word.to_string(),
                        DepIndex => (word as i16).to_string(),
                        Clump => symbols.clump(word),
                    }
                })
                .collect();
            if parts.is_empty() {
                text
            } else {
                format!("{text} {}", parts.join(", "))
            }
        }
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn table_is_sorted_unique_and_sizes_match_args() {
        for pair in OPCODES.windows(2) {
            assert!(
                pair[0].code < pair[1].code,
                "{} before {}",
                pair[0].name,
                pair[1].name
            );
        }
        for info in OPCODES {
            if let Size::Fixed(bytes) = info.size {
                assert_eq!(bytes as usize, 2 + 2 * info.args.len(), "{}", info.name);
            }
        }
    }

    #[test]
    fn decodes_the_short_subcall_documented_in_rxe_vm() {
        // rxe-vm.md §1.6: 0x4BE3, 0x0021 = short SUBCALL, delta -29, DS 33 -> clump 4.
        let (instr, len) = decode(&[0x4BE3, 0x0021], 0).unwrap();
        assert_eq!(len, 2);
        assert_eq!(
            instr,
            Instr::Short {
                op: Short::SubCall,
                args: vec![4, 33]
            }
        );
    }

    #[test]
    fn wrong_size_and_unimplemented_opcodes_are_illegal() {
        // ADD with a 6-byte size field; LSL (0x0B) with a plausible size.
        assert!(matches!(
            decode(&[0x6000, 1, 2], 0),
            Err(DecodeError::Illegal { .. })
        ));
        assert!(matches!(
            decode(&[0x800B, 1, 2, 3], 0),
            Err(DecodeError::Illegal { .. })
        ));
        assert!(matches!(
            decode(&[0x8000, 1], 0),
            Err(DecodeError::Truncated { .. })
        ));
        assert!(matches!(
            decode(&[0x0C00], 0),
            Err(DecodeError::IllegalShort { .. })
        ));
    }

    #[test]
    fn formats_branches_with_comparison_and_label() {
        // brtst EQ, +5 words from word 10, on ds 3.
        let (instr, _) = decode(&[0x6427, 5, 3], 0).unwrap();
        assert_eq!(
            format_instr(&instr, 10, &Symbols::default()),
            "brtst EQ lbl0015, ds3"
        );
    }
}
