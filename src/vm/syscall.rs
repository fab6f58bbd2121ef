//! System calls: `SYSCALL id, cluster`, the cluster's top-level members passed by position.
//! Every id of LEGO firmware 1.29's table (`c_cmd.c` SysCallFuncs, 48 entries) does what its
//! `cCmdWrap*` function does, or answers what the firmware answers when the module behind it has
//! nothing (no Bluetooth connection, no colour sensor). CommBTRead is the one the firmware
//! itself ends a program with (ERR_INSTR); an id past the table is ERR_INSTR too (OP_SYSCALL).

use super::dataspace::Place;
use super::fs::{self, loader_word};
use super::mailbox::{
    ERR_INVALID_QUEUE, ERR_INVALID_SIZE, MAX_DATALOG_SIZE, STAT_MSG_BUFFERWRAP,
    STAT_MSG_EMPTY_MAILBOX,
};
use super::rxe::TypeCode;
use super::{iomap, ric, sound, Exec, Fault, FaultKind, Io};
use std::fmt;

/// One system call of the firmware's table: its name and its cluster's members, in order (the
/// `ArgV` comments of `c_cmd.c`'s `cCmdWrap*` functions).
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub struct SyscallDef {
    /// The name, as `SysCallFuncs` has it without `cCmdWrap`.
    pub name: &'static str,
    /// The cluster's members.
    pub params: &'static [&'static str],
}

