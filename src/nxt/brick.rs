//! The typed brick API: [`Brick`] sends [`Command`]s over any [`Transport`], reads and checks the
//! reply of every reply-wanted command before the next request, and adds file transfer helpers
//! (listing, upload, download) that never leave handles open or half-written files behind.
//!
//! The byte layouts live in [`crate::nxt::protocol`]; the links in [`crate::nxt::transport`].

use std::time::Duration;

use super::protocol::{
    self, opcode, BrickStatus, Command, DeviceInfo, FindResult, FirmwareVersion, InputValues,
    MessageReadReply, OpenReply, OutputSettings, OutputState, ProtocolError, ReadReply, SensorMode,
    SensorType, WriteReply, READ_REPLY_HEADER_LEN,
};
use super::transport::{Transport, TransportError};

/// The default time to wait for a reply, ms.
pub const DEFAULT_REPLY_TIMEOUT_MS: u64 = 1000;

/// The NXT's whole flash, bytes (256 KiB; user files get less). A size a brick reports above it
/// cannot be true, so nothing is allocated or transferred for it.
pub const NXT_FLASH_BYTES: usize = 256 * 1024;

/// More files than any NXT flash can list: a listing that goes on past this does not end.
pub const MAX_LISTED_FILES: usize = 1024;

/// Every transfer may take this long plus [`TRANSFER_S_PER_KIB`] per KiB, s.
pub const TRANSFER_BASE_S: f64 = 10.0;
/// A transfer's deadline grows by this much per KiB (a slow Bluetooth link moves ~2 KiB/s), s.
pub const TRANSFER_S_PER_KIB: f64 = 0.5;

/// The overall deadline for moving `total_bytes` (besides every reply's own timeout), with
/// `base` for any size.
pub fn transfer_deadline(base: Duration, total_bytes: usize) -> Duration {
    base + Duration::from_secs_f64(TRANSFER_S_PER_KIB * total_bytes as f64 / 1024.0)
}

/// `text` a brick sent (a device, file or program name, mailbox text, a CSV line), made safe to
/// print: control characters (escape, CR, BEL, C1 controls…), the invisible format characters
/// that reorder or hide text (bidirectional overrides and isolates, zero-width characters, the
/// byte-order mark) and the backslash are escaped as `\u{..}`/`\n`-style sequences; everything
/// else is kept. The one escaping function for whatever a brick sends, wherever it is printed
/// (text and errors; JSON is escaped by serde).
pub fn printable(text: &str) -> String {
    text.chars()
        .map(|c| {
            if c.is_control() || c == '\\' || is_invisible_format(c) {
                c.escape_default().to_string()
            } else {
                c.to_string()
            }
        })
        .collect()
}

/// Unicode format characters that change how the text around them shows (Trojan-source style).
fn is_invisible_format(c: char) -> bool {
    matches!(
        c,
        '\u{200B}'..='\u{200F}' | '\u{202A}'..='\u{202E}' | '\u{2060}'..='\u{2069}' | '\u{FEFF}'
    )
}

/// Short wait used to drain a late reply after a timeout, ms.
const DRAIN_TIMEOUT_MS: u64 = 20;

/// What went wrong talking to a brick.
#[derive(Debug, thiserror::Error)]
pub enum BrickError {
    /// The link failed (timeout, disconnect, I/O…).
    #[error(transparent)]
    Transport(#[from] TransportError),
    /// The brick's reply was wrong or reported an error status.
    #[error(transparent)]
    Protocol(#[from] ProtocolError),
    /// A name the brick reported cannot be used as a local file name.
    #[error("unsafe file name \"{}\" from the brick: {reason}", printable(.name))]
    UnsafeName {
        /// The name as reported.
        name: String,
        /// Why it is refused.
        reason: &'static str,
    },
    /// A file transfer moved fewer bytes than expected.
    #[error("transfer of \"{}\" stopped at {done_bytes} of {total_bytes} bytes: {reason}", printable(.name))]
    Transfer {
        /// The brick file name.
        name: String,
        /// Bytes moved before it stopped.
        done_bytes: usize,
        /// Bytes expected.
        total_bytes: usize,
        /// What went wrong.
        reason: &'static str,
    },
    /// An I2C read whose bytes were not ready after the allowed number of LS GET STATUS polls.
    #[error("I2C data on input port {port} not ready after {polls} polls")]
    I2cNotReady {
        /// The input port, 0..=3.
        port: u8,
        /// Polls made.
        polls: usize,
    },
    /// A transfer that did not finish within its overall deadline.
    #[error("transfer of \"{}\" stopped at {done_bytes} of {total_bytes} bytes: it did not finish within its deadline of {deadline_s:.0} s; the link is too slow or the brick stalls", printable(.name))]
    Deadline {
        /// The brick file name.
        name: String,
        /// Bytes moved before it stopped.
        done_bytes: usize,
        /// Bytes expected.
        total_bytes: usize,
        /// The deadline, s.
        deadline_s: f64,
    },
    /// A size the brick reported that no NXT can hold.
    #[error("the brick reports \"{}\" as {size_bytes} bytes, more than an NXT's {NXT_FLASH_BYTES}-byte flash can hold; it is misbehaving (nothing was transferred)", printable(.name))]
    ImpossibleSize {
        /// The brick file name.
        name: String,
        /// The size reported, bytes.
        size_bytes: u64,
    },
    /// A listing that went on past [`MAX_LISTED_FILES`] entries.
    #[error("the listing of {pattern:?} did not end after {files} files (an NXT holds far fewer); the brick is misbehaving")]
    EndlessListing {
        /// The pattern listed.
        pattern: String,
        /// Entries received before giving up.
        files: usize,
    },
    /// A file too big for the brick's flash (or the protocol's 32-bit size field).
    #[error("file {name:?} of {len_bytes} bytes is too big for the brick (an NXT's flash is {NXT_FLASH_BYTES} bytes)")]
    TooBig {
        /// The brick file name.
        name: String,
        /// Its length, bytes.
        len_bytes: usize,
    },
}

impl BrickError {
    /// The brick status if this is a [`ProtocolError::Status`], e.g. to test for
    /// [`BrickStatus::FileNotFound`].
    pub fn status(&self) -> Option<BrickStatus> {
        match self {
            BrickError::Protocol(ProtocolError::Status(s)) => Some(*s),
            _ => None,
        }
    }
}

/// One file of a listing.
#[derive(Debug, Clone, PartialEq, Eq)]
pub struct FileEntry {
    /// File name on the brick.
    pub name: String,
    /// Size, bytes.
    pub size_bytes: u32,
}

/// A brick behind one transport, with one method per protocol command.
pub struct Brick {
    transport: Box<dyn Transport>,
    reply_timeout: Duration,
    /// The part of every transfer's deadline that does not depend on its size.
    transfer_base: Duration,
    /// Set after a reply timed out: a late reply may still arrive and must not be taken as the
    /// answer to the next request.
    maybe_stale: bool,
    /// The outcome of the last motor stop (`workflows::stop_motors`): `Ok` when every port read
    /// power 0 afterwards, else why not; `None` before any.
    last_motor_stop: Option<Result<(), String>>,
}

impl std::fmt::Debug for Brick {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        f.debug_struct("Brick")
            .field("transport", &self.transport.describe())
            .field("reply_timeout", &self.reply_timeout)
            .finish()
    }
}

impl Brick {
    /// A brick on `transport`, with the default reply timeout of 1000 ms.
    pub fn new(transport: Box<dyn Transport>) -> Brick {
        Brick {
            transport,
            reply_timeout: Duration::from_millis(DEFAULT_REPLY_TIMEOUT_MS),
            transfer_base: Duration::from_secs_f64(TRANSFER_BASE_S),
            maybe_stale: false,
            last_motor_stop: None,
        }
    }

