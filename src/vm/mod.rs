//! The NXT bytecode VM: runs the .rxe files that nbc makes, as the standard firmware runs them.
//!
//! - [`rxe`]: the loader and its consistency checks.
//! - [`dataspace`]: typed scalars, arrays (of arrays), clusters, strings, mutexes, the 32 KB
//!   pool.
//! - [`opcodes`]: the one opcode table, the decoder and the disassembler.
//! - the interpreter (`interp`) and the system calls (`syscall`), private.
//! - [`io`]: the IO map behind the [`io::Io`] trait: the brick's output, input and file-system
//!   modules ([`io::Modules`]) over a world of motors and sensors, and a headless world.
//! - [`fs`]: the flash file system as the firmware's loader keeps it.
//!
//! [`Interpreter`] is a running program without the IO map: whoever owns the modules (the
//! virtual brick's firmware) lends them to it for each frame ([`Interpreter::frame`]). [`Vm`] is
//! an interpreter that owns its IO map (a headless run, the tests).
//!
//! The scheduler is the firmware's (`cCmdCtrl`, `cCmdInterpFromClump`): the system runs in
//! 1 ms frames; each frame first lets the other modules run ([`io::Io::frame`]), wakes the
//! sleeping clumps whose time has come, then runs the head of the run queue for up to 20
//! instructions, rotates it to the tail, and so on until the frame's time is used up. How long
//! each instruction takes is an **estimate**: a cost per opcode class ([`timing::CostTable`],
//! [`VmSettings::costs`]); [`Interpreter::timing`] reports the time a run used.
//!
//! The VM depends only on `model` (for the headless motors) and `nxt` (the brick's status
//! codes); the virtual brick uses it, not the reverse.

pub mod dataspace;
pub mod display;
pub mod fs;
pub mod input;
mod interp;
pub mod io;
pub mod iomap;
pub mod mailbox;
pub mod opcodes;
pub mod output;
pub mod pool;
pub mod ric;
pub mod rxe;
pub mod sound;
mod syscall;
pub mod timing;

use dataspace::Dataspace;
use io::Io;
use opcodes::Instr;
use rand_xoshiro::rand_core::SeedableRng;
use rand_xoshiro::Xoshiro256PlusPlus;
use rxe::{Program, NOT_A_CLUMP};
use std::collections::{HashMap, VecDeque};
use std::ops::{Deref, DerefMut};
use std::sync::Arc;

pub use syscall::{SyscallDef, SyscallRecord, SYSCALLS, SYSCALL_NAMES};

/// The firmware's fatal status codes.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum FaultKind {
    /// ERR_ARG (−1): bad arguments (an index out of range, ...).
    Arg,
    /// ERR_INSTR (−2): an illegal instruction.
    Instr,
    /// ERR_MEM (−5): the 32 KB pool is full.
    Memory,
    /// ERR_BAD_PTR (−6): an argument that does not resolve (a bad dataspace id or offset).
    BadPointer,
}

impl FaultKind {
    /// The firmware's status byte.
    pub fn code(self) -> i8 {
        match self {
            FaultKind::Arg => -1,
            FaultKind::Instr => -2,
            FaultKind::Memory => -5,
            FaultKind::BadPointer => -6,
        }
    }

    /// The firmware's name.
    pub fn name(self) -> &'static str {
        match self {
            FaultKind::Arg => "ERR_ARG",
            FaultKind::Instr => "ERR_INSTR",
            FaultKind::Memory => "ERR_MEM",
            FaultKind::BadPointer => "ERR_BAD_PTR",
        }
    }
}

/// Why a program stopped with an error: the firmware ends it with PROG_ERROR.
#[derive(Debug, Clone, PartialEq, Eq, thiserror::Error)]
#[error("{} at clump {clump}, word {pc}: {message}", kind.name())]
pub struct Fault {
    /// Which status.
    pub kind: FaultKind,
    /// The running clump.
    pub clump: u8,
    /// Word index of the instruction.
    pub pc: usize,
    /// What went wrong.
    pub message: String,
}

