//! The input module as LEGO's 1.29 firmware runs it (`c_input.c`, `c_input.h`, `c_input.iom`):
//! per port, the A/D value the AVR delivered becomes the IO map's Raw (`ADRaw`), Normalized
//! (`SensorRaw`: the per-type full scale), Scaled (`SensorValue`: per mode) and the boolean, once
//! a 1 ms frame, while the data are valid.
//!
//! [`InputPort`] is one port's IO map fields plus what `VarsInput` keeps for it (the old type,
//! the invalid timer, the debounce, edge, angle and sample counters); [`InputPort::frame`] is
//! `cInputCtrl`'s pass over it, a pure function of the port and the A/D value. The
//! [`Modules`](super::io::Modules) run it for both the headless VM and the virtual brick.
//!
//! Where the firmware is not settled by its source, this module picks and says so:
//! - In a slope (dynamic) mode, when the value moved by no more than the slope and lies inside
//!   `[slope, 1023 - slope]`, `cInputCalcSensorValue` leaves its local `PresentBoolean`
//!   uninitialised; nxtbal keeps the previous boolean.
//! - No colour sensor is ever attached (no world holds one): `dInputCheckColorStatus` answers
//!   FALSE, as it does on a brick whose port reads above 50 on the A/D (`d_input.r`
//!   CHECKColorState), so the start-up exchange (`cInputInitColorSensor`) ends in its first step
//!   and a colour type stays SENSOROFF, its data invalid for good; leaving it for NO_SENSOR goes
//!   through COLOREXIT, whose exchange fails the same way, so the port's type goes back and forth
//!   between COLOREXIT and NO_SENSOR each frame until a program sets another type. What a
//!   colour sensor would send (its calibration bytes, its colours) is not modelled.
//! - The RCX temperature sensor converts through the firmware's table (`TempConvTable`, the
//!   tenths of a degree Celsius for each A/D value from 290 to 928; below or above, the end
//!   value).
//! - CUSTOM divides by the IO map's CustomPctFullScale, which only IOMapWrite sets; at its
//!   default 0 the ARM's division helper answers 0 (as the interpreter assumes for its own
//!   divisions), so the normalized value is 0.

/// Sensor types (`c_input.iom`).
#[allow(missing_docs)]
pub mod sensor_type {
    pub const NO_SENSOR: u8 = 0;
    pub const SWITCH: u8 = 1;
    pub const TEMPERATURE: u8 = 2;
    pub const REFLECTION: u8 = 3;
    pub const ANGLE: u8 = 4;
    pub const LIGHT_ACTIVE: u8 = 5;
    pub const LIGHT_INACTIVE: u8 = 6;
    pub const SOUND_DB: u8 = 7;
    pub const SOUND_DBA: u8 = 8;
    pub const CUSTOM: u8 = 9;
    pub const LOWSPEED: u8 = 10;
    pub const LOWSPEED_9V: u8 = 11;
    pub const HIGHSPEED: u8 = 12;
    pub const COLORFULL: u8 = 13;
    pub const COLORRED: u8 = 14;
    pub const COLORGREEN: u8 = 15;
    pub const COLORBLUE: u8 = 16;
    pub const COLORNONE: u8 = 17;
    pub const COLOREXIT: u8 = 18;
}

/// Sensor modes (`c_input.iom`): the upper three bits; the lower five are the slope.
#[allow(missing_docs)]
pub mod sensor_mode {
    pub const RAW: u8 = 0x00;
    pub const BOOLEAN: u8 = 0x20;
    pub const TRANSITION_COUNT: u8 = 0x40;
    pub const PERIOD_COUNTER: u8 = 0x60;
    pub const PCT_FULL_SCALE: u8 = 0x80;
    pub const CELSIUS: u8 = 0xA0;
    pub const FAHRENHEIT: u8 = 0xC0;
    pub const ANGLE_STEPS: u8 = 0xE0;
    pub const SLOPE_MASK: u8 = 0x1F;
    pub const MODE_MASK: u8 = 0xE0;
}

