//! How long instructions take: a cost per opcode class, the frame budget the scheduler spends,
//! what a run used, and the fit of the cost table from the calibration program's file.
//!
//! **Every figure here is an estimate.** No per-opcode timing of the NXT firmware has been
//! published. The default table is derived from the one published figure: an empty
//! 10 000-iteration NXC `for` loop took about 0.773 s on LEGO firmware 1.29/1.31 (robootika.com,
//! 2011; `docs/rxe-vm.md` §5.5), and nbc 1.2.1.r4 at `-Z1` compiles it to 10 instructions per
//! iteration (4 moves, a compare, 4 branches, an add). So the simple classes (move, integer
//! math, compare, branch, clump control) cost 77.3 µs × (1000 − 100) / 1000 / 10 = 6.957 µs of
//! VM time each; the other classes' defaults are guesses (as multiples of that) until a table is
//! fitted from a real brick with the calibration program (`data/nxc/timing.nxc`,
//! `nxtbal vm fit-timing`).
//!
//! The scheduler gives the VM `1000 − other_modules_us` µs in each 1 ms frame (the other modules
//! run first; their share, 100 µs by default, is also a guess: only the ratio of a cost to the
//! VM's share changes a program's timing, and the fit keeps the share and scales the costs). An
//! instruction that runs past the frame's end is finished, and the time it overran is taken
//! from the next frames, so a 3 ms instruction costs three frames and the total time is the sum
//! of the costs. Time the VM leaves unused while all clumps sleep is lost.

use super::opcodes::{Arg, Class, Instr, Short};
use super::rxe::{TocEntry, TypeCode};
use std::fmt::Write as _;

/// The published figure: an empty 10 000-iteration NXC loop, seconds (LEGO 1.31; 0.774 on 1.29).
pub const PUBLISHED_EMPTY_LOOP_S: f64 = 0.773;
/// Iterations of the published loop.
pub const PUBLISHED_EMPTY_LOOP_ITERATIONS: u32 = 10_000;
/// VM instructions per iteration of that loop with nbc 1.2.1.r4 at -Z1 (mov, mov, set, cmp, mov,
/// brtst, jmp, jmp, add, jmp).
pub const EMPTY_LOOP_INSTRUCTIONS: u32 = 10;
/// The other modules' share of each 1 ms frame in the default table, µs (a guess).
pub const DEFAULT_OTHER_MODULES_US: f64 = 100.0;
/// The smallest cost a table may give, µs (so a frame always ends).
pub const MIN_COST_US: f64 = 0.01;
/// The largest cost a table may give, µs.
pub const MAX_COST_US: f64 = 1_000_000.0;

/// What the timing estimate charges an instruction.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Hash)]
pub enum CostClass {
    /// Scalar moves and immediates (MOV, SET), whatever the types.
    Move,
    /// Integer arithmetic and logic.
    Math,
    /// Arithmetic, comparisons and conditional branches with a float operand.
    Float,
    /// Integer comparisons and tests.
    Compare,
    /// Jumps and integer branches.
    Branch,
    /// Clump control: finish, subcall, subret, acquire, release, stop, wait.
    Control,
    /// Array and string operations (per instruction, whatever the length).
    Array,
    /// NUMTOSTRING.
    NumToStr,
    /// GETIN, SETIN, GETOUT, GETTICK.
    Io,
    /// SETOUT's base cost.
    SetOut,
    /// SETOUT, per field pair.
    SetOutPair,
    /// The DrawText system call (TextOut, NumOut).
    DrawText,
    /// The FileWrite system call (flash page writes included, on average).
    FileWrite,
    /// Any other system call.
    Syscall,
}

/// Number of cost classes.
pub const CLASSES: usize = 14;

impl CostClass {
    /// Every class, in the table's order.
    pub const ALL: [CostClass; CLASSES] = [
        CostClass::Move,
        CostClass::Math,
        CostClass::Float,
        CostClass::Compare,
        CostClass::Branch,
        CostClass::Control,
        CostClass::Array,
        CostClass::NumToStr,
        CostClass::Io,
        CostClass::SetOut,
        CostClass::SetOutPair,
        CostClass::DrawText,
        CostClass::FileWrite,
        CostClass::Syscall,
    ];

