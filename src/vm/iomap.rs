//! The modules' IO maps as IOMapRead and IOMapWrite see them (LEGO firmware 1.29): the module
//! names (`c_loader.c` cLoaderFindModule: the HEADER's name and ".mod", compared in lower case
//! by `d_loader.c` dLoaderCheckName), each map's size (the HEADER's `sizeof(IOMAPxxx)`, ARM
//! layout: fields at their natural alignment, the struct padded to its widest member, IAR's
//! one-byte enums) and the offsets of the fields other parts of nxtbal hold, from each
//! module's `.iom` header.
//!
//! The bytes no part of nxtbal models (the Comm module's tables, which start as a brick with no
//! Bluetooth connection has them, the display's pointers, the spare bytes...) are kept as written, in an [`Images`] per brick; the fields the VM's other
//! modules hold (the output and input ports, the sound module, the battery, the tick, the free
//! flash, the button counts, the display's Normal buffer) are read from and written to them
//! through [`Io`]; Command.mod's OffsetDS, OffsetDVA and MemoryPool come from the dataspace
//! (see [`super::pool`]).

use super::dataspace::Place;
use super::io::{in_field, out_field, Io, INPUT_PORTS, OUTPUT_PORTS};
use super::rxe::POOL_MAX_SIZE;
use super::{sound, Exec, Fault};

/// A module as the loader finds it.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub struct Module {
    /// Its name, as IOMapRead takes it.
    pub name: &'static str,
    /// The size of its IO map, bytes.
    pub size: usize,
}

/// The modules in `m_sched.c`'s pHeaders order (the order a wildcard search finds them in).
pub const MODULES: [Module; 11] = [
    // c_comm.iom IOMAPCOMM: pFunc, pFunc2, BtDeviceTable[30] (31 bytes each) at 8,
    // BtConnectTable[4] (47) at 938, BrickData (31) at 1126, BtInBuf/BtOutBuf (132) at 1157,
    // 1289, HsInBuf/HsOutBuf at 1421, 1553, UsbIn/Out/PollBuf (68) at 1685, 1753, 1821,
    // BtDeviceCnt 1889 .. UsbState 1894; padded to 1896.
    Module {
        name: "Comm.mod",
        size: 1896,
    },
    // c_input.iom IOMAPINPUT: INPUTSTRUCT[4] (20 bytes), COLORSTRUCT[4] (84) at 80.
    Module {
        name: "Input.mod",
        size: 416,
    },
    // c_button.iom IOMAPBUTTON: BTNCNT[4] (8 bytes), State[4] at 32.
    Module {
        name: "Button.mod",
        size: 36,
    },
    // c_display.iom IOMAPDISPLAY: 26 pointers and masks (104 bytes), Display at 104,
    // StatusIcons[4] 108, StepIcons[5] 112, Flags 117, TextLinesCenterFlags 118,
    // Normal[8][100] 119, Popup[8][100] 919; padded to 1720.
    Module {
        name: "Display.mod",
        size: 1720,
    },
    // c_loader.iom IOMAPLOADER: pFunc, FreeUserFlash at 4.
    Module {
        name: "Loader.mod",
        size: 8,
    },
    // c_lowspeed.iom IOMAPLOWSPEED: InBuf[4], OutBuf[4] (19 bytes each), Mode[4] 152,
    // ChannelState[4] 156, ErrorType[4] 160, State 164, Speed 165, Spare1 166.
    Module {
        name: "LowSpeed.mod",
        size: 167,
    },
    // c_output.iom IOMAPOUTPUT: OUTPUT[3] (32 bytes), PwnFreq at 96; padded to 100.
    Module {
        name: "Output.mod",
        size: 100,
    },
    Module {
        name: "Sound.mod",
        size: sound::SIZE,
    },
    // c_ioctrl.iom IOMAPIOCTRL: PowerOn.
    Module {
        name: "IOCtrl.mod",
        size: 2,
    },
    // c_cmd.iom IOMAPCMD: FormatString[16], pRCHandler 16, Tick 20, OffsetDS 24, OffsetDVA 26,
    // ProgStatus 28, Awake 29, ActivateFlag 30, DeactivateFlag 31, FileName[20] 32,
    // MemoryPool[32768] 52, SyncTime 32820, SyncTick 32824.
    Module {
        name: "Command.mod",
        size: 32_828,
    },
    // c_ui.iom IOMAPUI: pMenu, BatteryVoltage 4, LMSfilename[20] 6, Flags 26, State 27,
    // Button 28, RunState 29, BatteryState 30, BluetoothState 31, UsbState 32, SleepTimeout 33,
    // SleepTimer 34, Rechargeable 35, Volume 36, Error 37, OBPPointer 38, ForceOff 39.
    Module {
        name: "Ui.mod",
        size: 40,
    },
];