    /// The outcome of the last motor stop on this brick: `Some(Ok(()))` when every port it
    /// stopped read power 0 afterwards, `Some(Err(why))` when that could not be confirmed, `None`
    /// when nothing stopped the motors yet.
    pub fn last_motor_stop(&self) -> Option<&Result<(), String>> {
        self.last_motor_stop.as_ref()
    }

    /// Keeps the outcome of a motor stop (see [`Brick::last_motor_stop`]).
    pub fn record_motor_stop(&mut self, outcome: Result<(), String>) {
        self.last_motor_stop = Some(outcome);
    }

    /// Sets the size-independent part of every transfer's deadline (default
    /// [`TRANSFER_BASE_S`]); a transfer also gets [`TRANSFER_S_PER_KIB`] per KiB.
    pub fn set_transfer_base_deadline(&mut self, base: Duration) {
        self.transfer_base = base;
    }

    /// The same brick with another reply timeout.
    pub fn with_reply_timeout(mut self, timeout: Duration) -> Brick {
        self.reply_timeout = timeout;
        self
    }

    /// Sets the time to wait for each reply.
    pub fn set_reply_timeout(&mut self, timeout: Duration) {
        self.reply_timeout = timeout;
    }

    /// The time waited for each reply.
    pub fn reply_timeout(&self) -> Duration {
        self.reply_timeout
    }

    /// The transport's description, e.g. `usb:00165301E2CB`.
    pub fn describe(&self) -> String {
        self.transport.describe()
    }

    /// The largest telegram the transport carries, bytes.
    pub fn max_telegram_len(&self) -> usize {
        self.transport.max_telegram_len()
    }

    /// Gives the transport back.
    pub fn into_transport(self) -> Box<dyn Transport> {
        self.transport
    }

    /// Sends `command` wanting a reply, waits for it and checks it (type, opcode echo, status,
    /// length). Returns the whole reply telegram.
    pub fn request(&mut self, command: &Command) -> Result<Vec<u8>, BrickError> {
        let reply = self.exchange(command)?;
        self.check(command, reply)
    }

    /// Checks `reply` to `command` as [`Brick::request`] does.
    fn check(&mut self, command: &Command, reply: Vec<u8>) -> Result<Vec<u8>, BrickError> {
        if let Err(e) = protocol::check_reply(command.opcode(), &reply) {
            if matches!(
                e,
                ProtocolError::WrongOpcode { .. } | ProtocolError::Malformed { .. }
            ) {
                // Probably a stale reply (alone, or glued to ours by TCP); ours may still come.
                self.maybe_stale = true;
            }
            return Err(e.into());
        }
        Ok(reply)
    }

    /// Sends `command` wanting a reply and returns the reply unchecked.
    fn exchange(&mut self, command: &Command) -> Result<Vec<u8>, BrickError> {
        let telegram = command.encode(true)?;
        if self.maybe_stale {
            // A reply that missed its timeout may still be queued; drop it so replies stay in
            // step with requests. Nothing arriving is the normal case.
            let _ = self.transport.recv(Duration::from_millis(DRAIN_TIMEOUT_MS));
            self.maybe_stale = false;
        }
        self.transport.send(&telegram)?;
        let reply = match self.transport.recv(self.reply_timeout) {
            Ok(r) => r,
            Err(e) => {
                if matches!(e, TransportError::Timeout { .. }) {
                    self.maybe_stale = true;
                }
                return Err(e.into());
            }
        };
        Ok(reply)
    }

    /// Sends `command` with the no-reply type byte (0x80/0x81); nothing is read back.
    pub fn send_no_reply(&mut self, command: &Command) -> Result<(), BrickError> {
        let telegram = command.encode(false)?;
        self.transport.send(&telegram)?;
        Ok(())
    }

    fn simple(&mut self, command: Command) -> Result<(), BrickError> {
        self.request(&command).map(|_| ())
    }

    // --- direct commands ------------------------------------------------------------------------

    /// START PROGRAM: runs program file `name` (e.g. `balance.rxe`).
    pub fn start_program(&mut self, name: &str) -> Result<(), BrickError> {
        self.simple(Command::StartProgram { name: name.into() })
    }

    /// STOP PROGRAM; fails with status 0xEC when no program runs.
    pub fn stop_program(&mut self) -> Result<(), BrickError> {
        self.simple(Command::StopProgram)
    }

    /// PLAY SOUND FILE.
    pub fn play_sound_file(&mut self, name: &str, looping: bool) -> Result<(), BrickError> {
        self.simple(Command::PlaySoundFile {
            looping,
            name: name.into(),
        })
    }

    /// PLAY SOUND FILE without a reply.
    pub fn play_sound_file_no_reply(
        &mut self,
        name: &str,
        looping: bool,
    ) -> Result<(), BrickError> {
        self.send_no_reply(&Command::PlaySoundFile {
            looping,
            name: name.into(),
        })
    }

    /// PLAY TONE of `frequency_hz` for `duration_ms`.
    pub fn play_tone(&mut self, frequency_hz: u16, duration_ms: u16) -> Result<(), BrickError> {
        self.simple(Command::PlayTone {
            frequency_hz,
            duration_ms,
        })
    }

    /// PLAY TONE without a reply.
    pub fn play_tone_no_reply(
        &mut self,
        frequency_hz: u16,
        duration_ms: u16,
    ) -> Result<(), BrickError> {
        self.send_no_reply(&Command::PlayTone {
            frequency_hz,
            duration_ms,
        })
    }

    /// STOP SOUND PLAYBACK.
    pub fn stop_sound_playback(&mut self) -> Result<(), BrickError> {
        self.simple(Command::StopSoundPlayback)
    }

    /// SET OUTPUT STATE.
    pub fn set_output_state(&mut self, settings: &OutputSettings) -> Result<(), BrickError> {
        self.simple(Command::SetOutputState(*settings))
    }

    /// SET OUTPUT STATE without a reply (for fast control loops).
    pub fn set_output_state_no_reply(
        &mut self,
        settings: &OutputSettings,
    ) -> Result<(), BrickError> {
        self.send_no_reply(&Command::SetOutputState(*settings))
    }

    /// GET OUTPUT STATE of output `port` (0..=2).
    pub fn get_output_state(&mut self, port: u8) -> Result<OutputState, BrickError> {
        let r = self.request(&Command::GetOutputState { port })?;
        Ok(OutputState::decode_reply(&r)?)
    }

    /// SET INPUT MODE of input `port` (0..=3), slope 0.
    pub fn set_input_mode(
        &mut self,
        port: u8,
        sensor_type: SensorType,
        sensor_mode: SensorMode,
    ) -> Result<(), BrickError> {
        self.simple(Command::SetInputMode {
            port,
            sensor_type,
            sensor_mode,
            slope: 0,
        })
    }