    fn index(self) -> usize {
        self as usize
    }

    /// Its short name (the calibration program's bench name).
    pub fn name(self) -> &'static str {
        match self {
            CostClass::Move => "move",
            CostClass::Math => "math",
            CostClass::Float => "float",
            CostClass::Compare => "compare",
            CostClass::Branch => "branch",
            CostClass::Control => "control",
            CostClass::Array => "array",
            CostClass::NumToStr => "numtostr",
            CostClass::Io => "io",
            CostClass::SetOut => "setout",
            CostClass::SetOutPair => "setout_pair",
            CostClass::DrawText => "draw_text",
            CostClass::FileWrite => "file_write",
            CostClass::Syscall => "syscall",
        }
    }

    /// Its key in a cost file (`move_us`, ...).
    pub fn key(self) -> String {
        format!("{}_us", self.name())
    }

    /// The default cost, as a multiple of a simple instruction's. Only the simple classes
    /// (factor 1) follow from the published figure; the others are guesses.
    fn default_factor(self) -> f64 {
        match self {
            CostClass::Move
            | CostClass::Math
            | CostClass::Compare
            | CostClass::Branch
            | CostClass::Control => 1.0,
            CostClass::Float => 2.5,
            CostClass::Array => 3.0,
            CostClass::NumToStr => 20.0,
            CostClass::Io => 1.5,
            CostClass::SetOut => 1.5,
            CostClass::SetOutPair => 0.5,
            CostClass::DrawText => 40.0,
            CostClass::FileWrite => 15.0,
            CostClass::Syscall => 3.0,
        }
    }
}

/// The cost table: µs of VM time per instruction, by class, and the other modules' share of a
/// frame. An estimate (see the module's documentation); [`CostTable::default`] is derived from
/// the one published figure, and [`fit`] makes one from the calibration program's file.
#[derive(Debug, Clone, PartialEq)]
pub struct CostTable {
    /// µs of each 1 ms frame that the other modules take before the VM runs.
    pub other_modules_us: f64,
    /// µs per instruction, indexed by [`CostClass::ALL`]'s order (use [`CostTable::get`]).
    pub costs_us: [f64; CLASSES],
    /// Where the table came from (kept in the file as `note`).
    pub note: String,
}

/// µs of VM time per simple instruction that reproduce the published empty-loop figure with the
/// given share of the other modules.
pub fn simple_cost_us(other_modules_us: f64) -> f64 {
    let per_iteration_us =
        PUBLISHED_EMPTY_LOOP_S * 1e6 / f64::from(PUBLISHED_EMPTY_LOOP_ITERATIONS);
    per_iteration_us * (1000.0 - other_modules_us) / 1000.0 / f64::from(EMPTY_LOOP_INSTRUCTIONS)
}

impl Default for CostTable {
    fn default() -> Self {
        let simple = simple_cost_us(DEFAULT_OTHER_MODULES_US);
        let mut costs_us = [0.0; CLASSES];
        for c in CostClass::ALL {
            costs_us[c.index()] = simple * c.default_factor();
        }
        CostTable {
            other_modules_us: DEFAULT_OTHER_MODULES_US,
            costs_us,
            note: "default: the simple classes from the published empty-loop figure (0.773 s per \
                   10 000 iterations); the others are estimates"
                .into(),
        }
    }
}

/// A cost file or table that cannot be used.
#[derive(Debug, Clone, PartialEq, Eq, thiserror::Error)]
#[error("{}{message}", line.map_or(String::new(), |l| format!("line {l}: ")))]
pub struct CostError {
    /// The line at fault, when one is.
    pub line: Option<usize>,
    /// What is wrong.
    pub message: String,
}

fn cost_error(line: Option<usize>, message: String) -> CostError {
    CostError { line, message }
}

impl CostTable {
    /// The cost of a class, µs.
    pub fn get(&self, class: CostClass) -> f64 {
        self.costs_us[class.index()]
    }

    /// Sets the cost of a class, µs.
    pub fn set(&mut self, class: CostClass, us: f64) {
        self.costs_us[class.index()] = us;
    }