/// `SENSOR_RESOLUTION` and `ACTUAL_AD_RES` (`c_input.h`): 1023.
const RESOLUTION: u16 = 1023;
/// `THRESHOLD_FALSE` = 1023 × 45 / 100 (`c_input.h`): above it the boolean is false.
const THRESHOLD_FALSE: u16 = 460;
/// `THRESHOLD_TRUE` = 1023 × 55 / 100: below it the boolean is true (every value not above
/// `THRESHOLD_FALSE` is, so the absolute method has no undecided band).
const THRESHOLD_TRUE: u16 = 562;
/// `DEBOUNCERELOAD` (`c_input.h`): frames a counter ignores changes after counting one.
const DEBOUNCE_RELOAD: u8 = 100;
/// `ANGLELIMITA/B/C` = 1023 × 0.44, 0.66, 0.89 (`c_input.h`).
const ANGLE_LIMITS: [u16; 3] = [450, 675, 910];
/// `ROT_SLOW_SPEED`, `ROT_OV_SAMPLING` (`c_input.c`).
const ROT_SLOW_SPEED: u8 = 30;
const ROT_OV_SAMPLING: u8 = 7;

/// `c_input.c` TempConvTable from index 93 (A/D 290) to 731 (A/D 928), the only entries
/// `cInputCalcSensorValues` reaches: tenths of a degree Celsius.
const TEMPERATURE_TENTHS_C: [i16; 639] = [
    700, 696, 694, 690, 688, 684, 682, 678, 674, 672, 668, 666, 662, 660, 656, 654, 650, 648, 644,
    642, 640, 638, 634, 632, 630, 628, 624, 622, 620, 616, 614, 612, 610, 608, 604, 602, 600, 598,
    596, 592, 590, 588, 586, 584, 582, 580, 578, 576, 574, 572, 570, 568, 564, 562, 560, 558, 556,
    554, 552, 550, 548, 546, 544, 542, 540, 538, 536, 534, 532, 530, 528, 526, 524, 522, 520, 518,
    516, 514, 512, 510, 508, 508, 506, 504, 502, 500, 498, 496, 494, 494, 492, 490, 488, 486, 486,
    484, 482, 480, 478, 476, 476, 474, 472, 470, 468, 468, 466, 464, 462, 460, 458, 458, 456, 454,
    452, 450, 448, 448, 446, 444, 442, 442, 440, 438, 436, 436, 434, 432, 432, 430, 428, 426, 426,
    424, 422, 420, 420, 418, 416, 416, 414, 412, 410, 408, 408, 406, 404, 404, 402, 400, 398, 398,
    396, 394, 394, 392, 390, 390, 388, 386, 386, 384, 382, 382, 380, 378, 378, 376, 374, 374, 372,
    370, 370, 368, 366, 366, 364, 362, 362, 360, 358, 358, 356, 354, 354, 352, 350, 350, 348, 348,
    346, 344, 344, 342, 340, 340, 338, 338, 336, 334, 334, 332, 332, 330, 328, 328, 326, 326, 324,
    322, 322, 320, 320, 318, 316, 316, 314, 314, 312, 310, 310, 308, 308, 306, 304, 304, 302, 300,
    300, 298, 298, 296, 296, 294, 292, 292, 290, 290, 288, 286, 286, 284, 284, 282, 282, 280, 280,
    278, 278, 276, 274, 274, 272, 272, 270, 270, 268, 268, 266, 264, 264, 262, 262, 260, 260, 258,
    258, 256, 254, 254, 252, 252, 250, 250, 248, 248, 246, 244, 244, 242, 240, 240, 240, 238, 238,
    236, 236, 234, 234, 232, 230, 230, 228, 228, 226, 226, 224, 224, 222, 220, 220, 218, 218, 216,
    216, 214, 214, 212, 212, 210, 210, 208, 208, 206, 204, 204, 202, 202, 200, 200, 198, 198, 196,
    196, 194, 194, 192, 190, 190, 188, 188, 186, 186, 184, 184, 182, 182, 180, 180, 178, 178, 176,
    176, 174, 174, 172, 172, 170, 170, 168, 168, 166, 166, 164, 164, 162, 162, 160, 160, 158, 156,
    156, 154, 154, 152, 152, 150, 150, 148, 148, 146, 146, 144, 144, 142, 142, 140, 140, 138, 136,
    136, 136, 134, 134, 132, 130, 130, 128, 128, 126, 126, 124, 124, 122, 122, 120, 120, 118, 118,
    116, 116, 114, 114, 112, 110, 110, 108, 108, 106, 106, 104, 104, 102, 102, 100, 100, 98, 98,
    96, 94, 94, 92, 92, 90, 90, 88, 88, 86, 86, 84, 82, 82, 80, 80, 78, 78, 76, 76, 74, 74, 72, 72,
    70, 70, 68, 68, 66, 66, 64, 62, 62, 60, 60, 58, 56, 56, 54, 54, 52, 52, 50, 50, 48, 48, 46, 46,
    44, 44, 42, 40, 40, 38, 38, 36, 34, 34, 32, 32, 30, 30, 28, 28, 26, 24, 24, 22, 22, 20, 20, 18,
    16, 16, 14, 14, 12, 12, 10, 10, 8, 6, 6, 4, 2, 2, 0, 0, -2, -4, -4, -6, -6, -8, -10, -10, -12,
    -12, -14, -16, -16, -18, -20, -20, -22, -22, -24, -26, -26, -28, -30, -30, -32, -34, -34, -36,
    -36, -38, -40, -40, -42, -42, -44, -46, -46, -48, -50, -50, -52, -54, -54, -56, -58, -58, -60,
    -60, -62, -64, -66, -66, -68, -70, -70, -72, -74, -76, -76, -78, -80, -80, -82, -84, -86, -86,
    -88, -90, -90, -92, -94, -94, -96, -98, -98, -100, -102, -104, -106, -106, -108, -110, -112,
    -114, -114, -116, -118, -120, -120, -122, -124, -126, -128, -130, -130, -132, -134, -136, -138,
    -140, -142, -144, -146, -146, -148, -150, -152, -154, -156, -158, -160, -162, -164, -166, -166,
    -168, -170, -172, -174, -176, -178, -180, -182, -184, -186, -188, -190, -192, -194, -196, -196,
    -198, -200,
];