    /// SET INPUT MODE without a reply.
    pub fn set_input_mode_no_reply(
        &mut self,
        port: u8,
        sensor_type: SensorType,
        sensor_mode: SensorMode,
    ) -> Result<(), BrickError> {
        self.send_no_reply(&Command::SetInputMode {
            port,
            sensor_type,
            sensor_mode,
            slope: 0,
        })
    }

    /// GET INPUT VALUES of input `port` (0..=3).
    pub fn get_input_values(&mut self, port: u8) -> Result<InputValues, BrickError> {
        let r = self.request(&Command::GetInputValues { port })?;
        Ok(InputValues::decode_reply(&r)?)
    }

    /// RESET INPUT SCALED VALUE of input `port`.
    pub fn reset_input_scaled_value(&mut self, port: u8) -> Result<(), BrickError> {
        self.simple(Command::ResetInputScaledValue { port })
    }

    /// RESET MOTOR POSITION of output `port`: `relative` resets the block count, otherwise the
    /// rotation (program) count.
    pub fn reset_motor_position(&mut self, port: u8, relative: bool) -> Result<(), BrickError> {
        self.simple(Command::ResetMotorPosition { port, relative })
    }

    /// GET BATTERY LEVEL, millivolts.
    pub fn get_battery_level_mv(&mut self) -> Result<u16, BrickError> {
        let r = self.request(&Command::GetBatteryLevel)?;
        Ok(protocol::decode_battery_mv(&r)?)
    }

    /// The battery voltage, volts (GET BATTERY LEVEL converted).
    pub fn read_battery_v(&mut self) -> Result<f64, BrickError> {
        Ok(f64::from(self.get_battery_level_mv()?) / 1000.0)
    }

    /// KEEP ALIVE; returns the brick's sleep timeout, ms.
    pub fn keep_alive(&mut self) -> Result<u32, BrickError> {
        let r = self.request(&Command::KeepAlive)?;
        Ok(protocol::decode_keep_alive_ms(&r)?)
    }

    /// LS WRITE: starts an I2C transaction sending `tx` (1..=16 bytes, address first) and
    /// reading `rx_len` (0..=16) bytes back.
    pub fn ls_write(&mut self, port: u8, tx: &[u8], rx_len: u8) -> Result<(), BrickError> {
        self.simple(Command::LsWrite {
            port,
            tx: tx.to_vec(),
            rx_len,
        })
    }

    /// LS GET STATUS: bytes ready. Status 0x20 (pending) comes back as an error; retry.
    pub fn ls_get_status(&mut self, port: u8) -> Result<u8, BrickError> {
        let r = self.request(&Command::LsGetStatus { port })?;
        Ok(protocol::decode_ls_status(&r)?)
    }

    /// LS READ: the bytes the last transaction read.
    pub fn ls_read(&mut self, port: u8) -> Result<Vec<u8>, BrickError> {
        let r = self.request(&Command::LsRead { port })?;
        Ok(protocol::decode_ls_read(&r)?)
    }

    /// Reads `rx_len` (1..=16) bytes from `register` of the I2C device at 8-bit `address` (e.g.
    /// 0x02 for HiTechnic sensors) on input `port`: LS WRITE `[address, register]`, then LS GET
    /// STATUS until the bytes are ready (up to `max_polls` polls 1 ms apart while the brick says 0x20
    /// "pending" or fewer bytes are ready), then LS READ. The port must already be set to a
    /// LOWSPEED type.
    pub fn i2c_read(
        &mut self,
        port: u8,
        address: u8,
        register: u8,
        rx_len: u8,
        max_polls: usize,
    ) -> Result<Vec<u8>, BrickError> {
        self.ls_write(port, &[address, register], rx_len)?;
        let mut polls = 0;
        loop {
            polls += 1;
            match self.ls_get_status(port) {
                Ok(ready) if ready >= rx_len => break,
                Ok(_) => {}
                Err(e) if e.status() == Some(BrickStatus::Pending) => {}
                Err(e) => return Err(e),
            }
            if polls >= max_polls {
                return Err(BrickError::I2cNotReady { port, polls });
            }
            // The NXT's I2C bus moves about a byte a millisecond: give it that between polls.
            std::thread::sleep(Duration::from_millis(1));
        }
        let data = self.ls_read(port)?;
        if data.len() < usize::from(rx_len) {
            return Err(BrickError::Transfer {
                name: format!("i2c port {port} register 0x{register:02X}"),
                done_bytes: data.len(),
                total_bytes: usize::from(rx_len),
                reason: "LS READ returned fewer bytes than asked",
            });
        }
        Ok(data)
    }

    /// Writes `values` to `register` of the I2C device at `address` on input `port` (LS WRITE
    /// `[address, register, values…]`, nothing read back; at most 14 values).
    pub fn i2c_write(
        &mut self,
        port: u8,
        address: u8,
        register: u8,
        values: &[u8],
    ) -> Result<(), BrickError> {
        let mut tx = vec![address, register];
        tx.extend_from_slice(values);
        self.ls_write(port, &tx, 0)
    }

    /// MESSAGE WRITE of `message` (≤ 58 bytes, the NUL is added) to mailbox `inbox` (0..=19).
    pub fn message_write(&mut self, inbox: u8, message: &[u8]) -> Result<(), BrickError> {
        self.simple(Command::MessageWrite {
            inbox,
            message: message.to_vec(),
        })
    }

    /// MESSAGE READ from mailbox `remote_inbox`; status 0x40 means the mailbox is empty.
    pub fn message_read(
        &mut self,
        remote_inbox: u8,
        local_inbox: u8,
        remove: bool,
    ) -> Result<MessageReadReply, BrickError> {
        let r = self.request(&Command::MessageRead {
            remote_inbox,
            local_inbox,
            remove,
        })?;
        Ok(MessageReadReply::decode_reply(&r)?)
    }

    /// GET CURRENT PROGRAM NAME; `None` when no program runs (status 0xEC).
    pub fn current_program_name(&mut self) -> Result<Option<String>, BrickError> {
        match self.request(&Command::GetCurrentProgramName) {
            Ok(r) => Ok(Some(protocol::decode_program_name(&r)?)),
            Err(e) if e.status() == Some(BrickStatus::NoActiveProgram) => Ok(None),
            Err(e) => Err(e),
        }
    }

    // --- system commands ------------------------------------------------------------------------

    /// GET FIRMWARE VERSION.
    pub fn firmware_version(&mut self) -> Result<FirmwareVersion, BrickError> {
        let r = self.request(&Command::GetFirmwareVersion)?;
        Ok(FirmwareVersion::decode_reply(&r)?)
    }

    /// GET DEVICE INFO.
    pub fn device_info(&mut self) -> Result<DeviceInfo, BrickError> {
        let r = self.request(&Command::GetDeviceInfo)?;
        Ok(DeviceInfo::decode_reply(&r)?)
    }

    /// GET BT ADDRESS.
    pub fn bluetooth_address(&mut self) -> Result<[u8; 6], BrickError> {
        let r = self.request(&Command::GetBtAddress)?;
        Ok(protocol::decode_bt_address(&r)?)
    }

    /// SET BRICK NAME (≤ 15 ASCII characters).
    pub fn set_brick_name(&mut self, name: &str) -> Result<(), BrickError> {
        self.simple(Command::SetBrickName { name: name.into() })
    }