    /// The VM's share of each frame, µs.
    pub fn frame_budget_us(&self) -> f64 {
        1000.0 - self.other_modules_us
    }

    /// Checks the ranges: the share in [0, 1000), each cost in [`MIN_COST_US`, `MAX_COST_US`].
    pub fn validate(&self) -> Result<(), CostError> {
        if !(self.other_modules_us.is_finite() && (0.0..1000.0).contains(&self.other_modules_us)) {
            return Err(cost_error(
                None,
                format!(
                    "other_modules_us = {}: give 0 <= value < 1000 (µs of each 1 ms frame)",
                    self.other_modules_us
                ),
            ));
        }
        for c in CostClass::ALL {
            let v = self.get(c);
            if !(v.is_finite() && (MIN_COST_US..=MAX_COST_US).contains(&v)) {
                return Err(cost_error(
                    None,
                    format!(
                        "{} = {v}: give {MIN_COST_US} <= value <= {MAX_COST_US} µs",
                        c.key()
                    ),
                ));
            }
        }
        Ok(())
    }

    /// At most this many instructions run in one frame (the cheapest class's count, plus the
    /// one that overruns).
    pub fn max_instructions_per_frame(&self) -> u64 {
        let c = self.compile();
        let min = c.ns.iter().copied().min().unwrap_or(1).max(1) as i64;
        (c.frame_ns / min + 1) as u64
    }

    /// Parses a cost file (TOML: `other_modules_us`, `<class>_us` for each class, `note`).
    /// A key that is missing keeps the default's value; an unknown key, a value that is not a
    /// number or out of range is an error naming its line.
    pub fn from_toml(text: &str) -> Result<CostTable, CostError> {
        let table: toml::Table = toml::from_str(text).map_err(|e| {
            let line = e
                .span()
                .map(|s| text[..s.start.min(text.len())].matches('\n').count() + 1);
            cost_error(line, e.message().to_string())
        })?;
        let line_of = |key: &str| {
            text.lines()
                .position(|l| {
                    let l = l.trim_start();
                    l.strip_prefix(key)
                        .is_some_and(|rest| rest.trim_start().starts_with('='))
                })
                .map(|i| i + 1)
        };
        let mut out = CostTable {
            note: String::new(),
            ..CostTable::default()
        };
        for (key, value) in &table {
            let number = || -> Result<f64, CostError> {
                match value {
                    toml::Value::Float(f) => Ok(*f),
                    toml::Value::Integer(i) => Ok(*i as f64),
                    other => Err(cost_error(
                        line_of(key),
                        format!("{key} = {other}: give a number of µs"),
                    )),
                }
            };
            if key == "note" {
                match value {
                    toml::Value::String(s) => out.note = s.clone(),
                    other => {
                        return Err(cost_error(
                            line_of(key),
                            format!("note = {other}: give a string"),
                        ))
                    }
                }
            } else if key == "other_modules_us" {
                out.other_modules_us = number()?;
            } else if let Some(c) = CostClass::ALL.iter().find(|c| c.key() == *key) {
                out.set(*c, number()?);
            } else {
                let keys: Vec<String> = CostClass::ALL.iter().map(|c| c.key()).collect();
                return Err(cost_error(
                    line_of(key),
                    format!(
                        "unknown key {key} (the keys are note, other_modules_us, {})",
                        keys.join(", ")
                    ),
                ));
            }
        }
        out.validate().map_err(|mut e| {
            let key = e.message.split(' ').next().unwrap_or("").to_string();
            e.line = line_of(&key);
            e
        })?;
        Ok(out)
    }

    /// The cost file that [`CostTable::from_toml`] reads back.
    pub fn to_toml(&self) -> String {
        let mut s = String::from(
            "# nxtbal's VM cost table: µs of VM time per instruction, by class; an estimate.\n\
             # Use it with `nxtbal vm run PROG.rxe --costs FILE`, or on the virtual brick with\n\
             # --set virtual.vm_costs_file='\"FILE\"'.\n",
        );
        let note = self.note.replace('\\', "\\\\").replace('"', "\\\"");
        let _ = writeln!(s, "note = \"{note}\"");
        let _ = writeln!(s, "other_modules_us = {:.3}", self.other_modules_us);
        for c in CostClass::ALL {
            let _ = writeln!(s, "{} = {:.3}", c.key(), self.get(c));
        }
        s
    }