/// Module indices in [`MODULES`].
#[allow(missing_docs)]
pub mod module {
    pub const COMM: usize = 0;
    pub const INPUT: usize = 1;
    pub const BUTTON: usize = 2;
    pub const DISPLAY: usize = 3;
    pub const LOADER: usize = 4;
    pub const LOWSPEED: usize = 5;
    pub const OUTPUT: usize = 6;
    pub const SOUND: usize = 7;
    pub const IOCTRL: usize = 8;
    pub const COMMAND: usize = 9;
    pub const UI: usize = 10;
}

/// IOMAPUI offsets nxtbal uses.
pub mod ui {
    /// BatteryVoltage, mV (UWORD).
    pub const BATTERY_VOLTAGE: usize = 4;
    /// LMSfilename[FILENAME_LENGTH + 1] (20 bytes): the program a START PROGRAM asked for.
    pub const LMS_FILENAME: usize = 6;
    /// RunState.
    pub const RUN_STATE: usize = 29;
    /// SleepTimeout, minutes.
    pub const SLEEP_TIMEOUT: usize = 33;
    /// Volume, 0..=4.
    pub const VOLUME: usize = 36;
}

/// IOMAPCMD offsets nxtbal uses.
pub mod command {
    /// FormatString (16 bytes).
    pub const FORMAT_STRING: usize = 0;
    /// Tick (ULONG).
    pub const TICK: usize = 20;
    /// OffsetDS (UWORD): the dataspace's offset in IOMAPCMD.
    pub const OFFSET_DS: usize = 24;
    /// OffsetDVA (UWORD): the dope-vector array's offset in IOMAPCMD.
    pub const OFFSET_DVA: usize = 26;
    /// ProgStatus (a one-byte enum: PROG_IDLE, PROG_OK, PROG_RUNNING, ...).
    pub const PROG_STATUS: usize = 28;
    /// Awake.
    pub const AWAKE: usize = 29;
    /// DeactivateFlag: TRUE (1) asks the running program to stop; `c_cmd.c` cCmdCtrl reads it at
    /// the start of the next frame, clears it and aborts the program (PROG_ABORT).
    pub const DEACTIVATE_FLAG: usize = 31;
    /// FileName[FILENAME_LENGTH + 1] (20 bytes): the program the UI activated.
    pub const FILE_NAME: usize = 32;
    /// FileName's size, its NUL included.
    pub const FILE_NAME_BYTES: usize = 20;
    /// PROG_RUNNING.
    pub const PROG_RUNNING: u8 = 2;
    /// MemoryPool (POOL_MAX_SIZE bytes, ULONG-aligned): see [`super::super::pool`].
    pub const MEMORY_POOL: usize = 52;
}

/// IOMAPCOMM's `BtConnectTable[4]` at 938, 47 bytes each (Name 16, ClassOfDevice 4, PinCode
/// 16, BdAddr 7, then HandleNr at 43).
pub const COMM_CONNECT_TABLE: usize = 938;
/// The size of one BDCONNECTTABLE entry, bytes.
pub const COMM_CONNECT_ENTRY: usize = 47;
/// HandleNr's offset in a BDCONNECTTABLE entry.
pub const COMM_CONNECT_HANDLE: usize = 43;
/// `c_comm.h` BLUETOOTH_HANDLE_UNDEFIEND: the HandleNr of a connection that is not there.
pub const BT_HANDLE_UNDEFINED: u8 = 0xFF;

/// IOMAPDISPLAY's `Normal[8][100]`, the buffer the program draws into (`c_cmd_drawing.inc`
/// DISP_BUFFER_P) and `cDisplayInit` points Display at; `Popup[8][100]` follows it.
pub const DISPLAY_NORMAL: usize = 119;
/// The size of Normal (and of Popup), bytes.
pub const DISPLAY_BUFFER_BYTES: usize = 800;