    /// DELETE file `name`; status 0x87 when it does not exist.
    pub fn delete(&mut self, name: &str) -> Result<(), BrickError> {
        let r = self.request(&Command::Delete { name: name.into() })?;
        protocol::decode_delete(&r)?;
        Ok(())
    }

    /// DELETE USER FLASH: erases every file. Slow; raise the reply timeout first.
    pub fn delete_user_flash(&mut self) -> Result<(), BrickError> {
        self.simple(Command::DeleteUserFlash)
    }

    /// OPEN READ: handle and file size. A reply cut short after its handle byte (`02 80 00 h`,
    /// fewer than 8 bytes) is an error, but the brick did open `h`: it is closed before the
    /// error returns, so the file is not left busy (a later DELETE would fail).
    pub fn open_read(&mut self, name: &str) -> Result<OpenReply, BrickError> {
        let command = Command::OpenRead { name: name.into() };
        let raw = self.exchange(&command)?;
        let carried = match raw.as_slice() {
            [0x02, op, 0x00, handle, ..] if *op == opcode::OPEN_READ => Some(*handle),
            _ => None,
        };
        let r = match self.check(&command, raw) {
            Ok(r) => r,
            Err(e) => {
                if let (Some(handle), BrickError::Protocol(ProtocolError::Malformed { .. })) =
                    (carried, &e)
                {
                    let _ = self.close(handle);
                }
                return Err(e);
            }
        };
        Ok(OpenReply::decode_reply(opcode::OPEN_READ, &r)?)
    }

    /// OPEN WRITE of a new file of exactly `size_bytes`; returns the handle.
    pub fn open_write(&mut self, name: &str, size_bytes: u32) -> Result<u8, BrickError> {
        let r = self.request(&Command::OpenWrite {
            name: name.into(),
            size_bytes,
        })?;
        Ok(protocol::decode_handle(opcode::OPEN_WRITE, &r)?)
    }

    /// OPEN WRITE LINEAR (contiguous file); returns the handle.
    pub fn open_write_linear(&mut self, name: &str, size_bytes: u32) -> Result<u8, BrickError> {
        let r = self.request(&Command::OpenWriteLinear {
            name: name.into(),
            size_bytes,
        })?;
        Ok(protocol::decode_handle(opcode::OPEN_WRITE_LINEAR, &r)?)
    }

    /// OPEN WRITE DATA (data file of at most `size_bytes`); returns the handle.
    pub fn open_write_data(&mut self, name: &str, size_bytes: u32) -> Result<u8, BrickError> {
        let r = self.request(&Command::OpenWriteData {
            name: name.into(),
            size_bytes,
        })?;
        Ok(protocol::decode_handle(opcode::OPEN_WRITE_DATA, &r)?)
    }

    /// OPEN APPEND DATA: handle and space still available.
    pub fn open_append_data(&mut self, name: &str) -> Result<OpenReply, BrickError> {
        let r = self.request(&Command::OpenAppendData { name: name.into() })?;
        Ok(OpenReply::decode_reply(opcode::OPEN_APPEND_DATA, &r)?)
    }

    /// READ up to `count` bytes; the reply's data holds what was actually read.
    pub fn read(&mut self, handle: u8, count: u16) -> Result<ReadReply, BrickError> {
        let r = self.request(&Command::Read { handle, count })?;
        Ok(ReadReply::decode_reply(&r)?)
    }

    /// WRITE `data` (≤ max telegram length − 3 bytes); returns the bytes written.
    pub fn write(&mut self, handle: u8, data: &[u8]) -> Result<u16, BrickError> {
        let r = self.request(&Command::Write {
            handle,
            data: data.to_vec(),
        })?;
        Ok(WriteReply::decode_reply(&r)?.written_bytes)
    }

    /// WRITE without a reply.
    pub fn write_no_reply(&mut self, handle: u8, data: &[u8]) -> Result<(), BrickError> {
        self.send_no_reply(&Command::Write {
            handle,
            data: data.to_vec(),
        })
    }

    /// CLOSE a file or search handle.
    pub fn close(&mut self, handle: u8) -> Result<(), BrickError> {
        let r = self.request(&Command::Close { handle })?;
        protocol::decode_handle(opcode::CLOSE, &r)?;
        Ok(())
    }

    /// FIND FIRST file matching `pattern`; status 0x87 when none matches (no handle is left open
    /// then).
    pub fn find_first(&mut self, pattern: &str) -> Result<FindResult, BrickError> {
        let r = self.request(&Command::FindFirst {
            pattern: pattern.into(),
        })?;
        Ok(FindResult::decode_reply(opcode::FIND_FIRST, &r)?)
    }

    /// FIND NEXT; status 0x87 when no more files match (the handle must still be closed).
    pub fn find_next(&mut self, handle: u8) -> Result<FindResult, BrickError> {
        let r = self.request(&Command::FindNext { handle })?;
        Ok(FindResult::decode_reply(opcode::FIND_NEXT, &r)?)
    }

    // --- file helpers ---------------------------------------------------------------------------

    /// Every file matching `pattern` (e.g. `*.*`, `*.rxe`). The search handle is always closed,
    /// also when FIND NEXT ends with 0x87 and when something fails.
    pub fn list_files(&mut self, pattern: &str) -> Result<Vec<FileEntry>, BrickError> {
        let first = match self.find_first(pattern) {
            Ok(f) => f,
            // The firmware frees the handle itself when FIND FIRST fails.
            Err(e) if e.status() == Some(BrickStatus::FileNotFound) => return Ok(Vec::new()),
            Err(e) => return Err(e),
        };
        let handle = first.handle;
        let mut files = vec![FileEntry {
            name: first.name,
            size_bytes: first.size_bytes,
        }];
        // The flash holds far fewer files than this; a brick that goes on is misbehaving.
        let outcome = loop {
            if files.len() >= MAX_LISTED_FILES {
                break Err(BrickError::EndlessListing {
                    pattern: pattern.to_string(),
                    files: files.len(),
                });
            }
            match self.find_next(handle) {
                Ok(f) => files.push(FileEntry {
                    name: f.name,
                    size_bytes: f.size_bytes,
                }),
                Err(e) if e.status() == Some(BrickStatus::FileNotFound) => break Ok(()),
                Err(e) => break Err(e),
            }
        };
        match outcome {
            Ok(()) => {
                self.close(handle)?;
                Ok(files)
            }
            Err(e) => {
                let _ = self.close(handle);
                Err(e)
            }
        }
    }

    /// Writes `bytes` to brick file `name`: DELETE (0x87 "not found" ignored), OPEN WRITE, WRITE
    /// chunks of max telegram length − 3 bytes (61 on USB), CLOSE. `progress(done_bytes,
    /// total_bytes)` is called after each chunk. When something fails after the open, the file is
    /// closed and deleted so nothing half-written stays on the brick.
    pub fn upload(
        &mut self,
        name: &str,
        bytes: &[u8],
        progress: &mut dyn FnMut(usize, usize),
    ) -> Result<(), BrickError> {
        let total = bytes.len();
        let too_big = || BrickError::TooBig {
            name: name.into(),
            len_bytes: total,
        };
        if total > NXT_FLASH_BYTES {
            return Err(too_big());
        }
        let size_bytes = u32::try_from(total).map_err(|_| too_big())?;
        let chunk = self.max_telegram_len().saturating_sub(3).max(1);
        match self.delete(name) {
            Ok(()) => {}
            Err(e) if e.status() == Some(BrickStatus::FileNotFound) => {}
            Err(e) => return Err(e),
        }
        let handle = self.open_write(name, size_bytes)?;
        progress(0, total);
        let result = self.write_all(handle, name, bytes, chunk, progress);
        match result {
            Ok(()) => match self.close(handle) {
                Ok(()) => Ok(()),
                Err(e) => {
                    let _ = self.delete(name);
                    Err(e)
                }
            },
            Err(e) => {
                let _ = self.close(handle);
                let _ = self.delete(name);
                Err(e)
            }
        }
    }