/// `cInputCalcSensorValues` TEMPERATURE: the A/D value limited to 290..=928, the table's tenths
/// of a degree, plus 200, times 1023 over 900 (so 0..=1023 spans −20.0 to 70.0 °C).
pub fn temperature(ad: u16) -> u16 {
    let tenths = TEMPERATURE_TENTHS_C[usize::from(ad.clamp(290, 928) - 290)];
    // The table's entries run from −200 to 700: the UWORD sum is never negative.
    let v = (tenths + 200) as u16;
    (u32::from(v) * 1023 / 900) as u16
}

/// `IOMapInput.Colors[].CalibrationState` SENSORCAL and SENSOROFF (`c_input.iom`).
pub const SENSOR_CAL: u8 = 0x01;
/// SENSOROFF.
pub const SENSOR_OFF: u8 = 0x02;

/// The colour types `cInputCalcSensorValues` runs while the data are still invalid.
fn colour_type(t: u8) -> bool {
    (sensor_type::COLORFULL..=sensor_type::COLOREXIT).contains(&t)
}

/// The invalid-data period of a type, in 1 ms frames (`cInputSetupType`):
/// INVALID_RELOAD_SOUND (300) for the sound types, INVALID_RELOAD_COLOR (400) for the colour
/// ones, INVALID_RELOAD_NORMAL (20) for the others.
pub fn invalid_period_frames(sensor_type: u8) -> u16 {
    match sensor_type {
        sensor_type::SOUND_DB | sensor_type::SOUND_DBA => 300,
        // COLOREXIT set by a program has no case of its own: the normal period.
        sensor_type::COLORFULL..=sensor_type::COLORNONE => 400,
        _ => 20,
    }
}