impl Fault {
    pub(crate) fn new(kind: FaultKind, message: String) -> Fault {
        Fault {
            kind,
            clump: NOT_A_CLUMP,
            pc: 0,
            message,
        }
    }
}

/// Settings of a run.
#[derive(Debug, Clone, PartialEq)]
pub struct VmSettings {
    /// What each instruction costs, by class, and the VM's share of a frame: an estimate. The
    /// default is derived from the one published figure (an empty 10 000-iteration NXC loop, 10
    /// instructions per iteration with nbc 1.2.1.r4 at -Z1, took about 0.773 s on firmware
    /// 1.29/1.31); the classes other than the simple ones are guesses until a table is fitted
    /// from a brick (`timing::fit`).
    pub costs: timing::CostTable,
    /// Instructions per slice before the run queue rotates (the firmware's 20).
    pub slice: u32,
    /// The tick (ms since power-on) of the first frame.
    pub start_tick_ms: u32,
    /// Seed of the RandomNumber syscall's stream.
    pub seed: u64,
    /// Record every system call with its arguments and result
    /// ([`Interpreter::take_syscall_trace`]).
    pub trace_syscalls: bool,
}

impl Default for VmSettings {
    fn default() -> Self {
        VmSettings {
            costs: timing::CostTable::default(),
            slice: 20,
            start_tick_ms: 0,
            seed: 1,
            trace_syscalls: false,
        }
    }
}

/// How the program stands.
#[derive(Debug, Clone, PartialEq, Eq)]
pub enum Status {
    /// Still running.
    Running,
    /// Ended normally: all clumps finished, or STOP.
    Finished,
    /// Ended with a fault (PROG_ERROR).
    Faulted(Fault),
    /// Stopped by a deactivation request (PROG_ABORT): Command.mod's DeactivateFlag set to TRUE
    /// through the IO map, as `c_cmd.c` cCmdCtrl honours it at the start of a frame.
    Aborted,
}

#[derive(Debug, Clone)]
struct ClumpState {
    pc: usize,
    fire: u8,
    wake_ms: u32,
}

/// Where a clump is queued.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
enum Queue {
    None,
    Run,
    Rest,
    Mutex,
}

/// What one instruction asks of the scheduler.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
enum Flow {
    /// Go on at pc + delta words.
    Next(i32),
    /// The clump finished (it is already dequeued and its dependents scheduled).
    Done,
    /// The clump left the run queue (subcall, mutex wait, sleep); resume at pc + delta.
    Suspend(i32),
    /// Rotate the run queue; resume at pc + delta.
    Rotate(i32),
    /// End the program.
    Stop,
}

type Cached = Result<Arc<(Instr, usize)>, Fault>;

pub use mailbox::{MAILBOXES, MESSAGES_PER_MAILBOX};

/// A running program, without the IO map it reads and writes: the modules' owner lends them
/// for each frame ([`Interpreter::frame`]).
pub struct Interpreter {
    program: Arc<Program>,
    ds: Dataspace,
    clumps: Vec<ClumpState>,
    queued: Vec<Queue>,
    run_q: VecDeque<u8>,
    rest_q: Vec<u8>,
    waits: HashMap<usize, VecDeque<u8>>,
    cache: Vec<Option<Cached>>,
    settings: VmSettings,
    tick_ms: u32,
    start_tick_ms: u32,
    /// The activation frame is still to come: the firmware activates a program in one frame
    /// and runs its first instruction in the next (`c_cmd.c` cCmdCtrl: VM_IDLE sets
    /// `StartTick = Tick` and waits out the frame; VM_RUN_FREE interprets from the next one).
    activating: bool,
    /// The program's file handle table (`c_cmd.c` VarsCmd.FileHandleTable): per handle, opened
    /// for writing, and the name, for FileResolveHandle.
    file_table: [Option<(bool, String)>; fs::MAX_HANDLES],
    /// The firmware's comm state the Bluetooth calls share (see `syscall.rs`).
    comm: syscall::Comm,
    /// Every system call, when `settings.trace_syscalls` is on (taken by
    /// [`Interpreter::take_syscall_trace`]).
    syscall_trace: Vec<syscall::SyscallRecord>,
    status: Status,
    instructions: u64,
    meter: timing::Meter,
    rng: Xoshiro256PlusPlus,
    /// Mailboxes: 0–9 the PC writes and the program reads, 10–19 the other way; the messages
    /// are arrays in the pool (`mailbox`).
    messages: [mailbox::MsgQueue<MESSAGES_PER_MAILBOX>; MAILBOXES],
    /// The datalog buffer (DatalogWrite; nobody reads it headless).
    datalog: mailbox::MsgQueue<{ mailbox::DATALOG_QUEUE_DEPTH }>,
}