    fn write_all(
        &mut self,
        handle: u8,
        name: &str,
        bytes: &[u8],
        chunk: usize,
        progress: &mut dyn FnMut(usize, usize),
    ) -> Result<(), BrickError> {
        let total = bytes.len();
        let mut done = 0;
        let deadline = Deadline::new(name, total, self.transfer_base);
        for piece in bytes.chunks(chunk) {
            deadline.check(done)?;
            let written = usize::from(self.write(handle, piece)?);
            if written != piece.len() {
                return Err(BrickError::Transfer {
                    name: name.into(),
                    done_bytes: done + written.min(piece.len()),
                    total_bytes: total,
                    reason: "the brick wrote fewer bytes than sent",
                });
            }
            done += piece.len();
            progress(done, total);
        }
        Ok(())
    }

    /// Reads brick file `name`: OPEN READ, READ chunks of at most max telegram length − 6 bytes
    /// (58 on USB), never past the size OPEN READ reported and counting the data each reply
    /// actually carries, then CLOSE (also on failure). `progress(done_bytes, total_bytes)` is
    /// called after each chunk.
    pub fn download(
        &mut self,
        name: &str,
        progress: &mut dyn FnMut(usize, usize),
    ) -> Result<Vec<u8>, BrickError> {
        let opened = self.open_read(name)?;
        let total = opened.size_bytes as usize;
        if total > NXT_FLASH_BYTES {
            let _ = self.close(opened.handle);
            return Err(BrickError::ImpossibleSize {
                name: name.into(),
                size_bytes: u64::from(opened.size_bytes),
            });
        }
        let chunk = self
            .max_telegram_len()
            .saturating_sub(READ_REPLY_HEADER_LEN)
            .clamp(1, usize::from(u16::MAX));
        progress(0, total);
        let result = self.read_all(opened.handle, name, total, chunk, progress);
        match result {
            Ok(data) => {
                self.close(opened.handle)?;
                Ok(data)
            }
            Err(e) => {
                let _ = self.close(opened.handle);
                Err(e)
            }
        }
    }

    fn read_all(
        &mut self,
        handle: u8,
        name: &str,
        total: usize,
        chunk: usize,
        progress: &mut dyn FnMut(usize, usize),
    ) -> Result<Vec<u8>, BrickError> {
        // The size comes from the brick: don't let a bad one reserve gigabytes up front.
        let mut data = Vec::with_capacity(total.min(NXT_FLASH_BYTES));
        let deadline = Deadline::new(name, total, self.transfer_base);
        while data.len() < total {
            deadline.check(data.len())?;
            let want = (total - data.len()).min(chunk);
            let reply = self.read(handle, want as u16)?;
            if reply.data.is_empty() {
                return Err(BrickError::Transfer {
                    name: name.into(),
                    done_bytes: data.len(),
                    total_bytes: total,
                    reason: "a READ reply carried no data",
                });
            }
            let take = reply.data.len().min(want);
            data.extend_from_slice(&reply.data[..take]);
            progress(data.len(), total);
        }
        Ok(data)
    }
}

/// A transfer's overall deadline.
struct Deadline<'a> {
    name: &'a str,
    total: usize,
    limit: Duration,
    start: std::time::Instant,
}

impl<'a> Deadline<'a> {
    fn new(name: &'a str, total: usize, base: Duration) -> Deadline<'a> {
        Deadline {
            name,
            total,
            limit: transfer_deadline(base, total),
            start: std::time::Instant::now(),
        }
    }

    fn check(&self, done: usize) -> Result<(), BrickError> {
        if self.start.elapsed() <= self.limit {
            return Ok(());
        }
        Err(BrickError::Deadline {
            name: self.name.into(),
            done_bytes: done,
            total_bytes: self.total,
            deadline_s: self.limit.as_secs_f64(),
        })
    }
}

/// Turns a file name the brick reports into a safe single local path component, so a download
/// can never write outside its destination folder. Refuses empty names, `.`/`..` and any name
/// containing `..`, path separators (`/`, `\`), drive or stream separators (`:`), NUL and other
/// control characters, wildcard characters and non-ASCII characters (brick names are ASCII).
pub fn safe_local_name(brick_name: &str) -> Result<String, BrickError> {
    let refuse = |reason| {
        Err(BrickError::UnsafeName {
            name: brick_name.into(),
            reason,
        })
    };
    if brick_name.is_empty() {
        return refuse("empty name");
    }
    if brick_name.contains("..") || brick_name == "." {
        return refuse("contains a relative path component");
    }
    for c in brick_name.chars() {
        match c {
            '/' | '\\' => return refuse("contains a path separator"),
            ':' => return refuse("contains a drive or stream separator"),
            '\0' => return refuse("contains a NUL byte"),
            c if c.is_ascii_control() => return refuse("contains a control character"),
            '*' | '?' | '"' | '<' | '>' | '|' => {
                return refuse("contains a wildcard or reserved character")
            }
            c if !c.is_ascii() => return refuse("contains a non-ASCII character"),
            _ => {}
        }
    }
    if brick_name.trim() != brick_name {
        return refuse("starts or ends with white space");
    }
    Ok(brick_name.to_string())
}

#[cfg(test)]
mod tests {
    use super::*;
    use protocol::reply_telegram;
    use std::collections::VecDeque;
    use std::sync::{Arc, Mutex};

    /// One scripted step: a request the brick must receive, or a reply (or link error) to hand
    /// back on the next `recv`.
    enum Step {
        Expect(Vec<u8>),
        Reply(Result<Vec<u8>, TransportError>),
    }

    /// A transport that checks every sent telegram against a script and answers with canned
    /// replies; it panics (failing the test) on any mismatch.
    struct ScriptedTransport {
        steps: Arc<Mutex<VecDeque<Step>>>,
        max_len: usize,
    }

    impl Transport for ScriptedTransport {
        fn send(&mut self, telegram: &[u8]) -> Result<(), TransportError> {
            if telegram.len() > self.max_len {
                return Err(TransportError::TooLong {
                    len: telegram.len(),
                    max: self.max_len,
                });
            }
            let mut steps = self.steps.lock().unwrap();
            match steps.pop_front() {
                Some(Step::Expect(want)) => {
                    assert_eq!(telegram, &want[..], "request mismatch");
                    Ok(())
                }
                Some(Step::Reply(_)) => panic!("sent {telegram:02X?} while a reply was due"),
                None => panic!("unexpected request {telegram:02X?}"),
            }
        }

