//! System calls: `SYSCALL id, cluster`, the cluster's top-level members passed by position.
//! nxtbal implements those that balancing programs and the golden tests use; any other id of
//! the firmware's 48 ends the program with a fault that names it.

use super::dataspace::Place;
use super::fs::{self, loader_word};
use super::rxe::TypeCode;
use super::{Exec, Fault, FaultKind, Io, MAILBOXES, MESSAGES_PER_MAILBOX};

/// The firmware's system-call names, by id (LEGO 1.29, `SysCallFuncs`).
pub const SYSCALL_NAMES: [&str; 48] = [
    "FileOpenRead",
    "FileOpenWrite",
    "FileOpenAppend",
    "FileRead",
    "FileWrite",
    "FileClose",
    "FileResolveHandle",
    "FileRename",
    "FileDelete",
    "SoundPlayFile",
    "SoundPlayTone",
    "SoundGetState",
    "SoundSetState",
    "DrawText",
    "DrawPoint",
    "DrawLine",
    "DrawCircle",
    "DrawRect",
    "DrawGraphic",
    "SetScreenMode",
    "ReadButton",
    "CommLSWrite",
    "CommLSRead",
    "CommLSCheckStatus",
    "RandomNumber",
    "GetStartTick",
    "MessageWrite",
    "MessageRead",
    "CommBTCheckStatus",
    "CommBTWrite",
    "CommBTRead",
    "KeepAlive",
    "IOMapRead",
    "IOMapWrite",
    "ColorSensorRead",
    "CommBTOnOff",
    "CommBTConnection",
    "CommHSWrite",
    "CommHSRead",
    "CommHSCheckStatus",
    "ReadSemData",
    "WriteSemData",
    "ComputeCalibValue",
    "UpdateCalibCacheInfo",
    "DatalogWrite",
    "DatalogGetTimes",
    "SetSleepTimeout",
    "ListFiles",
];

const STAT_MSG_EMPTY_MAILBOX: i8 = 64;
const ERR_INVALID_QUEUE: i8 = -18;
const ERR_INVALID_SIZE: i8 = -19;
const ERR_INVALID_PORT: i8 = -16;
const ERR_INVALID_FIELD: i8 = -17;
const MAX_MESSAGE_SIZE: usize = 59;
/// `c_cmd.c` MAX_IOM_BUFFER_SIZE: the most bytes one IOMapRead/IOMapWrite moves.
const MAX_IOM_BUFFER_SIZE: usize = 64;
/// sizeof(IOMAPSOUND) (`c_sound.iom`): Freq, Duration, SampleRate (UWORDs), SoundFilename
/// (20 bytes), Flags, State, Mode, Volume (UBYTEs).
pub const SOUND_IOMAP_SIZE: usize = 30;
/// The offset of IOMAPSOUND's Volume.
pub const SOUND_VOLUME: usize = 29;