/// `cInputCalcFullScale`: the A/D value less the zero point, times 100 over the percent of full
/// scale, capped at 1023 and, for the LEGO sensors, inverted.
pub fn full_scale(raw: u16, zero: u16, pct_full_scale: u8, invert: bool) -> u16 {
    let above = raw.saturating_sub(zero);
    let v = (u32::from(above) * 100)
        .checked_div(u32::from(pct_full_scale))
        .unwrap_or(0)
        .min(u32::from(RESOLUTION)) as u16;
    if invert {
        RESOLUTION - v
    } else {
        v
    }
}

/// The per-type calibration of the LEGO sensors (`c_input.c`): the zero point and the percent
/// of full scale, from the supply and the sensor's range (`(800/(5000/1023))`, ...).
fn calibration(sensor_type: u8) -> Option<(u16, u8)> {
    match sensor_type {
        // REFLECTIONSENSORMIN 1906/4 = 476, ..PCTDYN (899 - 476) * 100 / 1023 = 41.
        sensor_type::REFLECTION => Some((476, 41)),
        // NEWLIGHTSENSORMIN 800/4 = 200, ..PCTDYN (900 - 200) * 100 / 1023 = 68.
        sensor_type::LIGHT_ACTIVE | sensor_type::LIGHT_INACTIVE => Some((200, 68)),
        // NEWSOUNDSENSORMIN 650/4 = 162, ..PCTDYN (1018 - 162) * 100 / 1023 = 83.
        sensor_type::SOUND_DB | sensor_type::SOUND_DBA => Some((162, 83)),
        _ => None,
    }
}

/// The firmware's normalized value for a sensor type: the LEGO sensors' full scale, the A/D
/// value itself for the others.
pub fn normalize(sensor_type: u8, raw: u16) -> u16 {
    match calibration(sensor_type) {
        Some((zero, pct)) => full_scale(raw, zero, pct, true),
        None => raw,
    }
}

/// The scaled value of the modes that keep no state (raw, boolean by the absolute thresholds,
/// percent, Celsius, Fahrenheit); the counting modes need the port's state
/// ([`InputPort::frame`]) and give 0 here.
pub fn scale(mode: u8, normalized: u16) -> i16 {
    let boolean = u8::from(normalized <= THRESHOLD_FALSE);
    match mode & sensor_mode::MODE_MASK {
        sensor_mode::TRANSITION_COUNT | sensor_mode::PERIOD_COUNTER | sensor_mode::ANGLE_STEPS => 0,
        m => stateless_value(m, normalized, boolean).unwrap_or(0),
    }
}

/// `cInputCalcSensorValue`'s modes that depend only on the value (and the boolean).
fn stateless_value(mode: u8, v: u16, boolean: u8) -> Option<i16> {
    let v32 = u32::from(v);
    Some(match mode {
        sensor_mode::RAW => v as i16,
        sensor_mode::BOOLEAN => i16::from(boolean),
        // ((NewSensorRaw) * 100) / SENSOR_RESOLUTION
        sensor_mode::PCT_FULL_SCALE => (v32 * 100 / 1023) as i16,
        // ((ULONG)(NewSensorRaw * 900L) / SENSOR_RESOLUTION) - 200, stored in an SWORD.
        sensor_mode::CELSIUS => celsius(v),
        // The Celsius value in the SWORD, then ((180L * (ULONG)value) / 100L) + 320 in
        // unsigned 32-bit arithmetic, stored in the SWORD: below 0 °C the ULONG wraps.
        sensor_mode::FAHRENHEIT => {
            let c = celsius(v) as i32 as u32;
            (180u32.wrapping_mul(c) / 100).wrapping_add(320) as u16 as i16
        }
        _ => return None,
    })
}

fn celsius(v: u16) -> i16 {
    (u32::from(v) * 900 / 1023).wrapping_sub(200) as u16 as i16
}