        fn recv(&mut self, timeout: Duration) -> Result<Vec<u8>, TransportError> {
            let mut steps = self.steps.lock().unwrap();
            match steps.front() {
                Some(Step::Reply(_)) => match steps.pop_front() {
                    Some(Step::Reply(r)) => r,
                    _ => unreachable!(),
                },
                _ => Err(TransportError::Timeout {
                    after_ms: timeout.as_millis() as u64,
                }),
            }
        }

        fn max_telegram_len(&self) -> usize {
            self.max_len
        }

        fn describe(&self) -> String {
            "scripted".into()
        }
    }

    struct Script {
        steps: Arc<Mutex<VecDeque<Step>>>,
    }

    impl Script {
        fn new() -> Script {
            Script {
                steps: Arc::new(Mutex::new(VecDeque::new())),
            }
        }
        fn expect(&self, request: &[u8], reply: &[u8]) -> &Script {
            let mut s = self.steps.lock().unwrap();
            s.push_back(Step::Expect(request.to_vec()));
            s.push_back(Step::Reply(Ok(reply.to_vec())));
            self
        }
        fn expect_no_reply(&self, request: &[u8]) -> &Script {
            self.steps
                .lock()
                .unwrap()
                .push_back(Step::Expect(request.to_vec()));
            self
        }
        fn expect_err(&self, request: &[u8], err: TransportError) -> &Script {
            let mut s = self.steps.lock().unwrap();
            s.push_back(Step::Expect(request.to_vec()));
            s.push_back(Step::Reply(Err(err)));
            self
        }
        fn brick(&self, max_len: usize) -> Brick {
            Brick::new(Box::new(ScriptedTransport {
                steps: Arc::clone(&self.steps),
                max_len,
            }))
        }
        fn assert_done(&self) {
            let left = self.steps.lock().unwrap().len();
            assert_eq!(left, 0, "{left} scripted steps not used");
        }
    }

    fn name20(name: &str) -> Vec<u8> {
        let mut v = name.as_bytes().to_vec();
        v.resize(20, 0);
        v
    }

    fn req(prefix: &[u8], name: &str, suffix: &[u8]) -> Vec<u8> {
        let mut v = prefix.to_vec();
        v.extend(name20(name));
        v.extend_from_slice(suffix);
        v
    }

    fn find_reply(op: u8, handle: u8, name: &str, size: u32) -> Vec<u8> {
        let mut v = vec![0x02, op, 0x00, handle];
        v.extend(name20(name));
        v.extend_from_slice(&size.to_le_bytes());
        v
    }

    fn not_found(op: u8, total_len: usize) -> Vec<u8> {
        let mut v = vec![0x02, op, 0x87];
        v.resize(total_len, 0);
        v
    }

    #[test]
    fn listing_is_byte_exact_and_closes_the_handle() {
        let s = Script::new();
        s.expect(
            &req(&[0x01, 0x86], "*.*", &[]),
            &find_reply(0x86, 3, "balance.rxe", 1234),
        )
        .expect(&[0x01, 0x87, 3], &find_reply(0x87, 3, "gyro.log", 77))
        .expect(&[0x01, 0x87, 3], &not_found(0x87, 28))
        .expect(&[0x01, 0x84, 3], &[0x02, 0x84, 0x00, 3]);
        let mut brick = s.brick(64);
        let files = brick.list_files("*.*").unwrap();
        assert_eq!(
            files,
            vec![
                FileEntry {
                    name: "balance.rxe".into(),
                    size_bytes: 1234
                },
                FileEntry {
                    name: "gyro.log".into(),
                    size_bytes: 77
                },
            ]
        );
        s.assert_done();
    }

    #[test]
    fn empty_listing_needs_no_close() {
        let s = Script::new();
        s.expect(&req(&[0x01, 0x86], "*.rxe", &[]), &not_found(0x86, 28));
        let mut brick = s.brick(64);
        assert!(brick.list_files("*.rxe").unwrap().is_empty());
        s.assert_done();
    }

    #[test]
    fn listing_closes_the_handle_on_errors() {
        let s = Script::new();
        s.expect(
            &req(&[0x01, 0x86], "*.*", &[]),
            &find_reply(0x86, 5, "a.rxe", 1),
        )
        .expect(&[0x01, 0x87, 5], &[0x02, 0x87, 0x00, 5]) // short reply
        .expect(&[0x01, 0x84, 5], &[0x02, 0x84, 0x00, 5]);
        let mut brick = s.brick(64);
        let err = brick.list_files("*.*").unwrap_err();
        assert!(matches!(
            err,
            BrickError::Protocol(ProtocolError::Malformed {
                expected_len: 28,
                got_len: 4
            })
        ));
        s.assert_done();
    }

    #[test]
    fn upload_chunks_at_64_byte_telegrams() {
        let data: Vec<u8> = (0..150u8).collect();
        let s = Script::new();
        s.expect(&req(&[0x01, 0x85], "prog.rxe", &[]), &not_found(0x85, 23))
            .expect(
                &req(&[0x01, 0x81], "prog.rxe", &150u32.to_le_bytes()),
                &[0x02, 0x81, 0x00, 7],
            );
        for piece in data.chunks(61) {
            let mut w = vec![0x01, 0x83, 7];
            w.extend_from_slice(piece);
            assert!(w.len() <= 64);
            let n = piece.len() as u16;
            s.expect(&w, &[0x02, 0x83, 0x00, 7, n as u8, (n >> 8) as u8]);
        }
        s.expect(&[0x01, 0x84, 7], &[0x02, 0x84, 0x00, 7]);
        let mut brick = s.brick(64);
        let mut seen = Vec::new();
        brick
            .upload("prog.rxe", &data, &mut |d, t| seen.push((d, t)))
            .unwrap();
        assert_eq!(seen, vec![(0, 150), (61, 150), (122, 150), (150, 150)]);
        s.assert_done();
    }

    #[test]
    fn upload_uses_bigger_chunks_on_bluetooth() {
        let data = vec![0xAB; 200];
        let s = Script::new();
        let mut del = vec![0x02, 0x85, 0x00];
        del.extend(name20("d.dat"));
        s.expect(&req(&[0x01, 0x85], "d.dat", &[]), &del).expect(
            &req(&[0x01, 0x81], "d.dat", &200u32.to_le_bytes()),
            &[0x02, 0x81, 0x00, 1],
        );
        // The serial link's limit: 126-byte telegrams, so 123 data bytes a WRITE.
        let max = crate::nxt::serial::MAX_TELEGRAM_LEN;
        assert_eq!(max, 126);
        for piece in data.chunks(123) {
            let mut w = vec![0x01, 0x83, 1];
            w.extend_from_slice(piece);
            s.expect(&w, &[0x02, 0x83, 0x00, 1, piece.len() as u8, 0]);
        }
        s.expect(&[0x01, 0x84, 1], &[0x02, 0x84, 0x00, 1]);
        let mut brick = s.brick(max);
        brick.upload("d.dat", &data, &mut |_, _| {}).unwrap();
        s.assert_done();
    }