    /// The table in integer nanoseconds, as the scheduler spends it.
    pub fn compile(&self) -> CompiledCosts {
        let mut ns = [0u32; CLASSES];
        for c in CostClass::ALL {
            ns[c.index()] = (self.get(c).clamp(MIN_COST_US, MAX_COST_US) * 1000.0).round() as u32;
        }
        let share = (1000.0 - self.other_modules_us).clamp(1.0, 1000.0);
        CompiledCosts {
            ns,
            frame_ns: (share * 1000.0).round() as i64,
        }
    }
}

/// The cost table in nanoseconds.
#[derive(Debug, Clone, PartialEq, Eq)]
pub struct CompiledCosts {
    ns: [u32; CLASSES],
    frame_ns: i64,
}

/// What one instruction is charged: its class and, for SETOUT, its field pairs.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub struct Charge {
    /// The class.
    pub class: CostClass,
    /// SETOUT's field pairs (0 for the others).
    pub pairs: u16,
}

/// The class an instruction is charged as: its opcode's [`Class`] from the one opcode table,
/// float arithmetic when a math, compare or branch instruction has a float operand (the types
/// are in the TOC, so this is known when the instruction is decoded), and system calls by kind.
pub fn charge(instr: &Instr, toc: &[TocEntry]) -> Charge {
    let plain = |class| Charge { class, pairs: 0 };
    match instr {
        Instr::Short { op, .. } => plain(match op {
            Short::Mov => CostClass::Move,
            Short::Acquire | Short::Release | Short::SubCall => CostClass::Control,
        }),
        Instr::Long { info, args, .. } => {
            let any_float = || {
                args.iter().enumerate().any(|(i, &id)| {
                    info.args.get(i).copied().unwrap_or(Arg::Ds) == Arg::Ds
                        && toc
                            .get(id as usize)
                            .is_some_and(|e| e.type_code == TypeCode::Float)
                })
            };
            match info.class {
                Class::Math | Class::Compare | Class::Branch if any_float() => {
                    plain(CostClass::Float)
                }
                Class::Math => plain(CostClass::Math),
                Class::Compare => plain(CostClass::Compare),
                Class::Branch => plain(CostClass::Branch),
                Class::Aggregate => plain(CostClass::Array),
                Class::NumToStr => plain(CostClass::NumToStr),
                Class::Move => plain(CostClass::Move),
                Class::Control => plain(CostClass::Control),
                Class::Io => plain(CostClass::Io),
                Class::SetOut => Charge {
                    class: CostClass::SetOut,
                    pairs: (args.len().saturating_sub(1) / 2) as u16,
                },
                Class::Syscall => plain(match args.first() {
                    Some(13) => CostClass::DrawText,
                    Some(4) => CostClass::FileWrite,
                    _ => CostClass::Syscall,
                }),
            }
        }
    }
}

impl CompiledCosts {
    /// Nanoseconds an instruction costs.
    pub fn ns_of(&self, c: Charge) -> u32 {
        self.ns[c.class.index()].saturating_add(
            self.ns[CostClass::SetOutPair.index()].saturating_mul(u32::from(c.pairs)),
        )
    }
}

/// What a run used, as the cost table estimates it.
#[derive(Debug, Clone, Copy, PartialEq, Default, serde::Serialize)]
pub struct TimingReport {
    /// 1 ms frames run.
    pub frames: u64,
    /// The VM's share of each frame, µs.
    pub frame_budget_us: f64,
    /// VM time used in all, ms (estimate).
    pub busy_ms: f64,
    /// VM time used per frame on average, µs (estimate).
    pub mean_busy_us_per_frame: f64,
    /// The most VM time used in one frame, µs (estimate).
    pub max_busy_us_per_frame: f64,
    /// Busy spells: from the VM having work until every clump sleeps again.
    pub busy_spells: u64,
    /// The mean busy spell, ms of wall time (estimate).
    pub mean_busy_spell_ms: f64,
    /// The longest busy spell, ms of wall time (estimate): for a loop that waits after its
    /// work, its period is about this plus the wait; a loop paced by CurrentTick keeps its
    /// period while this is shorter.
    pub max_busy_spell_ms: f64,
}