const fn def(name: &'static str, params: &'static [&'static str]) -> SyscallDef {
    SyscallDef { name, params }
}

/// The firmware's system calls, by id (LEGO 1.29, `c_cmd.c` SysCallFuncs).
pub const SYSCALLS: [SyscallDef; 48] = [
    def("FileOpenRead", &["status", "handle", "filename", "length"]),
    def("FileOpenWrite", &["status", "handle", "filename", "length"]),
    def(
        "FileOpenAppend",
        &["status", "handle", "filename", "length"],
    ),
    def("FileRead", &["status", "handle", "buffer", "length"]),
    def("FileWrite", &["status", "handle", "buffer", "length"]),
    def("FileClose", &["status", "handle"]),
    def(
        "FileResolveHandle",
        &["status", "handle", "write", "filename"],
    ),
    def("FileRename", &["status", "old", "new"]),
    def("FileDelete", &["status", "filename"]),
    def("SoundPlayFile", &["status", "filename", "loop", "volume"]),
    def(
        "SoundPlayTone",
        &["status", "frequency", "duration", "loop", "volume"],
    ),
    def("SoundGetState", &["state", "flags"]),
    def("SoundSetState", &["result", "state", "flags"]),
    def("DrawText", &["status", "location", "text", "options"]),
    def("DrawPoint", &["status", "location", "options"]),
    def("DrawLine", &["status", "start", "end", "options"]),
    def("DrawCircle", &["status", "center", "size", "options"]),
    def("DrawRect", &["status", "location", "size", "options"]),
    def(
        "DrawGraphic",
        &["status", "location", "filename", "variables", "options"],
    ),
    def("SetScreenMode", &["status", "mode"]),
    def(
        "ReadButton",
        &["status", "index", "pressed", "count", "reset"],
    ),
    def("CommLSWrite", &["status", "port", "buffer", "return_len"]),
    def("CommLSRead", &["status", "port", "buffer", "buffer_len"]),
    def("CommLSCheckStatus", &["status", "port", "bytes_ready"]),
    def("RandomNumber", &["result"]),
    def("GetStartTick", &["result"]),
    def("MessageWrite", &["status", "queue", "message"]),
    def("MessageRead", &["status", "queue", "remove", "message"]),
    def("CommBTCheckStatus", &["status", "connection"]),
    def("CommBTWrite", &["status", "connection", "buffer"]),
    def("CommBTRead", &["status", "count", "buffer"]),
    def("KeepAlive", &["result"]),
    def(
        "IOMapRead",
        &["status", "module", "offset", "count", "buffer"],
    ),
    def("IOMapWrite", &["status", "module", "offset", "buffer"]),
    def(
        "ColorSensorRead",
        &[
            "status",
            "port",
            "color",
            "raw",
            "normalized",
            "scaled",
            "invalid",
        ],
    ),
    def("CommBTOnOff", &["status", "power"]),
    def(
        "CommBTConnection",
        &["status", "action", "name", "connection"],
    ),
    def("CommHSWrite", &["status", "port", "buffer", "return_len"]),
    def("CommHSRead", &["status", "port", "buffer", "buffer_len"]),
    def("CommHSCheckStatus", &["status", "port", "bytes_ready"]),
    def("ReadSemData", &["result", "which"]),
    def("WriteSemData", &["result", "which", "value", "action"]),
    def("ComputeCalibValue", &["result", "name", "raw"]),
    def("UpdateCalibCacheInfo", &["result", "name", "min", "max"]),
    def("DatalogWrite", &["status", "message"]),
    def("DatalogGetTimes", &["sync_time", "sync_tick"]),
    def("SetSleepTimeout", &["status", "ms"]),
    def("ListFiles", &["status", "pattern", "list"]),
];

const fn names() -> [&'static str; 48] {
    let mut out = [""; 48];
    let mut i = 0;
    while i < 48 {
        out[i] = SYSCALLS[i].name;
        i += 1;
    }
    out
}

/// The firmware's system-call names, by id ([`SYSCALLS`]).
pub const SYSCALL_NAMES: [&str; 48] = names();

const STAT_COMM_PENDING: i8 = 32;
const ERR_INVALID_PORT: i8 = -16;
const ERR_COMM_CHAN_NOT_READY: i8 = -32;
const ERR_RC_ILLEGAL_VAL: i8 = -64;
/// `c_cmd.h` NOT_A_HANDLE; `modules.h` HANDLEALREADYCLOSED.
const NOT_A_HANDLE: u32 = 0xFF;
const HANDLE_ALREADY_CLOSED: u32 = 0x8800;
/// `c_comm.iom` SIZE_OF_BT_CONNECT_TABLE; `modules.h` INPROGRESS.
const BT_CONNECTIONS: u32 = 4;
const INPROGRESS: u8 = 0x01;
/// `c_input.iom` NO_OF_COLORS; the colour sensor types COLORFULL..COLORNONE (0x0D..=0x11).
const NO_OF_COLORS: u16 = 4;
/// `c_ui.iom` UI_RESET_SLEEP_TIMER (Ui Flags).
const UI_RESET_SLEEP_TIMER: u8 = 0x10;
/// `c_ui.iom` Flags' offset.
const UI_FLAGS: usize = 26;

/// The comm and datalog state the Bluetooth, semaphore, calibration and datalog calls share (a
/// brick with Bluetooth on and no connection, no device known).
#[derive(Debug, Clone, Default)]
pub struct Comm {
    /// VarsCmd.CommStat is INPROGRESS: a CommBTWrite was accepted by `c_comm.c` cCommReq
    /// (which answers INPROGRESS before it looks at the connection) and nothing completes it.
    in_progress: bool,
    /// Bluetooth switched off (CommBTOnOff 0).
    bt_off: bool,
    /// gUsageSemData, gRequestSemData.
    sem: [u8; 2],
    /// The calibration cache: (name, min, max).
    calib: Vec<(String, i16, i16)>,
}

/// One system call as `vm run --trace-syscalls` prints it: its arguments before the call and
/// after (the results are the arguments it wrote).
#[derive(Debug, Clone, PartialEq)]
pub struct SyscallRecord {
    /// The tick, ms.
    pub tick_ms: u32,
    /// The id.
    pub id: u16,
    /// Each argument: (name, value before, value after).
    pub args: Vec<(String, String, String)>,
    /// The call ended the program.
    pub fault: Option<String>,
}

impl fmt::Display for SyscallRecord {
    fn fmt(&self, f: &mut fmt::Formatter<'_>) -> fmt::Result {
        let name = SYSCALL_NAMES.get(self.id as usize).unwrap_or(&"?");
        write!(f, "[{:>7} ms] {name}(", self.tick_ms)?;
        let mut results = Vec::new();
        for (i, (n, before, after)) in self.args.iter().enumerate() {
            if i > 0 {
                write!(f, ", ")?;
            }
            write!(f, "{n}={before}")?;
            // The first member is the result: always shown; the others when they changed.
            if i == 0 || after != before {
                results.push(format!("{n}={after}"));
            }
        }
        write!(f, ")")?;
        if let Some(fault) = &self.fault {
            write!(f, " -> fault: {fault}")
        } else {
            write!(f, " -> {}", results.join(", "))
        }
    }
}

impl<I: Io> Exec<'_, I> {
    pub(super) fn syscall(&mut self, id: u16, cluster: u16) -> Result<(), Fault> {
        if !self.settings.trace_syscalls {
            return self.dispatch(id, cluster);
        }
        let args = self.syscall_args(cluster).unwrap_or_default();
        let params = SYSCALLS.get(id as usize).map_or(&[][..], |d| d.params);
        let name = |i: usize| params.get(i).map_or(format!("arg{i}"), |n| n.to_string());
        let before: Vec<String> = args.iter().map(|&p| self.describe(p)).collect();
        let r = self.dispatch(id, cluster);
        let record = SyscallRecord {
            tick_ms: self.tick(),
            id,
            args: args
                .iter()
                .zip(before)
                .enumerate()
                .map(|(i, (&p, b))| (name(i), b, self.describe(p)))
                .collect(),
            fault: r.as_ref().err().map(|f| f.to_string()),
        };
        self.syscall_trace.push(record);
        r
    }

    /// An argument's value for the trace: a number, a string in quotes, a list, a cluster.
    fn describe(&self, p: Place) -> String {
        let Ok(t) = self.ds.type_of(p.id) else {
            return "?".into();
        };
        match t {
            TypeCode::Float => self.ds.get_f32(p).map_or("?".into(), |v| v.to_string()),
            TypeCode::SByte | TypeCode::SWord | TypeCode::SLong => self
                .ds
                .get(p)
                .map_or("?".into(), |v| (v as i32).to_string()),
            TypeCode::UByte | TypeCode::UWord | TypeCode::ULong => {
                self.ds.get(p).map_or("?".into(), |v| v.to_string())
            }
            TypeCode::Array => {
                let elem = self.ds.type_of(p.id + 1).ok();
                let n = self.ds.count(p).unwrap_or(0);
                if elem == Some(TypeCode::UByte) {
                    let b = self.ds.array_bytes(p).unwrap_or(&[]);
                    let text = b.split(|&c| c == 0).next().unwrap_or(&[]);
                    if text.iter().all(|c| (0x20..0x7F).contains(c)) && b.last() == Some(&0) {
                        return format!("{:?}", String::from_utf8_lossy(text));
                    }
                }
                let shown: Vec<String> = (0..u32::from(n.min(8)))
                    .map(|i| self.ds.elem(p, i).map_or("?".into(), |e| self.describe(e)))
                    .collect();
                let more = if n > 8 { ", ..." } else { "" };
                format!("[{}{more}]", shown.join(", "))
            }
            TypeCode::Cluster => {
                let mut out = Vec::new();
                let mut m = p.id + 1;
                for _ in 0..self.ds.cluster_count(p.id) {
                    out.push(self.describe(Place { id: m, ..p }));
                    m = self.ds.next_id(m);
                }
                format!("{{{}}}", out.join(", "))
            }
            TypeCode::Mutex | TypeCode::Void => "-".into(),
        }
    }

    fn dispatch(&mut self, id: u16, cluster: u16) -> Result<(), Fault> {
        let args = self.syscall_args(cluster)?;
        let name = SYSCALL_NAMES.get(id as usize).copied().ok_or_else(|| {
            Fault::new(
                FaultKind::Instr,
                format!("syscall {id}: the firmware has 48 (0..=47)"),
            )
        })?;
        let need = |n: usize| -> Result<(), Fault> {
            if args.len() < n {
                Err(Fault::new(
                    FaultKind::Arg,
                    format!(
                        "syscall {name} needs {n} arguments, its cluster has {}",
                        args.len()
                    ),
                ))
            } else {
                Ok(())
            }
        };
        match id {
            0 | 2 => {
                need(4)?;
                let file = self.ds.string(args[2])?;
                let r = if id == 0 {
                    self.io.file_open_read(&file)
                } else {
                    self.io.file_open_append(&file)
                };
                let (status, handle, len) = match r {
                    Ok((h, n)) => (fs::OK, h, n),
                    Err(s) => (s, self.failed_open_handle(s), 0),
                };
                if status == fs::OK {
                    self.file_table[usize::from(handle) % fs::MAX_HANDLES] = Some((id == 2, file));
                }
                self.ds.set(args[0], u32::from(loader_word(status)))?;
                self.ds.set(args[1], handle as u32)?;
                self.ds.set(args[3], len)?;
            }
            1 => {
                need(4)?;
                let file = self.ds.string(args[2])?;
                let size = self.ds.get(args[3])?;
                let (status, handle) = match self.io.file_open_write(&file, size) {
                    Ok(h) => (fs::OK, h),
                    Err(s) => (s, self.failed_open_handle(s)),
                };
                if status == fs::OK {
                    self.file_table[usize::from(handle) % fs::MAX_HANDLES] = Some((true, file));
                }
                self.ds.set(args[0], u32::from(loader_word(status)))?;
                self.ds.set(args[1], handle as u32)?;
            }
            3 => {
                need(4)?;
                let handle = self.ds.get(args[1])? as u8;
                let len = self.ds.get(args[3])?;
                let (status, bytes) = self.io.file_read(handle, len);
                let mut buf = bytes.clone();
                buf.push(0);
                self.ds.set_bytes(args[2], &buf)?;
                self.ds.set(args[3], bytes.len() as u32)?;
                self.ds.set(args[0], u32::from(loader_word(status)))?;
            }
            4 => {
                need(4)?;
                let handle = self.ds.get(args[1])? as u8;
                let data = self.ds.array_bytes(args[2])?;
                let len = (self.ds.get(args[3])? as usize).min(data.len());
                let data = data[..len].to_vec();
                let (status, written) = self.io.file_write(handle, &data);
                self.ds.set(args[3], written)?;
                self.ds.set(args[0], u32::from(loader_word(status)))?;
            }
            5 => {
                need(2)?;
                let handle = self.ds.get(args[1])? as u8;
                let status = self.io.file_close(handle);
                if let Some(slot) = self.file_table.get_mut(usize::from(handle)) {
                    *slot = None;
                }
                self.ds.set(args[0], u32::from(loader_word(status)))?;
            }
            6 => {
                // cCmdWrapFileResolveHandle: the first handle of the program's table opened on
                // the name (strcmp), and whether for writing ('w': OpenWrite, OpenAppend);
                // else HANDLEALREADYCLOSED and NOT_A_HANDLE, the write flag untouched.
                need(4)?;
                let file = self.ds.string(args[3])?;
                // A closed entry is all zeros: its name is "", which an empty name matches.
                let found = self
                    .file_table
                    .iter()
                    .enumerate()
                    .find_map(|(h, e)| match e {
                        Some((write, n)) if *n == file => Some((h, *write)),
                        None if file.is_empty() => Some((h, false)),
                        _ => None,
                    });
                match found {
                    Some((h, write)) => {
                        self.ds.set(args[2], u32::from(write))?;
                        self.ds.set(args[1], h as u32)?;
                        self.ds.set(args[0], 0)?;
                    }
                    None => {
                        self.ds.set(args[1], NOT_A_HANDLE)?;
                        self.ds.set(args[0], HANDLE_ALREADY_CLOSED)?;
                    }
                }
            }
            7 => {
                need(3)?;
                let old = self.ds.string(args[1])?;
                let new = self.ds.string(args[2])?;
                let status = self.io.file_rename(&old, &new);
                self.ds.set(args[0], u32::from(loader_word(status)))?;
            }
            8 => {
                need(2)?;
                let file = self.ds.string(args[1])?;
                let status = self.io.file_delete(&file);
                self.ds.set(args[0], u32::from(loader_word(status)))?;
            }
            9 => {
                // c_cmd.c cCmdWrapSoundPlayFile: name, loop flag (== TRUE), volume capped at
                // 4; it does not look for the file and always answers NO_ERR (the sound module
                // does, in its next frame: sound.rs). What was asked for is logged.
                need(4)?;
                let file = self.ds.string(args[1])?;
                let looped = self.ds.get(args[2])? as u8 == 1;
                let vol = (self.ds.get(args[3])? as u8).min(4);
                let tick = self.tick();
                self.io.sound().request_file(&file, looped, vol);
                self.io.play_file(tick, &file, looped, vol);
                self.ds.set(args[0], 0)?;
            }
            10 => {
                // c_cmd.c cCmdWrapSoundPlayTone: Freq, Duration, Volume (capped at 4), Mode
                // TONE (| LOOP when the flag is TRUE), SOUND_UPDATE; NO_ERR.
                need(5)?;
                let freq = self.ds.get(args[1])? as u16;
                let dur = self.ds.get(args[2])? as u16;
                let looped = self.ds.get(args[3])? as u8 == 1;
                let vol = self.ds.get(args[4])? as u8;
                let tick = self.tick();
                self.io.sound().request_tone(freq, dur, looped, vol);
                self.io.play_tone(tick, freq, dur, vol);
                self.ds.set(args[0], 0)?;
            }
            11 => {
                // cCmdWrapSoundGetState: the sound module's State and Flags.
                need(2)?;
                let map = self.io.sound().map;
                self.ds.set(args[0], u32::from(map[sound::offset::STATE]))?;
                self.ds.set(args[1], u32::from(map[sound::offset::FLAGS]))?;
            }
            12 => {
                // cCmdWrapSoundSetState: State = the state, returned; Flags |= the flags.
                need(3)?;
                let state = self.ds.get(args[1])? as u8;
                let flags = self.ds.get(args[2])? as u8;
                let map = &mut self.io.sound().map;
                map[sound::offset::STATE] = state;
                map[sound::offset::FLAGS] |= flags;
                self.ds.set(args[0], u32::from(state))?;
            }
            13 => {
                need(4)?;
                let (x, y) = self.point(args[1])?;
                let text = self.ds.string(args[2])?;
                let options = self.ds.get(args[3])?;
                self.io.draw_text(x, y, &text, options & 0x3 != 0);
                let bytes = self.ds.array_bytes(args[2])?.to_vec();
                let screen = self.io.display();
                screen.clear_if_needed(options);
                screen.text(x as u8, y as u8, &bytes);
                self.ds.set(args[0], 0)?;
            }
            14..=17 => {
                let n = if id == 14 { 3 } else { 4 };
                need(n)?;
                let options = self.ds.get(args[n - 1])?;
                if options & 0x3 != 0 {
                    self.io.clear_screen();
                }
                self.draw_shape(id, &args, options)?;
                self.ds.set(args[0], 0)?;
            }
            18 => {
                need(5)?;
                self.draw_graphic(&args)?;
            }
            19 => {
                need(2)?;
                // cCmdWrapSetScreenMode reads the first byte of its ULONG argument.
                let mode = self.ds.get(args[1])?;
                self.io.display().set_mode(mode);
                self.ds.set(args[0], 0)?;
            }
            20 => {
                need(5)?;
                let index = self.ds.get(args[1])?;
                if index < 4 {
                    let reset = self.ds.get(args[4])? != 0;
                    let (pressed, count) = self.io.button(index as u8, reset);
                    self.ds.set(args[2], pressed as u32)?;
                    self.ds.set(args[3], count as u32)?;
                    self.ds.set(args[0], 0)?;
                } else {
                    self.ds.set(args[0], ERR_INVALID_PORT as u32)?;
                    self.ds.set(args[2], 0)?;
                    self.ds.set(args[3], 0)?;
                }
            }
            // CommHSWrite/Read/CheckStatus: 1.29's are the low-speed ones on the port given
            // ("currently copied from LS", c_cmd.c cCmdWrapCommHS*).
            21 | 37 => {
                need(4)?;
                let port = self.ds.get(args[1])? as usize;
                let tx = self.ds.array_bytes(args[2])?.to_vec();
                let rx_len = self.ds.get(args[3])? as u8;
                let r = if port < super::io::INPUT_PORTS {
                    self.io.ls_write(port, &tx, rx_len)
                } else {
                    ERR_INVALID_PORT
                };
                self.ds.set(args[0], r as u8 as u32)?;
            }
            22 | 38 => {
                need(4)?;
                let port = self.ds.get(args[1])? as usize;
                let len = self.ds.get(args[3])? as u8;
                // As cCmdWrapCommLSRead: the buffer holds min(BufferLen, bytes ready) bytes,
                // and is emptied on an error or when nothing is ready.
                let (r, data) = if port < super::io::INPUT_PORTS {
                    self.io.ls_read(port, len)
                } else {
                    (ERR_INVALID_PORT, Vec::new())
                };
                self.ds.set_bytes(args[2], &data)?;
                self.ds.set(args[0], r as u8 as u32)?;
            }
            23 | 39 => {
                need(3)?;
                let port = self.ds.get(args[1])? as usize;
                let (r, ready) = if port < super::io::INPUT_PORTS {
                    self.io.ls_check_status(port)
                } else {
                    (ERR_INVALID_PORT, 0)
                };
                self.ds.set(args[0], r as u8 as u32)?;
                self.ds.set(args[2], u32::from(ready))?;
            }
            24 => {
                need(1)?;
                let r = self.random_i16();
                self.ds.set(args[0], r as u16 as u32)?;
            }
            25 => {
                need(1)?;
                let t = self.start_tick_ms;
                self.ds.set(args[0], t)?;
            }
            26 => {
                // cCmdWrapMessageWrite: the message is the whole array (its NUL too), stored
                // in the pool (`mailbox`); ERR_MEM is fatal.
                need(3)?;
                let q = self.ds.get(args[1])? as u8;
                let msg = self.ds.array_bytes(args[2])?.to_vec();
                let status = self.message_write(usize::from(q), &msg)?;
                self.ds.set(args[0], status as u8 as u32)?;
            }
            27 => {
                // cCmdWrapMessageRead: cCmdMessageGetSize; a message of at least one byte is
                // read into the destination, sized first (before the message's dope vector
                // is freed); otherwise the destination is one NUL and the status stays
                // (NO_ERR for a 0-byte message, which is left in place). No slave is
                // connected, so an empty mailbox asks none.
                need(4)?;
                let q = usize::from(self.ds.get(args[1])? as u8);
                let remove = self.ds.get(args[2])? as u8 != 0;
                let size = match self.messages.get(q) {
                    None => Err(ERR_INVALID_QUEUE),
                    Some(mb) => mb.size(&self.ds).ok_or(STAT_MSG_EMPTY_MAILBOX),
                };
                let status = match size {
                    Ok(n) if n > 0 => {
                        let dst = self.ds.dv_index(args[3])?;
                        self.ds.resize_dv(dst, Some(args[3].id + 1), n)?;
                        let vm = &mut *self.vm;
                        let msg = vm.messages[q].read(&mut vm.ds, remove)?;
                        self.ds.set_bytes(args[3], &msg.unwrap_or_default())?;
                        0
                    }
                    other => {
                        self.ds.set_bytes(args[3], &[0])?;
                        other.err().unwrap_or(0)
                    }
                };
                self.ds.set(args[0], status as u8 as u32)?;
            }
            28 => {
                // cCmdWrapCommBTCheckStatus → cCmdBTCheckStatus: a connection past the table
                // is ERR_INVALID_PORT; CommStat INPROGRESS is STAT_COMM_PENDING; a connection
                // with no name (none is made) ERR_COMM_CHAN_NOT_READY.
                need(2)?;
                let conn = self.ds.get(args[1])? as u8;
                let status = self.bt_check_status(conn);
                self.ds.set(args[0], status as u8 as u32)?;
            }
            29 => {
                // cCmdWrapCommBTWrite: c_comm.c cCommReq SENDDATA sets CommStat INPROGRESS
                // before it finds the connection unnamed (it changes only its own return
                // value), so the call answers STAT_COMM_PENDING, and CommStat stays so.
                need(3)?;
                self.comm.in_progress = true;
                self.ds.set(args[0], STAT_COMM_PENDING as u8 as u32)?;
            }
            30 => {
                // cCmdWrapCommBTRead: "This syscall is not implemented; return fatal error."
                return Err(Fault::new(
                    FaultKind::Instr,
                    "syscall 30 (CommBTRead): firmware 1.29 ends the program with ERR_INSTR \
                     (c_cmd.c cCmdWrapCommBTRead is not implemented)"
                        .into(),
                ));
            }
            31 => {
                // cCmdWrapKeepAlive: Ui Flags |= UI_RESET_SLEEP_TIMER; SleepTimeout (min) in ms.
                need(1)?;
                let ui = self.io.iomaps().map_mut(iomap::module::UI);
                ui[UI_FLAGS] |= UI_RESET_SLEEP_TIMER;
                let minutes = u32::from(ui[iomap::ui::SLEEP_TIMEOUT]);
                self.ds.set(args[0], minutes * 60 * 1000)?;
            }
            32 => {
                need(5)?;
                self.syscall_iomap_read(&args)?;
            }
            33 => {
                need(4)?;
                self.syscall_iomap_write(&args)?;
            }
            34 => {
                need(7)?;
                self.color_sensor_read(&args)?;
            }
            35 => {
                // cCmdWrapCommBTOnOff: c_comm.c cCommReq BTON answers SUCCESS when Bluetooth
                // is on already, else INPROGRESS (UPD_RESET); BTOFF INPROGRESS (UPD_OFF). The
                // call returns the answer as an SBYTE.
                need(2)?;
                let on = self.ds.get(args[1])? as u8 != 0;
                let answer = if on && !self.comm.bt_off {
                    0
                } else {
                    INPROGRESS
                };
                self.comm.bt_off = !on;
                self.ds.set(args[0], u32::from(answer))?;
            }
            36 => {
                // cCmdWrapCommBTConnection: CONNECTBYNAME finds no device of that name
                // (cCommSearchBTDevTableForName: -1) and fails with BTCONNECTFAIL (0x9500),
                // which the SBYTE result truncates to 0; DISCONNECT answers INPROGRESS.
                need(4)?;
                let connect = self.ds.get(args[1])? as u8 != 0;
                let answer = if connect { 0x9500u16 as u8 } else { INPROGRESS };
                self.ds.set(args[0], u32::from(answer))?;
            }
            40 => {
                // cCmdWrapReadSemData: gUsageSemData (0) or gRequestSemData.
                need(2)?;
                let which = usize::from(self.ds.get(args[1])? as u8 != 0);
                let v = self.comm.sem[which];
                self.ds.set(args[0], u32::from(v))?;
            }
            41 => {
                // cCmdWrapWriteSemData: OR in the value, or (action != 0) clear its bits.
                need(4)?;
                let which = usize::from(self.ds.get(args[1])? as u8 != 0);
                let value = self.ds.get(args[2])? as u8;
                let clear = self.ds.get(args[3])? as u8 != 0;
                let cur = &mut self.comm.sem[which];
                *cur = if clear { *cur & !value } else { *cur | value };
                let v = *cur;
                self.ds.set(args[0], u32::from(v))?;
            }
            42 => {
                // cCmdComputeCalibratedValue: (raw - min) * 100 / (max - min) for a cached
                // name, else raw * 100 / 1023 and ERR_RC_ILLEGAL_VAL; clamped to 0..=100.
                need(3)?;
                let name = self.ds.string(args[1])?;
                let raw = i32::from(self.ds.get(args[2])? as u16 as i16);
                let (status, raw, range) = match self.comm.calib.iter().find(|c| c.0 == name) {
                    Some(&(_, min, max)) => {
                        (0, raw - i32::from(min), i32::from(max) - i32::from(min))
                    }
                    None => (ERR_RC_ILLEGAL_VAL, raw, 1023),
                };
                // A zero range divides by zero: the ARM's library division gives 0.
                let v = (raw * 100).checked_div(range).unwrap_or(0).clamp(0, 100);
                self.ds.set(args[2], v as u32)?;
                self.ds.set(args[0], status as u8 as u32)?;
            }
            43 => {
                // cCmdUpdateCalibrationCache: adds or updates the name's min and max; SUCCESS.
                need(4)?;
                let name = self.ds.string(args[1])?;
                let min = self.ds.get(args[2])? as u16 as i16;
                let max = self.ds.get(args[3])? as u16 as i16;
                match self.comm.calib.iter_mut().find(|c| c.0 == name) {
                    Some(c) => (c.1, c.2) = (min, max),
                    None => self.comm.calib.push((name, min, max)),
                }
                self.ds.set(args[0], 0)?;
            }
            44 => {
                // cCmdDatalogWrite: more than MAX_DATALOG_SIZE bytes (the string with its
                // NUL) is ERR_INVALID_SIZE; the message goes into the pool as a mailbox's
                // does (`mailbox`); once the queue's DATALOG_QUEUE_DEPTH slots are full
                // (nobody reads them here) each write drops the oldest: STAT_MSG_BUFFERWRAP.
                need(2)?;
                let msg = self.ds.array_bytes(args[1])?.to_vec();
                let status = if msg.len() > MAX_DATALOG_SIZE {
                    ERR_INVALID_SIZE
                } else if self.vm.datalog.write(&mut self.vm.ds, &msg)? {
                    STAT_MSG_BUFFERWRAP
                } else {
                    0
                };
                self.ds.set(args[0], status as u8 as u32)?;
            }
            45 => {
                // cCmdWrapDatalogGetTimes writes SyncTime into ArgV[1] and SyncTick into
                // ArgV[2] (not 0 and 1); both are 0 until a datalog sync sets them.
                for p in args.iter().skip(1).take(2) {
                    self.ds.set(*p, 0)?;
                }
            }
            46 => {
                // cCmdWrapSetSleepTimeout: Ui SleepTimeout = 0, 1 below a minute, else whole
                // minutes (truncated to the UBYTE); the status is not written.
                need(2)?;
                let ms = self.ds.get(args[1])?;
                let minutes = match ms {
                    0 => 0,
                    1..60_000 => 1,
                    _ => (ms / 60_000) as u8,
                };
                self.io.iomaps().map_mut(iomap::module::UI)[iomap::ui::SLEEP_TIMEOUT] = minutes;
            }
            47 => {
                need(3)?;
                self.list_files(&args)?;
            }
            _ => {
                // 13..=19 are the display's (above); every id of the table is handled.
                return Err(Fault::new(
                    FaultKind::Instr,
                    format!("syscall {id} ({name}) is not supported by nxtbal's VM"),
                ));
            }
        }
        Ok(())
    }

    /// The top-level members of a syscall's argument cluster.
    fn syscall_args(&self, cluster: u16) -> Result<Vec<Place>, Fault> {
        if self.ds.type_of(cluster)? != TypeCode::Cluster {
            return Err(Fault::new(
                FaultKind::Arg,
                format!("syscall argument {cluster} is not a cluster"),
            ));
        }
        let n = self.ds.cluster_count(cluster);
        if n > 16 {
            return Err(Fault::new(
                FaultKind::Instr,
                format!("syscall cluster has {n} members, more than the firmware's 16"),
            ));
        }
        let mut out = Vec::with_capacity(n as usize);
        let mut m = cluster + 1;
        for _ in 0..n {
            self.ds.type_of(m)?;
            out.push(Place::top(m));
            m = self.ds.next_id(m);
        }
        Ok(out)
    }

    /// DrawPoint, DrawLine, DrawCircle, DrawRect (ids 14–17, `c_cmd_drawing.inc`) on the
    /// screen, after its clear (`cCmdClearScreenIfNeeded`).
    fn draw_shape(&mut self, id: u16, args: &[Place], options: u32) -> Result<(), Fault> {
        let (x, y) = self.point(args[1])?;
        let (x, y) = (i32::from(x), i32::from(y));
        let second = match id {
            15 | 17 => {
                let (a, b) = self.point(args[2])?;
                (i32::from(a), i32::from(b))
            }
            16 => (i32::from(self.ds.get(args[2])? as u8), 0),
            _ => (0, 0),
        };
        let screen = self.io.display();
        screen.clear_if_needed(options);
        match id {
            14 => screen.set_pixel(x, y),
            15 => screen.line(x, y, second.0, second.1),
            16 => screen.circle(x, y, second.0 as u8),
            _ => screen.rect(x, y, second.0, second.1),
        }
        Ok(())
    }

    /// `c_cmd_drawing.inc` cCmdWrapDrawPicture (DrawGraphic): the clear, then the RIC file
    /// opened (a missing one answers the loader's error byte) and drawn by [`ric::draw`] at
    /// the location with the program's variables.
    fn draw_graphic(&mut self, args: &[Place]) -> Result<(), Fault> {
        let options = self.ds.get(args[4])?;
        if options & 0x3 != 0 {
            self.io.clear_screen();
        }
        self.io.display().clear_if_needed(options);
        let name = self.ds.string(args[2])?;
        let Some(file) = self.io.file_data(&name) else {
            let status = (loader_word(fs::FILE_NOT_FOUND) >> 8) as u8;
            return self.ds.set(args[0], u32::from(status));
        };
        let at = self.point(args[1])?;
        let vars: Vec<i32> = self
            .ds
            .array_bytes(args[3])?
            .chunks_exact(4)
            .map(|c| i32::from_le_bytes([c[0], c[1], c[2], c[3]]))
            .collect();
        let status = ric::draw(self.io.display(), &file, at, &vars);
        self.ds.set(args[0], u32::from(status as u8))
    }

    /// The handle a failed FileOpenRead, FileOpenWrite or FileOpenAppend gives back: `c_cmd.c`
    /// cCmdWrapFileOpenRead/Write/Append store the loader status's low byte. `d_loader.c`
    /// dLoaderFind takes the lowest free handle (dLoaderGetFreeHandle) before it searches, and
    /// dLoaderFindNext, dLoaderCreateFileHeader and dLoaderOpenAppend keep it in the low byte
    /// of their error (`c_loader.c` then closes it): so the lowest free handle, and 0 with
    /// NOMOREHANDLES, whose word has no handle in it.
    fn failed_open_handle(&self, status: fs::Status) -> u8 {
        if status == fs::NO_MORE_HANDLES {
            0
        } else {
            self.io.free_handle().unwrap_or(0)
        }
    }

    /// `c_cmd.c` cCmdBTCheckStatus on a brick with no connection.
    fn bt_check_status(&self, conn: u8) -> i8 {
        if u32::from(conn) >= BT_CONNECTIONS {
            ERR_INVALID_PORT
        } else if self.comm.in_progress {
            STAT_COMM_PENDING
        } else {
            ERR_COMM_CHAN_NOT_READY
        }
    }

    /// `c_cmd.c` cCmdWrapColorSensorRead: the three arrays sized to NO_OF_COLORS; a port whose
    /// type is not a colour one (COLORFULL..COLORNONE, 0x0D..=0x11) is ERR_COMM_CHAN_NOT_READY
    /// and the value and invalid flag are written back as they were; a colour port gives its
    /// scaled value (the detected colour) and InvalidData (no colour channels are modelled:
    /// their arrays read 0).
    fn color_sensor_read(&mut self, args: &[Place]) -> Result<(), Fault> {
        for &a in &args[3..6] {
            self.ds.resize(a, NO_OF_COLORS)?;
        }
        let port = self.ds.get(args[1])? as u8 as usize;
        let colour = port < super::io::INPUT_PORTS
            && matches!(self.io.input(port, super::io::in_field::TYPE), 0x0D..=0x11);
        if !colour {
            // The port is not checked against NO_OF_INPUTS: past it the firmware reads beyond
            // Inputs[], where no colour type is; the same answer.
            self.ds.set(args[0], ERR_COMM_CHAN_NOT_READY as u8 as u32)?;
            return Ok(());
        }
        let value = self.io.input(port, super::io::in_field::SCALED);
        let invalid = self.io.input(port, super::io::in_field::INVALID);
        // `*(ArgV[2]) = SensorValue` stores through a UBYTE pointer: the low byte only.
        let old = self.ds.get(args[2])?;
        self.ds.set(args[2], (old & !0xFF) | (value & 0xFF))?;
        self.ds.set(args[6], invalid)?;
        self.ds.set(args[0], 0)
    }

    /// `c_cmd.c` cCmdWrapListFiles: the names FINDFIRST/FINDNEXT give for the pattern, as an
    /// array of strings; NO_ERR (an empty list when nothing matches).
    fn list_files(&mut self, args: &[Place]) -> Result<(), Fault> {
        let pattern = self.ds.string(args[1])?;
        let names = self.io.list_files(&pattern);
        let n = names.len().min(usize::from(u16::MAX)) as u16;
        self.ds.resize(args[2], n)?;
        for (i, name) in names.iter().take(usize::from(n)).enumerate() {
            let e = self.ds.elem(args[2], i as u32)?;
            let mut b = name.as_bytes().to_vec();
            b.push(0);
            self.ds.set_bytes(e, &b)?;
        }
        self.ds.set(args[0], 0)
    }

    /// An IMG_PT cluster {X s16, Y s16}.
    fn point(&self, p: Place) -> Result<(i16, i16), Fault> {
        if self.ds.type_of(p.id)? != TypeCode::Cluster || self.ds.cluster_count(p.id) < 2 {
            return Err(Fault::new(
                FaultKind::Arg,
                "a drawing location must be a cluster {X, Y}".into(),
            ));
        }
        let x = Place::top(p.id + 1);
        let y = Place::top(self.ds.next_id(p.id + 1));
        self.ds.type_of(y.id)?;
        Ok((self.ds.get(x)? as i16, self.ds.get(y)? as i16))
    }
}