/// A program and the IO map it owns (a headless run): an [`Interpreter`] (its accessors are
/// reached through `Deref`) with its `io`.
pub struct Vm<I: Io> {
    interpreter: Interpreter,
    /// The IO map.
    pub io: I,
}

impl<I: Io> Deref for Vm<I> {
    type Target = Interpreter;
    fn deref(&self) -> &Interpreter {
        &self.interpreter
    }
}

impl<I: Io> DerefMut for Vm<I> {
    fn deref_mut(&mut self) -> &mut Interpreter {
        &mut self.interpreter
    }
}

impl<I: Io> Vm<I> {
    /// Activates a program on `io`: resets the devices, queues the clumps with fire count 0.
    pub fn new(program: Arc<Program>, mut io: I, settings: VmSettings) -> Vm<I> {
        Vm {
            interpreter: Interpreter::new(program, &mut io, settings),
            io,
        }
    }

    /// Ends the VM and gives back its IO. A program still running is stopped as the firmware
    /// stops it: its devices are reset.
    pub fn into_io(mut self) -> I {
        self.interpreter.stop(&mut self.io);
        self.io
    }

    /// Runs frames for `ms` milliseconds or until the program ends.
    pub fn run_ms(&mut self, ms: u32) -> &Status {
        for _ in 0..ms {
            if self.interpreter.status != Status::Running {
                break;
            }
            self.frame();
        }
        &self.interpreter.status
    }

    /// Runs frames until the program ends, `max_ms` pass or `max_instructions` have run
    /// (checked after each frame, so at most one frame's worth more).
    pub fn run_bounded(&mut self, max_ms: u32, max_instructions: u64) -> &Status {
        for _ in 0..max_ms {
            let vm = &self.interpreter;
            if vm.status != Status::Running || vm.instructions >= max_instructions {
                break;
            }
            self.frame();
        }
        &self.interpreter.status
    }

    /// One 1 ms frame (see [`Interpreter::frame`]).
    pub fn frame(&mut self) {
        self.interpreter.frame(&mut self.io);
    }
}

/// The interpreter at work in one frame, with the IO map lent to it.
struct Exec<'a, I: Io> {
    vm: &'a mut Interpreter,
    io: &'a mut I,
}

impl<I: Io> Deref for Exec<'_, I> {
    type Target = Interpreter;
    fn deref(&self) -> &Interpreter {
        self.vm
    }
}

impl<I: Io> DerefMut for Exec<'_, I> {
    fn deref_mut(&mut self) -> &mut Interpreter {
        self.vm
    }
}

impl Interpreter {
    /// Activates a program: resets the devices of `io`, queues the clumps with fire count 0.
    pub fn new<I: Io>(program: Arc<Program>, io: &mut I, settings: VmSettings) -> Interpreter {
        io.reset_devices();
        let clumps: Vec<ClumpState> = program
            .clumps
            .iter()
            .map(|c| ClumpState {
                pc: c.code_start,
                fire: c.fire_count,
                wake_ms: 0,
            })
            .collect();
        let mut queued = vec![Queue::None; clumps.len()];
        let mut run_q = VecDeque::new();
        for (i, c) in program.clumps.iter().enumerate() {
            if c.fire_count == 0 {
                run_q.push_back(i as u8);
                queued[i] = Queue::Run;
            }
        }
        Interpreter {
            ds: Dataspace::new(&program),
            cache: vec![None; program.code.len()],
            clumps,
            queued,
            run_q,
            rest_q: Vec::new(),
            waits: HashMap::new(),
            tick_ms: settings.start_tick_ms,
            start_tick_ms: settings.start_tick_ms,
            activating: true,
            file_table: Default::default(),
            comm: syscall::Comm::default(),
            syscall_trace: Vec::new(),
            status: Status::Running,
            instructions: 0,
            meter: timing::Meter::new(&settings.costs, program.code.len()),
            rng: Xoshiro256PlusPlus::seed_from_u64(settings.seed),
            settings,
            program,
            messages: Default::default(),
            datalog: Default::default(),
        }
    }