/// The scheduler's clock: the per-instruction costs of the program (learnt as each instruction
/// is first decoded), the frame budget with the overrun carried, and the report.
#[derive(Debug, Clone)]
pub struct Meter {
    costs: CompiledCosts,
    by_pc: Vec<u32>,
    carry_ns: i64,
    frames: u64,
    busy_ns: u64,
    max_frame_ns: i64,
    spell_start: Option<u64>,
    spells: u64,
    spell_sum_ns: u64,
    spell_max_ns: u64,
}

impl Meter {
    /// A meter for a program of `code_words` words.
    pub fn new(table: &CostTable, code_words: usize) -> Meter {
        Meter {
            costs: table.compile(),
            by_pc: vec![0; code_words],
            carry_ns: 0,
            frames: 0,
            busy_ns: 0,
            max_frame_ns: 0,
            spell_start: None,
            spells: 0,
            spell_sum_ns: 0,
            spell_max_ns: 0,
        }
    }

    /// Records the cost of the instruction decoded at `pc`.
    pub fn learn(&mut self, pc: usize, instr: &Instr, toc: &[TocEntry]) {
        let ns = self.costs.ns_of(charge(instr, toc));
        if let Some(slot) = self.by_pc.get_mut(pc) {
            *slot = ns;
        }
    }

    /// The cost of the instruction at `pc`, ns (after [`Meter::learn`]).
    #[inline]
    pub fn cost_at(&self, pc: usize) -> i64 {
        self.by_pc.get(pc).copied().unwrap_or(0) as i64
    }

    /// A frame begins: the VM's budget, ns (the frame's share less what the last instruction
    /// overran; zero or less means the frame is still taken).
    #[inline]
    pub fn begin_frame(&self) -> i64 {
        self.costs.frame_ns + self.carry_ns
    }

    /// A frame ends with `left` ns of its budget (negative: the last instruction overran).
    pub fn end_frame(&mut self, left: i64) {
        let frame = self.costs.frame_ns;
        let busy = frame - left.max(0);
        self.carry_ns = left.min(0);
        if busy > 0 && self.spell_start.is_none() {
            self.spell_start = Some(self.frames);
        }
        if left > 0
            && let Some(start) = self.spell_start.take()
        {
            // From the VM's start in the first frame to its end in this one.
            let ns = (self.frames - start) * 1_000_000 + busy.max(0) as u64;
            self.spells += 1;
            self.spell_sum_ns += ns;
            self.spell_max_ns = self.spell_max_ns.max(ns);
        }
        self.busy_ns += busy.max(0) as u64;
        self.max_frame_ns = self.max_frame_ns.max(busy);
        self.frames += 1;
    }

    /// What the run used so far.
    pub fn report(&self) -> TimingReport {
        let frames = self.frames.max(1) as f64;
        TimingReport {
            frames: self.frames,
            frame_budget_us: self.costs.frame_ns as f64 / 1000.0,
            busy_ms: self.busy_ns as f64 / 1e6,
            mean_busy_us_per_frame: self.busy_ns as f64 / 1000.0 / frames,
            max_busy_us_per_frame: self.max_frame_ns as f64 / 1000.0,
            busy_spells: self.spells,
            mean_busy_spell_ms: if self.spells > 0 {
                self.spell_sum_ns as f64 / 1e6 / self.spells as f64
            } else {
                0.0
            },
            max_busy_spell_ms: self.spell_max_ns as f64 / 1e6,
        }
    }
}

// ---------------------------------------------------------------------------------------------
// Fitting the table from the calibration program's file.

/// The header line of `timing.csv`.
pub const TIMING_CSV_HEADER: &str = "bench,loops,per_loop,elapsed_ms";
/// The file the calibration program writes on the brick.
pub const TIMING_CSV_FILE: &str = "timing.csv";