    #[test]
    fn failed_upload_closes_and_deletes() {
        let data = vec![1u8; 100];
        let s = Script::new();
        s.expect(&req(&[0x01, 0x85], "x.rxe", &[]), &not_found(0x85, 23))
            .expect(
                &req(&[0x01, 0x81], "x.rxe", &100u32.to_le_bytes()),
                &[0x02, 0x81, 0x00, 2],
            );
        let mut w = vec![0x01, 0x83, 2];
        w.extend_from_slice(&data[..61]);
        s.expect(&w, &[0x02, 0x83, 0x82, 2, 0, 0]) // no space
            .expect(&[0x01, 0x84, 2], &[0x02, 0x84, 0x00, 2])
            .expect(&req(&[0x01, 0x85], "x.rxe", &[]), &not_found(0x85, 23));
        let mut brick = s.brick(64);
        let err = brick.upload("x.rxe", &data, &mut |_, _| {}).unwrap_err();
        assert_eq!(err.status(), Some(BrickStatus::NoSpace));
        s.assert_done();
    }

    #[test]
    fn upload_refuses_bad_names_before_any_traffic() {
        let s = Script::new();
        let mut brick = s.brick(64);
        let err = brick
            .upload("a_name_that_is_too_long.rxe", b"x", &mut |_, _| {})
            .unwrap_err();
        assert!(matches!(
            err,
            BrickError::Protocol(ProtocolError::BadArgument { field: "name", .. })
        ));
        s.assert_done();
    }

    #[test]
    fn download_reads_in_58_byte_chunks_up_to_the_size() {
        let content: Vec<u8> = (0..130u8).collect();
        let s = Script::new();
        let mut open = vec![0x02, 0x80, 0x00, 4];
        open.extend_from_slice(&130u32.to_le_bytes());
        s.expect(&req(&[0x01, 0x80], "log.dat", &[]), &open);
        let mut off = 0;
        for want in [58usize, 58, 14] {
            let mut r = vec![0x02, 0x82, 0x00, 4, want as u8, 0];
            r.extend_from_slice(&content[off..off + want]);
            s.expect(&[0x01, 0x82, 4, want as u8, 0], &r);
            off += want;
        }
        s.expect(&[0x01, 0x84, 4], &[0x02, 0x84, 0x00, 4]);
        let mut brick = s.brick(64);
        let mut last = (0, 0);
        let got = brick
            .download("log.dat", &mut |d, t| last = (d, t))
            .unwrap();
        assert_eq!(got, content);
        assert_eq!(last, (130, 130));
        s.assert_done();
    }

    #[test]
    fn download_uses_the_reply_data_length() {
        // The firmware may carry less data than asked and still echo the requested count.
        let s = Script::new();
        let mut open = vec![0x02, 0x80, 0x00, 9];
        open.extend_from_slice(&10u32.to_le_bytes());
        s.expect(&req(&[0x01, 0x80], "f.txt", &[]), &open)
            .expect(
                &[0x01, 0x82, 9, 10, 0],
                &[0x02, 0x82, 0x00, 9, 10, 0, 1, 2, 3, 4],
            )
            .expect(
                &[0x01, 0x82, 9, 6, 0],
                &[0x02, 0x82, 0x00, 9, 6, 0, 5, 6, 7, 8, 9, 10],
            )
            .expect(&[0x01, 0x84, 9], &[0x02, 0x84, 0x00, 9]);
        let mut brick = s.brick(64);
        let got = brick.download("f.txt", &mut |_, _| {}).unwrap();
        assert_eq!(got, vec![1, 2, 3, 4, 5, 6, 7, 8, 9, 10]);
        s.assert_done();
    }

    #[test]
    fn download_closes_after_an_error() {
        let s = Script::new();
        let mut open = vec![0x02, 0x80, 0x00, 1];
        open.extend_from_slice(&10u32.to_le_bytes());
        s.expect(&req(&[0x01, 0x80], "f.txt", &[]), &open)
            .expect(&[0x01, 0x82, 1, 10, 0], &[0x02, 0x82, 0x85, 1, 10, 0])
            .expect(&[0x01, 0x84, 1], &[0x02, 0x84, 0x00, 1]);
        let mut brick = s.brick(64);
        let err = brick.download("f.txt", &mut |_, _| {}).unwrap_err();
        assert_eq!(err.status(), Some(BrickStatus::EndOfFile));
        s.assert_done();
    }

    #[test]
    fn missing_file_download_is_file_not_found() {
        let s = Script::new();
        s.expect(&req(&[0x01, 0x80], "nope.rxe", &[]), &not_found(0x80, 8));
        let mut brick = s.brick(64);
        let err = brick.download("nope.rxe", &mut |_, _| {}).unwrap_err();
        assert!(matches!(
            err,
            BrickError::Protocol(ProtocolError::Status(BrickStatus::FileNotFound))
        ));
        s.assert_done();
    }

    #[test]
    fn timeout_and_disconnect_are_typed() {
        let s = Script::new();
        s.expect_err(&[0x00, 0x0B], TransportError::Timeout { after_ms: 1000 });
        // After a timeout the brick drains a late reply before the next request.
        s.expect_err(&[0x00, 0x0B], TransportError::Disconnected);
        let mut brick = s.brick(64);
        assert!(matches!(
            brick.get_battery_level_mv(),
            Err(BrickError::Transport(TransportError::Timeout {
                after_ms: 1000
            }))
        ));
        assert!(matches!(
            brick.get_battery_level_mv(),
            Err(BrickError::Transport(TransportError::Disconnected))
        ));
        s.assert_done();
    }

    #[test]
    fn late_reply_after_a_timeout_is_drained() {
        let s = Script::new();
        s.expect_err(&[0x00, 0x0B], TransportError::Timeout { after_ms: 1000 });
        // The stale reply arrives late, before the next request.
        s.steps
            .lock()
            .unwrap()
            .push_back(Step::Reply(Ok(vec![0x02, 0x0B, 0x00, 0x10, 0x1F])));
        s.expect(&[0x00, 0x0B], &[0x02, 0x0B, 0x00, 0x2C, 0x1F]);
        let mut brick = s.brick(64);
        assert!(brick.get_battery_level_mv().is_err());
        assert_eq!(brick.get_battery_level_mv().unwrap(), 0x1F2C);
        s.assert_done();
    }

    #[test]
    fn wrong_opcode_short_reply_and_status_are_typed() {
        let s = Script::new();
        s.expect(&[0x00, 0x0B], &[0x02, 0x0D, 0x00, 0, 0])
            .expect(&[0x00, 0x0B], &[0x02, 0x0B, 0x00, 0x2C])
            .expect(&[0x00, 0x0B], &[0x00, 0x0B, 0x00, 0x2C, 0x1F])
            .expect(&[0x01, 0x84, 9], &[0x02, 0x84, 0x88, 9]);
        let mut brick = s.brick(64);
        assert!(matches!(
            brick.get_battery_level_mv(),
            Err(BrickError::Protocol(ProtocolError::WrongOpcode {
                expected: 0x0B,
                got: 0x0D
            }))
        ));
        assert!(matches!(
            brick.get_battery_level_mv(),
            Err(BrickError::Protocol(ProtocolError::Malformed {
                expected_len: 5,
                got_len: 4
            }))
        ));
        assert!(matches!(
            brick.get_battery_level_mv(),
            Err(BrickError::Protocol(ProtocolError::WrongReplyType {
                got: 0x00
            }))
        ));
        let err = brick.close(9).unwrap_err();
        assert_eq!(err.status(), Some(BrickStatus::HandleAlreadyClosed));
        assert!(err.to_string().contains("handle already closed"));
        s.assert_done();
    }