    /// The system calls recorded since the last call (none unless
    /// [`VmSettings::trace_syscalls`]), oldest first.
    pub fn take_syscall_trace(&mut self) -> Vec<syscall::SyscallRecord> {
        std::mem::take(&mut self.syscall_trace)
    }

    /// The program's status.
    pub fn status(&self) -> &Status {
        &self.status
    }

    /// The tick of the next frame, ms.
    pub fn tick_ms(&self) -> u32 {
        self.tick_ms
    }

    /// Milliseconds since the program started.
    pub fn elapsed_ms(&self) -> u32 {
        self.tick_ms.wrapping_sub(self.start_tick_ms)
    }

    /// Instructions executed so far.
    pub fn instructions(&self) -> u64 {
        self.instructions
    }

    /// The time the run used, as the cost table estimates it.
    pub fn timing(&self) -> timing::TimingReport {
        self.meter.report()
    }

    /// The dataspace (for inspection).
    pub fn dataspace(&self) -> &Dataspace {
        &self.ds
    }

    /// The program.
    pub fn program(&self) -> &Program {
        &self.program
    }

    /// Stops the program as the firmware stops it (STOP PROGRAM, a new START): if it still
    /// runs, the devices of `io` are reset. Its status stays as it was.
    pub fn stop<I: Io>(&mut self, io: &mut I) {
        if self.status == Status::Running {
            io.reset_devices();
        }
    }

    /// One 1 ms frame on the lent IO map: the other modules, then the VM until the frame's
    /// time is used up.
    pub fn frame<I: Io>(&mut self, io: &mut I) {
        Exec { vm: self, io }.frame();
    }
}