impl<I: Io> Exec<'_, I> {
    pub(super) fn syscall(&mut self, id: u16, cluster: u16) -> Result<(), Fault> {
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
                    Err(s) => (s, 0, 0),
                };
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
                    Err(s) => (s, 0),
                };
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
                self.ds.set(args[0], u32::from(loader_word(status)))?;
            }
            8 => {
                need(2)?;
                let file = self.ds.string(args[1])?;
                let status = self.io.file_delete(&file);
                self.ds.set(args[0], u32::from(loader_word(status)))?;
            }
            9 => {
                // c_cmd.c cCmdWrapSoundPlayFile: name, loop flag, volume capped at 4; it does
                // not look for the file and always answers NO_ERR. Nothing plays: it is logged.
                need(4)?;
                let file = self.ds.string(args[1])?;
                let looped = self.ds.get(args[2])? as u8 != 0;
                let vol = (self.ds.get(args[3])? as u8).min(4);
                let tick = self.tick();
                self.io.play_file(tick, &file, looped, vol);
                self.sound_map[SOUND_VOLUME] = vol;
                self.ds.set(args[0], 0)?;
            }
            10 => {
                need(5)?;
                let freq = self.ds.get(args[1])? as u16;
                let dur = self.ds.get(args[2])? as u16;
                let vol = self.ds.get(args[4])? as u8;
                let tick = self.tick();
                self.io.play_tone(tick, freq, dur, vol);
                self.ds.set(args[0], 0)?;
            }
            11 => {
                need(2)?;
                // Sound state: idle (tones are not timed in the headless world).
                self.ds.set(args[0], 0)?;
                self.ds.set(args[1], 0)?;
            }
            12 => {
                need(1)?;
                self.ds.set(args[0], 0)?;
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
                need(1)?;
                // DrawGraphic: the clear is the firmware's; the RIC file is not drawn.
                let options = match args.last() {
                    Some(&p) if args.len() >= 3 => self.ds.get(p)?,
                    _ => 0,
                };
                if options & 0x3 != 0 {
                    self.io.clear_screen();
                }
                self.io.display().clear_if_needed(options);
                self.ds.set(args[0], 0)?;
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
            21 => {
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
            22 => {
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
            23 => {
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
                need(3)?;
                let q = self.ds.get(args[1])? as usize;
                let msg = self.ds.array_bytes(args[2])?.to_vec();
                let status = if q >= MAILBOXES {
                    ERR_INVALID_QUEUE
                } else if msg.len() > MAX_MESSAGE_SIZE {
                    ERR_INVALID_SIZE
                } else {
                    let mb = &mut self.mailboxes[q];
                    if mb.len() == MESSAGES_PER_MAILBOX {
                        mb.pop_front();
                    }
                    mb.push_back(msg);
                    0
                };
                self.ds.set(args[0], status as u8 as u32)?;
            }
            27 => {
                need(4)?;
                let q = self.ds.get(args[1])? as usize;
                let remove = self.ds.get(args[2])? != 0;
                let status = if q >= MAILBOXES {
                    self.ds.set_bytes(args[3], &[0])?;
                    ERR_INVALID_QUEUE
                } else {
                    let msg = if remove {
                        self.mailboxes[q].pop_front()
                    } else {
                        self.mailboxes[q].front().cloned()
                    };
                    match msg {
                        Some(m) if !m.is_empty() => {
                            self.ds.set_bytes(args[3], &m)?;
                            0
                        }
                        _ => {
                            self.ds.set_bytes(args[3], &[0])?;
                            STAT_MSG_EMPTY_MAILBOX
                        }
                    }
                };
                self.ds.set(args[0], status as u8 as u32)?;
            }
            31 => {
                need(1)?;
                // KeepAlive answers the sleep timeout in ms; the headless brick never sleeps.
                self.ds.set(args[0], 0)?;
            }
            32 => {
                need(5)?;
                let module = self.ds.string(args[1])?;
                let offset = self.ds.get(args[2])?;
                let count = self.ds.get(args[3])?;
                // The UI module's BatteryVoltage (UWORD at offset 4) is what NXC's BatteryLevel
                // reads; nothing else of any module is modelled.
                if module.eq_ignore_ascii_case("Ui.mod") && offset == 4 && count == 2 {
                    let mv = self.io.battery_mv().to_le_bytes();
                    self.ds.set_bytes(args[4], &mv)?;
                    self.ds.set(args[0], 0)?;
                } else if module.eq_ignore_ascii_case("Sound.mod")
                    && (count as usize) <= MAX_IOM_BUFFER_SIZE
                    && offset as usize + count as usize <= SOUND_IOMAP_SIZE
                {
                    // The sound module's map as the program's writes left it (c_loader.c
                    // IOMAPREAD, the same bounds as IOMAPWRITE).
                    let (o, n) = (offset as usize, count as usize);
                    let bytes = self.sound_map[o..o + n].to_vec();
                    self.ds.set_bytes(args[4], &bytes)?;
                    self.ds.set(args[0], 0)?;
                } else {
                    self.ds.set_bytes(args[4], &[])?;
                    self.ds.set(args[0], ERR_INVALID_FIELD as u8 as u32)?;
                }
            }
            33 if self
                .ds
                .string(args[1])
                .is_ok_and(|m| m.eq_ignore_ascii_case("Sound.mod")) =>
            {
                // c_cmd.c cCmdWrapIOMapWrite into the sound module (NXC's SetSoundVolume and
                // the other SetSound* calls): c_loader.c IOMAPWRITE copies the bytes when
                // offset + count <= the IO map's size, else OUTOFBOUNDERY (modules.h 0x9100);
                // the result is LOADER_ERR_BYTE of it. More than MAX_IOM_BUFFER_SIZE bytes is
                // ERR_INVALID_SIZE. The IOMAPSOUND layout is c_sound.iom's.
                need(4)?;
                let offset = self.ds.get(args[2])? as usize;
                let bytes = self.ds.array_bytes(args[3])?.to_vec();
                let status = if bytes.len() > MAX_IOM_BUFFER_SIZE {
                    ERR_INVALID_SIZE as u8
                } else if offset + bytes.len() <= SOUND_IOMAP_SIZE {
                    self.sound_map[offset..offset + bytes.len()].copy_from_slice(&bytes);
                    0
                } else {
                    0x91 // OUTOFBOUNDERY's high byte
                };
                self.ds.set(args[0], u32::from(status))?;
            }
            _ => {
                return Err(Fault::new(
                    FaultKind::Instr,
                    format!("syscall {id} ({name}) is not supported by nxtbal's VM"),
                ))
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