/// IOMAPDISPLAY's Flags and their value after cDisplayInit (DISPLAY_REFRESH | DISPLAY_ON).
pub const DISPLAY_FLAGS: usize = 117;
const DISPLAY_FLAGS_INIT: u8 = 0x03;
/// IOMAPLOADER's FreeUserFlash (ULONG).
pub const LOADER_FREE_USER_FLASH: usize = 4;
/// Bytes of one OUTPUT and one INPUTSTRUCT.
const OUTPUT_STRIDE: usize = 32;
const INPUT_STRIDE: usize = 20;
/// Bytes of one BTNCNT, and RelCnt's offset in it.
const BUTTON_STRIDE: usize = 8;
const BUTTON_REL_CNT: usize = 4;

/// OUTPUT's fields that the output module holds: (offset in the port's 32 bytes, width, the
/// field id of [`super::io::OUTPUT_FIELDS`]). Flags last: a write takes effect with it.
const OUTPUT_LAYOUT: [(usize, usize, usize); 14] = [
    (0, 4, out_field::TACHO_COUNT),
    (4, 4, out_field::BLOCK_TACHO_COUNT),
    (8, 4, out_field::ROTATION_COUNT),
    (12, 4, out_field::TACHO_LIMIT),
    (19, 1, out_field::MODE),
    (20, 1, out_field::POWER),
    (21, 1, out_field::ACTUAL_SPEED),
    (22, 1, 10), // RegPValue
    (23, 1, 11), // RegIValue
    (24, 1, 12), // RegDValue
    (25, 1, out_field::RUN_STATE),
    (26, 1, 8), // RegMode
    (27, 1, 9), // Overload
    (28, 1, 7), // TurnRatio (SyncTurnParameter)
];
/// OUTPUT's Flags.
const OUTPUT_FLAGS: (usize, usize, usize) = (18, 1, out_field::UPDATE_FLAGS);

/// INPUTSTRUCT's fields that the input module holds (`c_input.iom`): CustomZeroOffset, ADRaw
/// the raw value, SensorRaw the normalized one, SensorValue the scaled one (`c_input.c`
/// cInputCalcSensorValues), SensorType, SensorMode, SensorBoolean, CustomPctFullScale,
/// InvalidData. DigiPinsDir/In/Out (11..13), CustomActiveStatus (15) and the spares are kept as
/// written: no world drives the digital pins or a custom sensor's supply.
const INPUT_LAYOUT: [(usize, usize, usize); 9] = [
    (0, 2, in_field::CUSTOM_ZERO),
    (2, 2, in_field::RAW),
    (4, 2, in_field::NORMALIZED),
    (6, 2, in_field::SCALED),
    (8, 1, in_field::TYPE),
    (9, 1, in_field::MODE),
    (10, 1, in_field::BOOLEAN),
    (14, 1, in_field::CUSTOM_PCT_FULL_SCALE),
    (16, 1, in_field::INVALID),
];
/// IOMAPINPUT's `Colors[4]` (COLORSTRUCT, 84 bytes each) at 80: Calibration[3][4] (ULONG) 0,
/// CalLimits[2] 48, ADRaw[4] 52, SensorRaw[4] 60, SensorValue[4] 68, Boolean[4] 76,
/// CalibrationState 80. With no colour sensor ever attached the calibration and colour values
/// stay as cInputInit's memset left them (0); CalibrationState is the input module's.
const COLOR_BASE: usize = 80;
const COLOR_STRIDE: usize = 84;
const COLOR_LAYOUT: [(usize, usize, usize); 1] = [(80, 1, in_field::CALIBRATION_STATE)];

/// Every input field of the map: (offset in IOMAPINPUT, width, port, field id).
fn input_fields() -> impl Iterator<Item = (usize, usize, usize, usize)> {
    (0..INPUT_PORTS).flat_map(|p| {
        let port = INPUT_LAYOUT
            .iter()
            .map(move |&(at, len, f)| (p * INPUT_STRIDE + at, len, p, f));
        let colour = COLOR_LAYOUT
            .iter()
            .map(move |&(at, len, f)| (COLOR_BASE + p * COLOR_STRIDE + at, len, p, f));
        port.chain(colour)
    })
}