/// One input port's IO map fields (`INPUTSTRUCT`) and the input module's own variables for it
/// (`VARSINPUT`).
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub struct InputPort {
    /// SensorType (the IO map's Type).
    pub sensor_type: u8,
    /// SensorMode (InputMode).
    pub mode: u8,
    /// ADRaw (RawValue).
    pub ad_raw: u16,
    /// SensorRaw (NormalizedValue).
    pub normalized: u16,
    /// SensorValue (ScaledValue).
    pub scaled: i16,
    /// SensorBoolean.
    pub boolean: u8,
    /// InvalidData's INVALID_DATA bit.
    pub invalid: bool,
    /// CustomZeroOffset (reached by IOMapWrite only).
    pub custom_zero: u16,
    /// CustomPctFullScale (reached by IOMapWrite only).
    pub custom_pct_full_scale: u8,
    /// OldSensorType: the type the module last set the port up for.
    pub old_type: u8,
    /// InvalidTimer, frames.
    pub invalid_timer: u16,
    /// InputDebounce.
    pub debounce: u8,
    /// EdgeCnt.
    pub edge_count: u8,
    /// LastAngle.
    pub last_angle: u8,
    /// SampleCnt.
    pub sample_count: u8,
    /// `IOMapInput.Colors[].CalibrationState`: 0 at power-on, SENSORCAL when a colour type is
    /// set up, SENSOROFF once the start-up finds no sensor.
    pub calibration_state: u8,
}

impl Default for InputPort {
    fn default() -> InputPort {
        InputPort::power_on()
    }
}

impl InputPort {
    /// The port as `cInputInit` leaves it: no sensor, raw mode, every value 0, the data
    /// invalid for INVALID_RELOAD_NORMAL frames.
    pub fn power_on() -> InputPort {
        InputPort {
            sensor_type: sensor_type::NO_SENSOR,
            mode: sensor_mode::RAW,
            ad_raw: 0,
            normalized: 0,
            scaled: 0,
            boolean: 0,
            invalid: true,
            custom_zero: 0,
            custom_pct_full_scale: 0,
            old_type: sensor_type::NO_SENSOR,
            invalid_timer: 20,
            debounce: 0,
            edge_count: 0,
            last_angle: 0,
            sample_count: 0,
            calibration_state: 0,
        }
    }

    /// `c_cmd.c` cCmdResetDevices, when a program starts or ends: no sensor, raw mode, the
    /// values 0, the data invalid (the module's own variables stay).
    pub fn reset_by_program(&mut self) {
        self.sensor_type = sensor_type::NO_SENSOR;
        self.mode = sensor_mode::RAW;
        self.ad_raw = 0;
        self.normalized = 0;
        self.scaled = 0;
        self.invalid = true;
    }

    /// Whether the port's readings are valid (InvalidData clear).
    pub fn valid(&self) -> bool {
        !self.invalid
    }

    /// `cInputCtrl`'s pass over the port in one 1 ms frame, `ad` the A/D value the AVR
    /// delivered last: a new type is set up (its counters cleared, the data invalid for its
    /// period); the invalid timer counts down; then, when the data are valid, the values are
    /// computed.
    pub fn frame(&mut self, ad: u16) {
        if self.sensor_type != self.old_type {
            self.debounce = 0;
            self.edge_count = 0;
            self.last_angle = 0;
            self.sample_count = 0;
            self.setup_type();
            self.invalid = true;
            self.old_type = self.sensor_type;
        } else if self.invalid_timer > 0 {
            // The colour sensor's start-up runs while the data are invalid.
            if colour_type(self.sensor_type) {
                self.calc(ad.min(RESOLUTION));
            }
            self.invalid_timer -= 1;
            if self.invalid_timer == 0 {
                self.invalid = false;
            }
        } else {
            // Set by the VM (a mode change): cleared by the module's next pass.
            self.invalid = false;
        }
        if !self.invalid {
            self.calc(ad.min(RESOLUTION));
        }
    }