/// What a benchmark of the calibration program measures.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum Bench {
    /// The loop alone.
    Empty,
    /// `per_loop` instructions of one class per iteration.
    Class(CostClass),
    /// `per_loop` SETOUTs with this many field pairs each.
    SetOut(u16),
}

/// The calibration program's benchmarks, by name (as in `data/nxc/timing.nxc`).
pub const BENCHES: [(&str, Bench); 15] = [
    ("empty", Bench::Empty),
    ("move", Bench::Class(CostClass::Move)),
    ("math", Bench::Class(CostClass::Math)),
    ("float", Bench::Class(CostClass::Float)),
    ("compare", Bench::Class(CostClass::Compare)),
    ("branch", Bench::Class(CostClass::Branch)),
    ("control", Bench::Class(CostClass::Control)),
    ("array", Bench::Class(CostClass::Array)),
    ("numtostr", Bench::Class(CostClass::NumToStr)),
    ("io", Bench::Class(CostClass::Io)),
    ("setout1", Bench::SetOut(1)),
    ("setout4", Bench::SetOut(4)),
    ("draw_text", Bench::Class(CostClass::DrawText)),
    ("file_write", Bench::Class(CostClass::FileWrite)),
    ("syscall", Bench::Class(CostClass::Syscall)),
];

/// The empty loop's instructions by class (nbc 1.2.1.r4, -Z1).
pub const EMPTY_LOOP_MIX: [(CostClass, u32); 4] = [
    (CostClass::Move, 4),
    (CostClass::Compare, 1),
    (CostClass::Branch, 4),
    (CostClass::Math, 1),
];

/// One row of `timing.csv`.
#[derive(Debug, Clone, PartialEq, serde::Serialize)]
pub struct TimingRow {
    /// Line number in the file.
    pub line: usize,
    /// Benchmark name.
    pub bench: String,
    /// Loop iterations.
    pub loops: u32,
    /// Instructions of the class per iteration.
    pub per_loop: u32,
    /// Elapsed ms (CurrentTick difference).
    pub elapsed_ms: f64,
    /// µs of VM time per instruction, the loop subtracted (the empty row: per iteration).
    pub per_instruction_us: f64,
}

/// A fitted table with what it came from.
#[derive(Debug, Clone, PartialEq)]
pub struct Fit {
    /// The table.
    pub table: CostTable,
    /// The rows read.
    pub rows: Vec<TimingRow>,
    /// The empty loop's 10 000 iterations, s, as measured (compare [`PUBLISHED_EMPTY_LOOP_S`]).
    pub empty_loop_s: f64,
    /// The same predicted by the fitted table from the loop's instruction mix, s.
    pub empty_loop_fitted_s: f64,
    /// Classes the file did not measure (their cost is the base table's) and costs clamped.
    pub warnings: Vec<String>,
}

fn fit_error(line: usize, message: String) -> CostError {
    cost_error(Some(line), message)
}