    #[test]
    fn no_reply_variants_send_0x80_and_read_nothing() {
        let s = Script::new();
        s.expect_no_reply(&[0x80, 0x03, 0xF4, 0x01, 0x32, 0x00])
            .expect_no_reply(&[0x80, 0x04, 0x01, 75, 0x03, 0x00, 0x00, 0x20, 0, 0, 0, 0])
            .expect_no_reply(&[0x80, 0x05, 0x00, 0x06, 0x00]);
        let mut brick = s.brick(64);
        brick.play_tone_no_reply(500, 50).unwrap();
        brick
            .set_output_state_no_reply(&OutputSettings::run(1, 75))
            .unwrap();
        brick
            .set_input_mode_no_reply(0, SensorType::LightInactive, SensorMode::Raw)
            .unwrap();
        s.assert_done();
    }

    #[test]
    fn typed_queries_decode() {
        let s = Script::new();
        s.expect(&[0x01, 0x88], &[0x02, 0x88, 0x00, 0x7C, 0x01, 0x1D, 0x01])
            .expect(
                &[0x00, 0x11],
                &[0x02, 0x11, 0xEC]
                    .iter()
                    .copied()
                    .chain([0; 20])
                    .collect::<Vec<_>>(),
            )
            .expect(
                &[0x00, 0x0F, 0x00, 0x02, 0x06, 0x02, 0x42],
                &[0x02, 0x0F, 0x00],
            )
            .expect(&[0x00, 0x0D], &[0x02, 0x0D, 0x00, 0x40, 0x77, 0x1B, 0x00]);
        let mut brick = s.brick(64);
        let fw = brick.firmware_version().unwrap();
        assert_eq!(fw.firmware().to_string(), "1.29");
        assert_eq!(fw.protocol().to_string(), "1.124");
        assert_eq!(brick.current_program_name().unwrap(), None);
        brick.ls_write(0, &[0x02, 0x42], 6).unwrap();
        assert_eq!(brick.keep_alive().unwrap(), 1_800_000);
        s.assert_done();
    }

    #[test]
    fn accelerometer_i2c_read_polls_until_ready() {
        let s = Script::new();
        let mut data = vec![0x02, 0x10, 0x00, 0x06, 0x12, 0x23, 0xCE, 0x03, 0x00, 0x02];
        data.resize(20, 0);
        s.expect(
            &[0x00, 0x0F, 0x01, 0x02, 0x06, 0x02, 0x42],
            &[0x02, 0x0F, 0x00],
        )
        .expect(&[0x00, 0x0E, 0x01], &[0x02, 0x0E, 0x20, 0x00])
        .expect(&[0x00, 0x0E, 0x01], &[0x02, 0x0E, 0x00, 0x06])
        .expect(&[0x00, 0x10, 0x01], &data);
        let mut brick = s.brick(64);
        let got = brick.i2c_read(1, 0x02, 0x42, 6, 30).unwrap();
        assert_eq!(got, vec![0x12, 0x23, 0xCE, 0x03, 0x00, 0x02]);
        s.assert_done();

        let s = Script::new();
        s.expect(
            &[0x00, 0x0F, 0x00, 0x02, 0x06, 0x02, 0x42],
            &[0x02, 0x0F, 0x00],
        )
        .expect(&[0x00, 0x0E, 0x00], &[0x02, 0x0E, 0x20, 0x00])
        .expect(&[0x00, 0x0E, 0x00], &[0x02, 0x0E, 0x00, 0x02]);
        let mut brick = s.brick(64);
        assert!(matches!(
            brick.i2c_read(0, 0x02, 0x42, 6, 2),
            Err(BrickError::I2cNotReady { port: 0, polls: 2 })
        ));
        s.assert_done();

        let s = Script::new();
        s.expect(
            &[0x00, 0x0F, 0x00, 0x02, 0x06, 0x02, 0x42],
            &[0x02, 0x0F, 0xE0],
        );
        let mut brick = s.brick(64);
        let err = brick.i2c_read(0, 0x02, 0x42, 6, 2).unwrap_err();
        assert_eq!(err.status(), Some(BrickStatus::ChannelNotReady));
        s.assert_done();
    }

    #[test]
    fn bad_arguments_send_nothing() {
        let s = Script::new();
        let mut brick = s.brick(64);
        let mut settings = OutputSettings::run(0, 0);
        settings.power_pct = 101;
        assert!(matches!(
            brick.set_output_state(&settings),
            Err(BrickError::Protocol(ProtocolError::BadArgument {
                field: "power_pct",
                ..
            }))
        ));
        assert!(brick.get_input_values(4).is_err());
        assert!(brick.message_write(0, &[b'x'; 59]).is_err());
        s.assert_done();
    }

    #[test]
    fn printable_escapes_what_a_terminal_would_act_on() {
        // ESC [ 2 J clears the screen, ESC ] 0 ; retitles the window, BEL rings, CR overwrites.
        assert_eq!(printable("\u{1b}[2Jx"), "\\u{1b}[2Jx");
        assert_eq!(
            printable("a\u{1b}]0;pwned\u{7}b"),
            "a\\u{1b}]0;pwned\\u{7}b"
        );
        assert_eq!(printable("ok\r\nfake"), "ok\\r\\nfake");
        assert_eq!(printable("\u{9b}31m"), "\\u{9b}31m", "the C1 CSI");
        // Right-to-left override and a zero-width space: invisible, so shown.
        assert_eq!(printable("a\u{202e}b\u{200b}c"), "a\\u{202e}b\\u{200b}c");
        // A backslash is escaped too, so an escape in the output is never ambiguous.
        assert_eq!(printable("a\\u{1b}"), "a\\\\u{1b}");
        // Plain names, spaces and non-ASCII letters are kept as they are.
        assert_eq!(printable("Gyro Log.txt"), "Gyro Log.txt");
        assert_eq!(printable("Größe é"), "Größe é");
        let e = BrickError::UnsafeName {
            name: "x\u{1b}[31m".into(),
            reason: "r",
        };
        assert!(!e.to_string().contains('\u{1b}'), "{e}");
    }

    #[test]
    fn safe_local_name_rejects_escapes() {
        for bad in [
            "../x",
            "/etc/passwd",
            "a/b",
            "..",
            ".",
            "",
            "a\\b",
            "C:x",
            "a\0b",
            "x..rxe",
            " a",
        ] {
            assert!(
                matches!(safe_local_name(bad), Err(BrickError::UnsafeName { .. })),
                "{bad:?} accepted"
            );
        }
        assert_eq!(safe_local_name("balance.rxe").unwrap(), "balance.rxe");
        assert_eq!(safe_local_name("Gyro Log.txt").unwrap(), "Gyro Log.txt");
    }

    #[test]
    fn reply_builder_matches_the_documented_layout() {
        // GET BATTERY LEVEL's reply as the protocol reference lays it out: 02 0B status mV(LE).
        let r = reply_telegram(0x0B, BrickStatus::Success, &[0x2C, 0x1F]);
        assert_eq!(r, vec![0x02, 0x0B, 0x00, 0x2C, 0x1F]);
        assert_eq!(
            protocol::decode_battery_mv(&[0x02, 0x0B, 0x00, 0x2C, 0x1F]).unwrap(),
            7980
        );
        let e = reply_telegram(0x0B, BrickStatus::UnknownCommand, &[]);
        assert_eq!(e, vec![0x02, 0x0B, 0xBE]);
    }
}