    /// `cInputSetupType`'s timer and colour state for the new type. Leaving a colour type
    /// (COLORFULL, the single colours or COLOREXIT, not COLORNONE) for NO_SENSOR becomes
    /// COLOREXIT, with the colour period.
    fn setup_type(&mut self) {
        let leaving_colour = matches!(
            self.old_type,
            sensor_type::COLORFULL..=sensor_type::COLORBLUE | sensor_type::COLOREXIT
        ) && self.sensor_type == sensor_type::NO_SENSOR;
        if leaving_colour {
            self.sensor_type = sensor_type::COLOREXIT;
            self.invalid_timer = 400;
            return;
        }
        self.invalid_timer = invalid_period_frames(self.sensor_type);
        if (sensor_type::COLORFULL..=sensor_type::COLORNONE).contains(&self.sensor_type) {
            self.calibration_state = SENSOR_CAL;
        }
    }

    /// `cInputCalcSensorValues` for a colour type, with no colour sensor attached
    /// (`dInputCheckColorStatus` FALSE): SENSORCAL's first step of `cInputInitColorSensor`
    /// finds none and goes SENSOROFF, which holds the data invalid; COLOREXIT's gives up and
    /// sets NO_SENSOR.
    fn calc_colour(&mut self) {
        if self.sensor_type == sensor_type::COLOREXIT {
            self.sensor_type = sensor_type::NO_SENSOR;
            return;
        }
        if self.calibration_state == SENSOR_OFF {
            self.invalid_timer = 400;
            self.invalid = true;
        }
        // SENSORCAL: the exchange's first step, then the check fails. The calibrated state
        // (0), reached only after a sensor answered, would check too and fail the same way.
        self.calibration_state = SENSOR_OFF;
    }

    /// `cInputCalcSensorValues` for the port's type.
    fn calc(&mut self, ad: u16) {
        if colour_type(self.sensor_type) {
            self.calc_colour();
            return;
        }
        let value = match self.sensor_type {
            sensor_type::SWITCH | sensor_type::ANGLE => ad,
            sensor_type::TEMPERATURE => temperature(ad),
            sensor_type::CUSTOM => {
                full_scale(ad, self.custom_zero, self.custom_pct_full_scale, false)
            }
            t => match calibration(t) {
                Some((zero, pct)) => full_scale(ad, zero, pct, true),
                None => return,
            },
        };
        self.ad_raw = ad;
        self.value(value);
    }

    /// `cInputCalcSensorValue`: the boolean by the slope or the thresholds, then the mode.
    fn value(&mut self, new: u16) {
        let slope = u16::from(self.mode & sensor_mode::SLOPE_MASK);
        let present = if slope == 0 {
            if new > THRESHOLD_FALSE {
                0
            } else {
                u8::from(new < THRESHOLD_TRUE)
            }
        } else if new > RESOLUTION - slope {
            0
        } else if new < slope {
            1
        } else {
            let delta = i32::from(self.normalized) - i32::from(new);
            if delta < -i32::from(slope) {
                0
            } else if delta > i32::from(slope) {
                1
            } else {
                // Uninitialised in the firmware: the previous boolean (see the module notes).
                self.boolean
            }
        };
        self.normalized = new;
        let mode = self.mode & sensor_mode::MODE_MASK;
        match mode {
            sensor_mode::TRANSITION_COUNT => {
                if self.debounce > 0 {
                    self.debounce -= 1;
                } else if self.boolean != present {
                    self.debounce = DEBOUNCE_RELOAD;
                    self.scaled = self.scaled.wrapping_add(1);
                }
            }
            sensor_mode::PERIOD_COUNTER => {
                if self.debounce > 0 {
                    self.debounce -= 1;
                } else if self.boolean != present {
                    self.debounce = DEBOUNCE_RELOAD;
                    self.boolean = present;
                    self.edge_count = self.edge_count.wrapping_add(1);
                    if self.edge_count > 1 && present == 0 {
                        self.edge_count = 0;
                        self.scaled = self.scaled.wrapping_add(1);
                    }
                }
            }
            sensor_mode::ANGLE_STEPS => self.angle_step(new),
            m => {
                if let Some(v) = stateless_value(m, new, present) {
                    self.scaled = v;
                }
            }
        }
        self.boolean = present;
    }