/// `c_loader.c`'s loader codes for IOMapRead/Write, as the call's status byte gets them
/// (LOADER_ERR_BYTE): MODULENOTFOUND 0x9000, OUTOFBOUNDERY 0x9100 (`modules.h`).
pub const MODULE_NOT_FOUND: u8 = 0x90;
/// An offset and count past the map's end.
pub const OUT_OF_BOUNDARY: u8 = 0x91;
/// `c_cmd.c` MAX_IOM_BUFFER_SIZE: the most bytes one IOMapRead/IOMapWrite moves.
pub const MAX_IOM_BUFFER_SIZE: usize = 64;
/// ERR_INVALID_SIZE as the status byte.
const INVALID_SIZE: u8 = -19i8 as u8;

/// The module a name finds (`c_loader.c` FINDFIRSTMODULE with `d_loader.c` dLoaderCheckName:
/// in lower case; "*.*" the first module, "name.*" a prefix, "*.mod" an extension).
pub fn find(name: &str) -> Option<usize> {
    let name = name.to_ascii_lowercase();
    let lower = |m: &Module| m.name.to_ascii_lowercase();
    if name == "*.*" {
        return Some(0);
    }
    if let Some(prefix) = name.strip_suffix(".*") {
        return MODULES.iter().position(|m| lower(m).starts_with(prefix));
    }
    if let Some(ext) = name.strip_prefix('*') {
        return MODULES.iter().position(|m| lower(m).contains(ext));
    }
    MODULES.iter().position(|m| lower(m) == name)
}

/// The bytes of every module's IO map that no other part of nxtbal holds, as written.
#[derive(Debug, Clone)]
pub struct Images {
    maps: Vec<Vec<u8>>,
}

impl Default for Images {
    fn default() -> Self {
        Images::new()
    }
}

impl Images {
    /// The maps of a brick just switched on: zeros, but for what the modules' Init functions
    /// set (cCmdInit's format string and Awake, cDisplayInit's Flags, cUiCtrl's INIT_STARTUP
    /// RunState and, from a fresh brick's settings (`Functions.inl`: VolumeStep MAX_VOLUME,
    /// PowerdownCode POWER_OFF_TIME_DEFAULT = 10 min), Volume and SleepTimeout; cCommInit's
    /// tables of a brick with no Bluetooth connection: every BtDeviceTable entry
    /// BT_DEVICE_EMPTY (0) and BtDeviceCnt 0, every BtConnectTable entry cleared by
    /// `cCommClrConnTable` (CLEARConnEntry: zeros, HandleNr BLUETOOTH_HANDLE_UNDEFIEND).
    /// BrickData is left at zeros: the Bluetooth chip's answers to the reset sequence fill it,
    /// which the source cannot settle.
    pub fn new() -> Images {
        let mut maps: Vec<Vec<u8>> = MODULES.iter().map(|m| vec![0; m.size]).collect();
        let cmd = &mut maps[module::COMMAND];
        cmd[command::FORMAT_STRING..command::FORMAT_STRING + 13].copy_from_slice(b"MindstormsNXT");
        cmd[command::AWAKE] = 1;
        maps[module::DISPLAY][DISPLAY_FLAGS] = DISPLAY_FLAGS_INIT;
        for c in 0..4 {
            maps[module::COMM][COMM_CONNECT_TABLE + c * COMM_CONNECT_ENTRY + COMM_CONNECT_HANDLE] =
                BT_HANDLE_UNDEFINED;
        }
        let ui = &mut maps[module::UI];
        ui[ui::RUN_STATE] = 1;
        ui[ui::VOLUME] = 4;
        ui[ui::SLEEP_TIMEOUT] = 10;
        Images { maps }
    }

    /// A module's bytes.
    pub fn map(&self, module: usize) -> &[u8] {
        &self.maps[module]
    }

    /// A module's bytes, to write.
    pub fn map_mut(&mut self, module: usize) -> &mut [u8] {
        &mut self.maps[module]
    }
}

fn put(bytes: &mut [u8], at: usize, len: usize, value: u32) {
    bytes[at..at + len].copy_from_slice(&value.to_le_bytes()[..len]);
}