impl<I: Io> Exec<'_, I> {
    fn frame(&mut self) {
        if self.status != Status::Running {
            return;
        }
        let tick = self.tick_ms;
        self.io.frame(tick);
        if self.activating {
            // The activation frame: the modules run, no instruction does, so the first one
            // sees a tick at least one past the start tick.
            self.activating = false;
            self.tick_ms = tick.wrapping_add(1);
            return;
        }
        // c_cmd.c cCmdCtrl, first thing in a running frame: a DeactivateFlag of TRUE is cleared
        // and the program aborted (VM_RESET1, PROG_ABORT) before any instruction runs.
        let cmd = self.io.iomaps().map_mut(iomap::module::COMMAND);
        if cmd[iomap::command::DEACTIVATE_FLAG] == 1 {
            cmd[iomap::command::DEACTIVATE_FLAG] = 0;
            self.finish(Status::Aborted);
            return;
        }
        // Wake the resting clumps whose time has come, in rest-queue order.
        let mut i = 0;
        while i < self.rest_q.len() {
            let c = self.rest_q[i];
            if wrapping_le(self.clumps[c as usize].wake_ms, tick) {
                self.rest_q.remove(i);
                self.enqueue_run(c);
            } else {
                i += 1;
            }
        }
        // ns of VM time left in this frame; an overrun of the last one is carried.
        let mut budget = self.meter.begin_frame();
        // Until all are asleep (or done), or the frame's time is used up.
        while let Some(&head) = self.run_q.front() {
            if budget <= 0 {
                break; // still paying for an instruction that overran
            }
            let result = self.interp_from_clump(head, &mut budget);
            match result {
                Err(f) => {
                    self.finish(Status::Faulted(f));
                    break;
                }
                Ok(Flow::Stop) => {
                    self.finish(Status::Finished);
                    break;
                }
                Ok(Flow::Rotate(_)) => self.rotate(),
                Ok(_) => {}
            }
            // Both queues empty: the program is done (clumps left waiting on a mutex forever
            // do not keep it alive, as in the firmware).
            if self.run_q.is_empty() {
                if self.rest_q.is_empty() {
                    self.finish(Status::Finished);
                }
                break;
            }
            if budget <= 0 {
                break; // TIMES_UP
            }
        }
        self.meter.end_frame(budget);
        self.tick_ms = tick.wrapping_add(1);
    }

    fn finish(&mut self, status: Status) {
        self.status = status;
        self.io.reset_devices();
    }

    /// Runs clump `c` (the run queue's head) for up to one slice or until the budget ends.
    /// Rotation for a full slice is reported as `Flow::Rotate`; a budget that runs out ends
    /// the frame (TIMES_UP, the firmware rotates then too).
    fn interp_from_clump(&mut self, c: u8, budget: &mut i64) -> Result<Flow, Fault> {
        let mut left = self.settings.slice.max(1);
        let (start, end) = {
            let r = &self.program.clumps[c as usize];
            (r.code_start, r.code_end)
        };
        loop {
            let pc = self.clumps[c as usize].pc;
            let flow = self.step(c, pc, start, end).map_err(|mut f| {
                f.clump = c;
                f.pc = pc;
                f
            })?;
            self.instructions += 1;
            *budget -= self.meter.cost_at(pc);
            let advance = |vm: &mut Self, delta: i32| -> Result<(), Fault> {
                let new = pc as i64 + delta as i64;
                if new < start as i64 || new >= end as i64 {
                    return Err(Fault {
                        kind: FaultKind::Instr,
                        clump: c,
                        pc,
                        message: format!(
                            "the next instruction would be at word {new}, outside clump {c}'s code {start}..{end}"
                        ),
                    });
                }
                vm.clumps[c as usize].pc = new as usize;
                Ok(())
            };
            match flow {
                Flow::Next(d) => advance(self, d)?,
                Flow::Done => {
                    let fire = self.program.clumps[c as usize].fire_count;
                    let cs = &mut self.clumps[c as usize];
                    cs.pc = start;
                    cs.fire = fire;
                    return Ok(flow);
                }
                Flow::Suspend(d) | Flow::Rotate(d) => {
                    advance(self, d)?;
                    return Ok(flow);
                }
                Flow::Stop => return Ok(flow),
            }
            if *budget <= 0 {
                self.rotate();
                return Ok(Flow::Next(0));
            }
            left -= 1;
            if left == 0 {
                return Ok(Flow::Rotate(0));
            }
        }
    }
}

impl Interpreter {
    fn rotate(&mut self) {
        if let Some(h) = self.run_q.pop_front() {
            self.run_q.push_back(h);
        }
    }

    fn enqueue_run(&mut self, c: u8) {
        self.run_q.push_back(c);
        self.queued[c as usize] = Queue::Run;
    }

    fn dequeue_run(&mut self, c: u8) {
        if let Some(i) = self.run_q.iter().position(|&x| x == c) {
            self.run_q.remove(i);
        }
        self.queued[c as usize] = Queue::None;
    }

    /// Decodes (once) the instruction at `pc`, bounded by its clump's code.
    fn fetch(&mut self, pc: usize, end: usize) -> Cached {
        if let Some(Some(c)) = self.cache.get(pc) {
            return c.clone();
        }
        let decoded = opcodes::decode(&self.program.code[..end], pc)
            .inspect(|(instr, _)| self.meter.learn(pc, instr, &self.program.toc))
            .map(Arc::new)
            .map_err(|e| Fault::new(FaultKind::Instr, e.to_string()));
        if pc < self.cache.len() {
            self.cache[pc] = Some(decoded.clone());
        }
        decoded
    }