    /// ANGLESTEPSMODE: the RCX rotation sensor's four levels, counted up or down as the level
    /// moves on, with the over-sampling at slow speed.
    fn angle_step(&mut self, new: u16) {
        let sample = ANGLE_LIMITS.iter().filter(|l| new >= **l).count() as u8;
        let slow = |port: &mut InputPort| {
            if port.sample_count >= ROT_SLOW_SPEED {
                port.sample_count = port.sample_count.wrapping_add(1);
                port.sample_count >= ROT_SLOW_SPEED + ROT_OV_SAMPLING
            } else {
                true
            }
        };
        let (up, down, rest) = match self.last_angle {
            0 => (1, 2, Some(0)),
            1 => (3, 0, None),
            2 => (0, 3, None),
            _ => (2, 1, Some(3)),
        };
        let guarded = rest.is_some();
        if sample == up && (!guarded || slow(self)) {
            self.scaled = self.scaled.wrapping_add(1);
            self.last_angle = sample;
        }
        if sample == down {
            self.scaled = self.scaled.wrapping_sub(1);
            self.last_angle = sample;
        }
        match rest {
            Some(r) if sample == r && self.sample_count < ROT_SLOW_SPEED => {
                self.sample_count += 1;
            }
            None => self.sample_count = 0,
            _ => {}
        }
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    fn settled(sensor_type: u8, mode: u8, ad: u16) -> InputPort {
        let mut p = InputPort::power_on();
        p.sensor_type = sensor_type;
        p.mode = mode;
        for _ in 0..=invalid_period_frames(sensor_type) {
            p.frame(ad);
        }
        p
    }

    #[test]
    fn the_temperature_table_gives_tenths_of_a_degree() {
        // c_input.c TempConvTable: entries 93 (A/D 290) = 700, 403 (A/D 600) = 210, 731 (A/D
        // 928) = -200; cInputCalcSensorValues adds 200 and scales by 1023 / 900.
        assert_eq!(temperature(290), 1023);
        assert_eq!(temperature(0), 1023, "below 290: 290's");
        assert_eq!(temperature(600), 466);
        assert_eq!(temperature(928), 0);
        assert_eq!(temperature(1023), 0, "above 928: 928's");
        // Entry 500 - 197 = 303 is 322: 522 * 1023 / 900 = 593; Celsius 593 * 900 / 1023 - 200.
        assert_eq!(temperature(500), 593);
        assert_eq!(scale(sensor_mode::CELSIUS, 593), 321);
        // The table falls as the A/D value rises (the NTC's resistance with temperature).
        assert!(TEMPERATURE_TENTHS_C.windows(2).all(|w| w[0] >= w[1]));
    }

    #[test]
    fn a_colour_type_without_a_sensor_never_gets_valid_data() {
        // c_input.c cInputSetupType COLORFULL: SENSORCAL, INVALID_RELOAD_COLOR; the next frame's
        // cInputInitColorSensor finds no sensor (d_input.r CHECKColorState: A/D above 50):
        // SENSOROFF, which reloads the timer every frame.
        let mut p = InputPort::power_on();
        p.sensor_type = sensor_type::COLORFULL;
        p.frame(1023);
        assert_eq!((p.calibration_state, p.invalid_timer), (SENSOR_CAL, 400));
        p.frame(1023);
        assert_eq!((p.calibration_state, p.invalid_timer), (SENSOR_OFF, 399));
        for _ in 0..1000 {
            p.frame(1023);
        }
        assert!(p.invalid);
        assert_eq!(p.invalid_timer, 399);
        // Leaving it: COLOREXIT, then NO_SENSOR, then COLOREXIT again, frame by frame.
        p.sensor_type = sensor_type::NO_SENSOR;
        let types: Vec<u8> = (0..4)
            .map(|_| {
                p.frame(1023);
                p.sensor_type
            })
            .collect();
        assert_eq!(types, [18, 0, 18, 0]);
        assert!(p.invalid);
        // COLORNONE is not among cInputSetupType's old types: leaving it is a plain NO_SENSOR.
        let mut p = InputPort::power_on();
        p.sensor_type = sensor_type::COLORNONE;
        p.frame(1023);
        p.sensor_type = sensor_type::NO_SENSOR;
        for _ in 0..=20 {
            p.frame(1023);
        }
        assert_eq!(p.sensor_type, sensor_type::NO_SENSOR);
        assert!(p.valid());
    }

    #[test]
    fn a_touch_sensor_released_reads_false_and_pressed_true() {
        // c_input.c cInputCalcSensorValue, absolute method: above THRESHOLD_FALSE (460) false,
        // below THRESHOLD_TRUE (562) true; SWITCH takes the A/D value as it is.
        let released = settled(sensor_type::SWITCH, sensor_mode::BOOLEAN, 1023);
        assert_eq!(
            (released.ad_raw, released.normalized, released.scaled),
            (1023, 1023, 0)
        );
        let pressed = settled(sensor_type::SWITCH, sensor_mode::BOOLEAN, 183);
        assert_eq!(pressed.scaled, 1);
        assert_eq!(
            settled(sensor_type::SWITCH, sensor_mode::BOOLEAN, 460).scaled,
            1
        );
        assert_eq!(
            settled(sensor_type::SWITCH, sensor_mode::BOOLEAN, 461).scaled,
            0
        );
    }

    #[test]
    fn the_data_stay_invalid_and_uncomputed_for_the_types_period() {
        let mut p = InputPort::power_on();
        p.sensor_type = sensor_type::LIGHT_ACTIVE;
        // Frame 1 sets the type up; 20 more count INVALID_RELOAD_NORMAL down.
        for _ in 0..20 {
            p.frame(500);
            assert!(p.invalid);
            assert_eq!(p.ad_raw, 0);
        }
        p.frame(500);
        assert!(!p.invalid);
        // (500 - 200) * 100 / 68 = 441, inverted: 1023 - 441 = 582.
        assert_eq!((p.ad_raw, p.normalized, p.scaled), (500, 582, 582));
    }

    #[test]
    fn fahrenheit_below_freezing_wraps_through_the_unsigned_long() {
        // 100 * 900 / 1023 - 200 = -113 °C-units; (180 * (ULONG)-113) / 100 + 320 as SWORD.
        assert_eq!(scale(sensor_mode::CELSIUS, 100), -113);
        assert_eq!(scale(sensor_mode::FAHRENHEIT, 100), 23709);
        // 600 * 900 / 1023 - 200 = 327; 180 * 327 / 100 + 320 = 908.
        assert_eq!(scale(sensor_mode::FAHRENHEIT, 600), 908);
    }

    #[test]
    fn an_rcx_rotation_sensor_counts_its_steps() {
        // ANGLESTEPSMODE: levels 0 (< 450), 1 (< 675), 2 (< 910), 3; 0→1→3→2→0 is four steps up.
        // At rest on level 0 the sample count reaches ROT_SLOW_SPEED (30): the first step up
        // then waits ROT_OV_SAMPLING (7) samples.
        let mut p = settled(sensor_type::ANGLE, sensor_mode::ANGLE_STEPS, 100);
        for _ in 0..40 {
            p.frame(100);
        }
        assert_eq!(p.sample_count, 30);
        for _ in 0..6 {
            p.frame(500);
        }
        assert_eq!(p.scaled, 0);
        p.frame(500);
        assert_eq!(p.scaled, 1);
        for ad in [950, 800, 100] {
            p.frame(ad);
        }
        assert_eq!(p.scaled, 4);
        // ... and 0→2 one down.
        p.frame(800);
        assert_eq!(p.scaled, 3);
    }
}