fn get(bytes: &[u8], at: usize, len: usize) -> u32 {
    let mut b = [0u8; 4];
    b[..len].copy_from_slice(&bytes[at..at + len]);
    u32::from_le_bytes(b)
}

/// Whether [at, at + len) meets [from, to).
fn overlaps(at: usize, len: usize, from: usize, to: usize) -> bool {
    at < to && from < at + len
}

impl<I: Io> Exec<'_, I> {
    /// Brings a module's image up to date with the fields the other modules hold.
    fn refresh(&mut self, m: usize) {
        let tick = self.tick();
        let (offset_ds, offset_dva) = (self.ds.pool().offset_ds(), self.ds.pool().offset_dva());
        let battery = self.io.battery_mv();
        let free = self.io.free_user_flash();
        let mut counts = [0u8; 4];
        if m == module::BUTTON {
            for (i, c) in counts.iter_mut().enumerate() {
                *c = self.io.button(i as u8, false).1;
            }
        }
        let sound = (m == module::SOUND).then(|| self.io.sound().map);
        let normal = (m == module::DISPLAY).then(|| self.io.display().bytes().to_vec());
        let mut fields = Vec::new();
        match m {
            module::OUTPUT => {
                for p in 0..OUTPUT_PORTS {
                    for &(at, len, f) in OUTPUT_LAYOUT.iter().chain([&OUTPUT_FLAGS]) {
                        fields.push((p * OUTPUT_STRIDE + at, len, self.io.output(p, f)));
                    }
                }
            }
            module::INPUT => {
                for (at, len, p, f) in input_fields() {
                    fields.push((at, len, self.io.input(p, f)));
                }
            }
            _ => {}
        }
        let img = self.io.iomaps().map_mut(m);
        for (at, len, v) in fields {
            put(img, at, len, v);
        }
        match m {
            module::UI => put(img, ui::BATTERY_VOLTAGE, 2, u32::from(battery)),
            module::LOADER => put(img, LOADER_FREE_USER_FLASH, 4, free),
            module::COMMAND => {
                put(img, command::TICK, 4, tick);
                put(img, command::OFFSET_DS, 2, offset_ds as u32);
                put(img, command::OFFSET_DVA, 2, offset_dva as u32);
                img[command::PROG_STATUS] = command::PROG_RUNNING;
            }
            module::BUTTON => {
                for (i, c) in counts.iter().enumerate() {
                    img[i * BUTTON_STRIDE + BUTTON_REL_CNT] = *c;
                }
            }
            module::SOUND => {
                if let Some(s) = sound {
                    img.copy_from_slice(&s);
                }
            }
            module::DISPLAY => {
                if let Some(n) = normal {
                    img[DISPLAY_NORMAL..DISPLAY_NORMAL + DISPLAY_BUFFER_BYTES].copy_from_slice(&n);
                }
            }
            _ => {}
        }
    }

    /// `c_cmd.c` cCmdWrapIOMapRead: (status byte, bytes). More than MAX_IOM_BUFFER_SIZE is
    /// ERR_INVALID_SIZE; a module not found MODULENOTFOUND's byte, a range past the map's end
    /// OUTOFBOUNDERY's (`c_loader.c` IOMAPREAD); the buffer is then empty.
    pub(super) fn iomap_read(&mut self, name: &str, offset: u16, count: u16) -> (u8, Vec<u8>) {
        let (o, n) = (usize::from(offset), usize::from(count));
        if n > MAX_IOM_BUFFER_SIZE {
            return (INVALID_SIZE, Vec::new());
        }
        let Some(m) = find(name) else {
            return (MODULE_NOT_FOUND, Vec::new());
        };
        if o + n > MODULES[m].size {
            return (OUT_OF_BOUNDARY, Vec::new());
        }
        self.refresh(m);
        let pool = command::MEMORY_POOL..command::MEMORY_POOL + POOL_MAX_SIZE;
        if m == module::COMMAND && overlaps(o, n, pool.start, pool.end) {
            let img = self.vm.ds.pool_image();
            self.io.iomaps().map_mut(m)[pool].copy_from_slice(img);
        }
        (0, self.io.iomaps().map(m)[o..o + n].to_vec())
    }

    /// `c_cmd.c` cCmdWrapIOMapWrite: the status byte, as [`Exec::iomap_read`]'s. The bytes
    /// written into a field another module holds reach it (the output and input ports, the
    /// sound module) as a program's write of that field would.
    pub(super) fn iomap_write(&mut self, name: &str, offset: u16, bytes: &[u8]) -> u8 {
        let (o, n) = (usize::from(offset), bytes.len());
        if n > MAX_IOM_BUFFER_SIZE {
            return INVALID_SIZE;
        }
        let Some(m) = find(name) else {
            return MODULE_NOT_FOUND;
        };
        if o + n > MODULES[m].size {
            return OUT_OF_BOUNDARY;
        }
        self.refresh(m);
        self.io.iomaps().map_mut(m)[o..o + n].copy_from_slice(bytes);
        let img = self.io.iomaps().map(m).to_vec();
        let end = o + n;
        match m {
            module::OUTPUT => {
                for p in 0..OUTPUT_PORTS {
                    for &(at, len, f) in OUTPUT_LAYOUT.iter().chain([&OUTPUT_FLAGS]) {
                        let at = p * OUTPUT_STRIDE + at;
                        if overlaps(at, len, o, end) {
                            self.io.set_output(p, f, get(&img, at, len));
                        }
                    }
                }
            }
            module::INPUT => {
                for (at, len, p, f) in input_fields() {
                    if overlaps(at, len, o, end) {
                        self.io.set_input(p, f, get(&img, at, len));
                    }
                }
            }
            module::SOUND => self.io.sound().map.copy_from_slice(&img),
            module::COMMAND
                if overlaps(
                    o,
                    n,
                    command::MEMORY_POOL,
                    command::MEMORY_POOL + POOL_MAX_SIZE,
                ) =>
            {
                let from = o.max(command::MEMORY_POOL);
                let to = end.min(command::MEMORY_POOL + POOL_MAX_SIZE);
                self.ds
                    .pool_write(from - command::MEMORY_POOL, &img[from..to]);
            }
            module::DISPLAY if overlaps(DISPLAY_NORMAL, DISPLAY_BUFFER_BYTES, o, end) => self
                .io
                .display()
                .set_bytes(&img[DISPLAY_NORMAL..DISPLAY_NORMAL + DISPLAY_BUFFER_BYTES]),
            _ => {}
        }
        0
    }

    /// IOMapRead's arguments: module name, offset, count; the buffer is written.
    pub(super) fn syscall_iomap_read(&mut self, args: &[Place]) -> Result<(), Fault> {
        let module = self.ds.string(args[1])?;
        let offset = self.ds.get(args[2])? as u16;
        let count = self.ds.get(args[3])? as u16;
        let (status, bytes) = self.iomap_read(&module, offset, count);
        self.ds.set_bytes(args[4], &bytes)?;
        self.ds.set(args[0], u32::from(status))
    }

    /// IOMapWrite's arguments: module name, offset, buffer.
    pub(super) fn syscall_iomap_write(&mut self, args: &[Place]) -> Result<(), Fault> {
        let module = self.ds.string(args[1])?;
        let offset = self.ds.get(args[2])? as u16;
        let bytes = self.ds.array_bytes(args[3])?.to_vec();
        let status = self.iomap_write(&module, offset, &bytes);
        self.ds.set(args[0], u32::from(status))
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn the_module_names_find_the_firmwares_modules() {
        assert_eq!(find("Sound.mod"), Some(module::SOUND));
        assert_eq!(find("UI.MOD"), Some(module::UI));
        assert_eq!(find("Command.mod"), Some(module::COMMAND));
        assert_eq!(find("sound.*"), Some(module::SOUND));
        assert_eq!(find("*.*"), Some(module::COMM));
        assert_eq!(find("Speaker.mod"), None);
    }

    #[test]
    fn the_maps_have_the_iom_headers_sizes() {
        // The last field of each struct, by the .iom headers' declarations.
        let last = |m: usize| MODULES[m].size;
        assert_eq!(last(module::UI), 40, "ForceOff at 39");
        assert_eq!(
            last(module::OUTPUT),
            100,
            "PwnFreq at 96, padded to a ULONG"
        );
        assert_eq!(last(module::LOWSPEED), 167, "Spare1 at 166");
        assert_eq!(last(module::BUTTON), 36, "State[4] at 32");
    }
}