    /// Schedules the dependents `begin..=end` of clump `c` (FINCLUMP).
    fn schedule_dependents(&mut self, c: u8, begin: i16, end: i16) -> Result<(), Fault> {
        if begin == -1 && end == -1 {
            return Ok(());
        }
        let deps = &self.program.clumps[c as usize].dependents;
        if begin < 0 || end < begin || end as usize >= deps.len() {
            return Err(Fault::new(
                FaultKind::Instr,
                format!(
                    "exit {begin}, {end}: clump {c} has {} dependents",
                    deps.len()
                ),
            ));
        }
        let targets: Vec<u8> = deps[begin as usize..=end as usize].to_vec();
        for t in targets {
            self.fire(t)?;
        }
        Ok(())
    }

    /// One upstream clump finished: decrement `t`'s fire count, queue it at 0.
    fn fire(&mut self, t: u8) -> Result<(), Fault> {
        let cs = self
            .clumps
            .get_mut(t as usize)
            .ok_or_else(|| Fault::new(FaultKind::Instr, format!("clump {t} does not exist")))?;
        cs.fire = cs.fire.wrapping_sub(1);
        if cs.fire == 0 {
            if self.queued[t as usize] != Queue::None {
                return Err(Fault::new(
                    FaultKind::Instr,
                    format!("clump {t} is scheduled while it is already queued"),
                ));
            }
            self.enqueue_run(t);
        }
        Ok(())
    }

    fn tick(&self) -> u32 {
        self.tick_ms
    }

    fn random_i16(&mut self) -> i16 {
        use rand_xoshiro::rand_core::Rng;
        (self.rng.next_u32() >> 16) as u16 as i16
    }
}

fn wrapping_le(a: u32, b: u32) -> bool {
    // a <= b for ticks that may wrap: the firmware compares plain ULONGs; 49 days of ticks
    // never wrap in a run, so a plain comparison matches it.
    a <= b
}

/// What a headless run produced.
#[derive(Debug, Clone)]
pub struct HeadlessRun {
    /// How the program ended (or `Running` when the duration ran out).
    pub status: Status,
    /// Milliseconds run.
    pub elapsed_ms: u32,
    /// Instructions executed.
    pub instructions: u64,
    /// The time the run used, as the cost table estimates it.
    pub timing: timing::TimingReport,
    /// What the run left: screen, texts, tones, files.
    pub io: io::EndOfRun,
    /// The IO map every `sample_ms`.
    pub trace: Vec<io::IoSample>,
    /// Messages left in the mailboxes.
    pub mailboxes: Vec<(usize, Vec<Vec<u8>>)>,
}

/// Runs a program in the headless world for up to `duration_ms`, sampling the IO map every
/// `sample_ms` (0: never).
pub fn run_headless(
    program: Arc<Program>,
    world: io::HeadlessSettings,
    settings: VmSettings,
    duration_ms: u32,
    sample_ms: u32,
) -> HeadlessRun {
    run_headless_traced(
        program,
        world,
        settings,
        duration_ms,
        sample_ms,
        &mut |_| {},
    )
}

/// [`run_headless`], handing each system call to `on_syscall` as it is made (when
/// [`VmSettings::trace_syscalls`] is on).
pub fn run_headless_traced(
    program: Arc<Program>,
    world: io::HeadlessSettings,
    settings: VmSettings,
    duration_ms: u32,
    sample_ms: u32,
    on_syscall: &mut dyn FnMut(&SyscallRecord),
) -> HeadlessRun {
    let mut vm = Vm::new(program, io::HeadlessIo::new(world), settings);
    let mut trace = Vec::new();
    for t in 0..duration_ms {
        if sample_ms > 0 && t % sample_ms == 0 {
            trace.push(vm.io.sample(t));
        }
        vm.frame();
        for r in vm.take_syscall_trace() {
            on_syscall(&r);
        }
        if *vm.status() != Status::Running {
            trace.push(vm.io.sample(vm.elapsed_ms()));
            break;
        }
    }
    HeadlessRun {
        status: vm.status().clone(),
        elapsed_ms: vm.elapsed_ms(),
        instructions: vm.instructions(),
        timing: vm.timing(),
        mailboxes: vm.mailboxes(),
        io: vm.io.end_of_run(),
        trace,
    }
}