/// Fits a cost table from the calibration program's file. The other modules' share and the
/// costs of classes the file does not measure come from `base`. Each class's cost is
/// `(elapsed − loops × empty_elapsed / empty_loops) × (1000 − other_modules_us) / (loops ×
/// per_loop)` µs; SETOUT's base and per-pair costs are the straight line through its rows'
/// per-instruction costs against their pair counts.
pub fn fit(text: &str, base: &CostTable) -> Result<Fit, CostError> {
    base.validate()?;
    let mut header_seen = false;
    let mut rows: Vec<(TimingRow, Bench)> = Vec::new();
    let mut last_line = 0;
    for (i, raw) in text.split('\n').enumerate() {
        let line_no = i + 1;
        // The brick pads a file to its created size; WriteLn ends lines with CR LF.
        let line = raw.trim_matches(|c: char| c == '\0' || c == '\u{FF}' || c.is_whitespace());
        if line.is_empty() || line.starts_with('#') {
            continue;
        }
        last_line = line_no;
        if !header_seen {
            if line.replace(' ', "") != TIMING_CSV_HEADER {
                return Err(fit_error(
                    line_no,
                    format!("expected the header \"{TIMING_CSV_HEADER}\", found \"{line}\""),
                ));
            }
            header_seen = true;
            continue;
        }
        let fields: Vec<&str> = line.split(',').map(str::trim).collect();
        if fields.len() != 4 {
            return Err(fit_error(
                line_no,
                format!(
                    "\"{line}\" has {} fields; a row is {TIMING_CSV_HEADER}",
                    fields.len()
                ),
            ));
        }
        let name = fields[0];
        let Some(&(_, bench)) = BENCHES.iter().find(|(n, _)| *n == name) else {
            let names: Vec<&str> = BENCHES.iter().map(|(n, _)| *n).collect();
            return Err(fit_error(
                line_no,
                format!(
                    "unknown bench \"{name}\" (the benches are {})",
                    names.join(", ")
                ),
            ));
        };
        if let Some((prev, _)) = rows.iter().find(|(r, _)| r.bench == name) {
            return Err(fit_error(
                line_no,
                format!("bench \"{name}\" again (first on line {})", prev.line),
            ));
        }
        let count = |what: &str, s: &str| -> Result<u32, CostError> {
            match s.parse::<u32>() {
                Ok(v) if v > 0 => Ok(v),
                _ => Err(fit_error(
                    line_no,
                    format!("{what} \"{s}\" of bench {name}: give a whole number > 0"),
                )),
            }
        };
        let loops = count("loops", fields[1])?;
        let per_loop = count("per_loop", fields[2])?;
        let elapsed_ms = match fields[3].parse::<f64>() {
            Ok(v) if v.is_finite() && v >= 0.0 => v,
            _ => {
                return Err(fit_error(
                    line_no,
                    format!(
                        "elapsed_ms \"{}\" of bench {name}: give a number of ms >= 0",
                        fields[3]
                    ),
                ))
            }
        };
        rows.push((
            TimingRow {
                line: line_no,
                bench: name.to_string(),
                loops,
                per_loop,
                elapsed_ms,
                per_instruction_us: 0.0,
            },
            bench,
        ));
    }
    if !header_seen {
        return Err(fit_error(
            last_line.max(1),
            format!("no header \"{TIMING_CSV_HEADER}\": is this the file timing.nxc writes?"),
        ));
    }
    let Some(empty) = rows
        .iter()
        .find(|(_, b)| *b == Bench::Empty)
        .map(|(r, _)| r.clone())
    else {
        return Err(fit_error(
            last_line.max(1),
            "no \"empty\" row: the loop's own time cannot be subtracted".into(),
        ));
    };
    let share_us = base.frame_budget_us();
    let loop_ms = empty.elapsed_ms / f64::from(empty.loops);
    if empty.elapsed_ms <= 0.0 {
        return Err(fit_error(
            empty.line,
            "the empty loop took 0 ms: too few loops to time with a 1 ms tick".into(),
        ));
    }
    let mut table = base.clone();
    let mut warnings = Vec::new();
    let mut measured = [false; CLASSES];
    let mut setout_points: Vec<(f64, f64, usize)> = Vec::new();
    for (row, bench) in &mut rows {
        let loops = f64::from(row.loops);
        if *bench == Bench::Empty {
            row.per_instruction_us = loop_ms * share_us / f64::from(row.per_loop);
            continue;
        }
        let net_ms = row.elapsed_ms - loops * loop_ms;
        let us = net_ms * share_us / (loops * f64::from(row.per_loop));
        row.per_instruction_us = us;
        match *bench {
            Bench::Class(c) => {
                measured[c.index()] = true;
                table.set(c, clamp_cost(us, c.key(), row.line, &mut warnings));
            }
            Bench::SetOut(pairs) => setout_points.push((f64::from(pairs), us, row.line)),
            Bench::Empty => {}
        }
    }
    let distinct = {
        let mut p: Vec<f64> = setout_points.iter().map(|x| x.0).collect();
        p.sort_by(f64::total_cmp);
        p.dedup();
        p.len()
    };
    if distinct >= 2 {
        let n = setout_points.len() as f64;
        let mx = setout_points.iter().map(|p| p.0).sum::<f64>() / n;
        let my = setout_points.iter().map(|p| p.1).sum::<f64>() / n;
        let sxy: f64 = setout_points.iter().map(|p| (p.0 - mx) * (p.1 - my)).sum();
        let sxx: f64 = setout_points.iter().map(|p| (p.0 - mx).powi(2)).sum();
        let slope = sxy / sxx;
        let intercept = my - slope * mx;
        let line = setout_points[0].2;
        measured[CostClass::SetOut.index()] = true;
        measured[CostClass::SetOutPair.index()] = true;
        table.set(
            CostClass::SetOutPair,
            clamp_cost(slope, CostClass::SetOutPair.key(), line, &mut warnings),
        );
        table.set(
            CostClass::SetOut,
            clamp_cost(intercept, CostClass::SetOut.key(), line, &mut warnings),
        );
    } else if !setout_points.is_empty() {
        warnings.push(
            "SETOUT was timed with one pair count only: its base and per-pair costs need two \
             (setout1 and setout4); both kept"
                .into(),
        );
    }
    for c in CostClass::ALL {
        if !measured[c.index()] {
            warnings.push(format!(
                "{} not measured: kept {:.3} µs",
                c.key(),
                table.get(c)
            ));
        }
    }
    let mix_us: f64 = EMPTY_LOOP_MIX
        .iter()
        .map(|&(c, n)| table.get(c) * f64::from(n))
        .sum();
    let iterations = f64::from(PUBLISHED_EMPTY_LOOP_ITERATIONS);
    table.note = format!(
        "fitted from timing.csv ({} benches; other_modules_us kept at {:.1})",
        rows.len(),
        table.other_modules_us
    );
    table.validate()?;
    Ok(Fit {
        table,
        rows: rows.into_iter().map(|(r, _)| r).collect(),
        empty_loop_s: loop_ms * iterations / 1000.0,
        empty_loop_fitted_s: mix_us / share_us * iterations / 1000.0,
        warnings,
    })
}

fn clamp_cost(us: f64, key: String, line: usize, warnings: &mut Vec<String>) -> f64 {
    if us < MIN_COST_US {
        warnings.push(format!(
            "line {line}: {key} came out {us:.4} µs (no slower than the loop alone); \
             set to {MIN_COST_US}"
        ));
        MIN_COST_US
    } else if us > MAX_COST_US {
        warnings.push(format!(
            "line {line}: {key} came out {us:.1} µs; set to {MAX_COST_US}"
        ));
        MAX_COST_US
    } else {
        us
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn the_default_reproduces_the_published_empty_loop() {
        let t = CostTable::default();
        let per_iteration_us: f64 = EMPTY_LOOP_MIX
            .iter()
            .map(|&(c, n)| t.get(c) * f64::from(n))
            .sum();
        let s = per_iteration_us / t.frame_budget_us() * 10_000.0 / 1000.0;
        assert!((s - 0.773).abs() < 1e-9, "{s}");
        t.validate().unwrap();
    }

    #[test]
    fn a_cost_file_round_trips_and_bad_keys_name_their_line() {
        let t = CostTable::default();
        let back = CostTable::from_toml(&t.to_toml()).unwrap();
        for c in CostClass::ALL {
            assert!((back.get(c) - t.get(c)).abs() < 5e-4, "{}", c.key());
        }
        let e = CostTable::from_toml("move_us = 5\nfloat_uss = 3\n").unwrap_err();
        assert_eq!(e.line, Some(2), "{e}");
        assert!(e.to_string().contains("float_uss"), "{e}");
        let e = CostTable::from_toml("\nmove_us = -1\n").unwrap_err();
        assert_eq!(e.line, Some(2), "{e}");
        let e = CostTable::from_toml("move_us = \"fast\"\n").unwrap_err();
        assert_eq!(e.line, Some(1), "{e}");
        let e = CostTable::from_toml("move_us = [\n").unwrap_err();
        assert!(e.line.is_some(), "{e}");
        // A partial file keeps the defaults.
        let p = CostTable::from_toml("float_us = 30\n").unwrap();
        assert_eq!(p.get(CostClass::Float), 30.0);
        assert_eq!(p.get(CostClass::Move), t.get(CostClass::Move));
    }
}
