//! The sound module as LEGO firmware 1.29 runs it (`c_sound.c` cSoundCtrl, once a 1 ms frame),
//! over its IO map (`c_sound.iom` IOMAPSOUND). Nothing is heard: the state machine only keeps
//! the fields a program reads (State, Flags) as the brick would have them.
//!
//! - A program (SoundPlayTone, SoundPlayFile, IOMapWrite) fills the map and sets
//!   `SOUND_UPDATE` in Flags; the next frame takes it: a tone sets State `SOUND_FREQ`, a file
//!   that is on the flash and has a sound or melody header `SOUND_BUSY`; both set
//!   `SOUND_RUNNING` while they play. A new update replaces what plays (the file is closed, the
//!   tone restarted).
//! - A sound file that is not on the flash: cSoundCtrl's FINDFIRST fails and it only clears
//!   `SOUND_UPDATE`; what played goes on.
//! - A tone ends when the driver reports it ready (`d_sound.c` SoundFreq: `ToneCycles =
//!   Freq·ms/1000 − 1` periods, ready once fewer than `Freq·2/1000 + 1` are left, so about
//!   2 ms before its end); a looped tone (`SOUND_LOOP`) starts again.
//! - Writing `SOUND_STOP` into State stops it: State `SOUND_IDLE`, `SOUND_RUNNING` cleared.

/// sizeof(IOMAPSOUND): Freq, Duration, SampleRate (UWORDs), SoundFilename (20 bytes), Flags,
/// State, Mode, Volume (UBYTEs).
pub const SIZE: usize = 30;

/// IOMAPSOUND's field offsets (`c_sound.iom`).
#[allow(missing_docs)]
pub mod offset {
    pub const FREQ: usize = 0;
    pub const DURATION: usize = 2;
    pub const SAMPLE_RATE: usize = 4;
    pub const FILENAME: usize = 6;
    pub const FLAGS: usize = 26;
    pub const STATE: usize = 27;
    pub const MODE: usize = 28;
    pub const VOLUME: usize = 29;
}

/// Flags: make the changes take effect.
pub const UPDATE: u8 = 0x01;
/// Flags: a tone or file is playing.
pub const RUNNING: u8 = 0x02;
/// State: idle.
pub const IDLE: u8 = 0x00;
/// State: playing a file.
pub const BUSY: u8 = 0x02;
/// State: playing a tone.
pub const FREQ: u8 = 0x03;
/// State: stop now (written by a program).
pub const STOP: u8 = 0x04;
/// Mode: play once.
pub const ONCE: u8 = 0x00;
/// Mode: loop.
pub const LOOP: u8 = 0x01;
/// Mode: a tone.
pub const TONE: u8 = 0x02;
/// The loudest volume step (`d_sound.h` SOUNDVOLUMESTEPS); cSoundInit starts at it.
pub const VOLUME_STEPS: u8 = 4;

/// `d_sound.h`: the shortest tone, ms, and the tone frequency range, Hz.
const DURATION_MIN: u32 = 10;
/// `modules.h` FILEFORMAT_SOUND / _COMPRESSED (the high byte) and FILEFORMAT_MELODY.
const FORMAT_SOUND: u16 = 0x0100;
const FORMAT_MELODY: u16 = 0x0600;
/// `modules.h` FILEHEADER_LENGTH.
const HEADER: usize = 8;

/// The sound module: its IO map and when what plays ends.
#[derive(Debug, Clone)]
pub struct Sound {
    /// The IO map, as a program reads and writes it.
    pub map: [u8; SIZE],
    /// The frame at which the driver reports the tone or file done (None: nothing plays).
    ends_at_ms: Option<u32>,
    /// How long one pass of what plays takes, ms (for a loop).
    period_ms: u32,
}

impl Default for Sound {
    fn default() -> Self {
        Sound::new()
    }
}

impl Sound {
    /// The module as cSoundInit leaves it: idle, mode ONCE, volume 4, no file.
    pub fn new() -> Sound {
        let mut map = [0; SIZE];
        map[offset::VOLUME] = VOLUME_STEPS;
        Sound {
            map,
            ends_at_ms: None,
            period_ms: 0,
        }
    }

    fn word(&self, at: usize) -> u16 {
        u16::from_le_bytes([self.map[at], self.map[at + 1]])
    }

    fn set_word(&mut self, at: usize, v: u16) {
        self.map[at..at + 2].copy_from_slice(&v.to_le_bytes());
    }

    /// The file name in the map (up to its NUL).
    pub fn filename(&self) -> String {
        let f = &self.map[offset::FILENAME..offset::FILENAME + 20];
        let end = f.iter().position(|&b| b == 0).unwrap_or(f.len());
        String::from_utf8_lossy(&f[..end]).into_owned()
    }

    /// `c_cmd.c` cCmdWrapSoundPlayTone: Freq, Duration, Volume (capped at 4), Mode TONE (|
    /// LOOP), SOUND_UPDATE.
    pub fn request_tone(&mut self, frequency_hz: u16, duration_ms: u16, looped: bool, vol: u8) {
        self.set_word(offset::FREQ, frequency_hz);
        self.set_word(offset::DURATION, duration_ms);
        self.map[offset::VOLUME] = vol.min(VOLUME_STEPS);
        self.map[offset::FLAGS] |= UPDATE;
        self.map[offset::MODE] = if looped { TONE | LOOP } else { TONE };
    }

    /// `c_cmd.c` cCmdWrapSoundPlayFile: the name (strncpy of 19 characters), Mode LOOP or
    /// ONCE, Volume (capped at 4), SampleRate 0 (the file's own), SOUND_UPDATE.
    pub fn request_file(&mut self, name: &str, looped: bool, vol: u8) {
        let field = &mut self.map[offset::FILENAME..offset::FILENAME + 20];
        let bytes = name.as_bytes();
        let n = bytes.len().min(19);
        // strncpy pads with NULs up to its count (19); the 20th byte is left as it was.
        field[..19].fill(0);
        field[..n].copy_from_slice(&bytes[..n]);
        self.map[offset::MODE] = if looped { LOOP } else { ONCE };
        self.map[offset::VOLUME] = vol.min(VOLUME_STEPS);
        self.set_word(offset::SAMPLE_RATE, 0);
        self.map[offset::FLAGS] |= UPDATE;
    }

    /// cSoundCtrl at frame `tick_ms`; `file` gives a flash file's contents by name.
    pub fn ctrl<'f>(&mut self, tick_ms: u32, file: impl Fn(&str) -> Option<&'f [u8]>) {
        let flags = self.map[offset::FLAGS];
        let mode = self.map[offset::MODE];
        if flags & UPDATE != 0 {
            self.map[offset::FLAGS] &= !UPDATE;
            if mode & TONE != 0 {
                self.start_tone(tick_ms);
                self.map[offset::STATE] = FREQ;
            } else if let Some(bytes) = file(&self.filename()) {
                // The file was found: what played stops, the file's header decides.
                self.map[offset::FLAGS] &= !RUNNING;
                self.ends_at_ms = None;
                if let Some(ms) = file_ms(bytes, self.word(offset::SAMPLE_RATE)) {
                    self.set_word(offset::SAMPLE_RATE, 0);
                    self.period_ms = ms;
                    self.ends_at_ms = Some(tick_ms.wrapping_add(ms));
                    self.map[offset::STATE] = BUSY;
                }
            }
        }
        match self.map[offset::STATE] {
            FREQ | BUSY => {
                self.map[offset::FLAGS] |= RUNNING;
                let done = self
                    .ends_at_ms
                    .is_none_or(|end| tick_ms.wrapping_sub(end) < u32::MAX / 2);
                if done {
                    if self.map[offset::MODE] & LOOP != 0 {
                        if self.map[offset::STATE] == FREQ {
                            self.start_tone(tick_ms);
                        } else {
                            self.ends_at_ms = Some(tick_ms.wrapping_add(self.period_ms.max(1)));
                        }
                    } else {
                        self.stop();
                    }
                }
            }
            STOP => self.stop(),
            _ => {}
        }
    }

    fn stop(&mut self) {
        self.map[offset::FLAGS] &= !RUNNING;
        self.map[offset::STATE] = IDLE;
        self.ends_at_ms = None;
    }

    /// `d_sound.c` SoundFreq: at least DURATION_MIN ms; ready once fewer than
    /// `Freq·2/1000 + 1` of its `Freq·ms/1000 − 1` periods are left (a frequency of 0 is a
    /// silent 1000 Hz; others are clamped to 220..=14080 Hz).
    fn start_tone(&mut self, tick_ms: u32) {
        let ms = u32::from(self.word(offset::DURATION)).max(DURATION_MIN);
        let f = match u32::from(self.word(offset::FREQ)) {
            0 => 1000,
            f => f.clamp(220, 14_080),
        };
        let cycles = (f * ms / 1000).saturating_sub(1);
        let ready = f * 2 / 1000 + 1;
        // Periods played until fewer than `ready` are left, in whole ms (at least one frame).
        let played = cycles.saturating_sub(ready) + 1;
        let ready_ms = (played * 1000).div_ceil(f).max(1);
        self.period_ms = ready_ms;
        self.ends_at_ms = Some(tick_ms.wrapping_add(ready_ms));
    }
}

/// How long a sound or melody file plays, ms, from its header (`c_sound.c` cSoundCtrl): a
/// sound file (FILEFORMAT_SOUND, compressed or not) plays its data length at its sample rate
/// (or `rate`, when the program set one); a melody file its (Hz, ms) pairs. Any other header:
/// None (cSoundCtrl closes the file and plays nothing).
fn file_ms(bytes: &[u8], rate: u16) -> Option<u32> {
    if bytes.len() < HEADER {
        return None;
    }
    let be = |i: usize| u32::from(u16::from_be_bytes([bytes[i], bytes[i + 1]]));
    let format = be(0) as u16;
    let body = &bytes[HEADER..];
    if format & 0xFF00 == FORMAT_SOUND {
        let rate = if rate != 0 { u32::from(rate) } else { be(4) };
        // A compressed file holds two 4-bit samples a byte.
        let samples = body.len() as u32 * if format & 0xFF == 1 { 2 } else { 1 };
        Some((samples * 1000).checked_div(rate).unwrap_or(0).max(1))
    } else if format == FORMAT_MELODY {
        let ms = body
            .chunks_exact(4)
            .map(|c| u32::from(u16::from_be_bytes([c[2], c[3]])).max(DURATION_MIN))
            .sum::<u32>();
        Some(ms.max(1))
    } else {
        None
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    fn run(s: &mut Sound, from: u32, to: u32) {
        for t in from..to {
            s.ctrl(t, |_| None);
        }
    }

    #[test]
    fn a_tone_plays_for_its_duration_less_the_drivers_ready_margin() {
        // d_sound.c SoundFreq at 1000 Hz, 100 ms: 99 periods, ready below 3 left: 97 ms.
        let mut s = Sound::new();
        s.request_tone(1000, 100, false, 3);
        assert_eq!(s.map[offset::FLAGS], UPDATE);
        run(&mut s, 0, 1);
        assert_eq!(s.map[offset::STATE], FREQ);
        assert_eq!(s.map[offset::FLAGS], RUNNING);
        run(&mut s, 1, 97);
        assert_eq!(s.map[offset::STATE], FREQ);
        run(&mut s, 97, 98);
        assert_eq!(s.map[offset::STATE], IDLE);
        assert_eq!(s.map[offset::FLAGS], 0);
    }

    #[test]
    fn a_new_tone_replaces_the_one_playing_and_stop_ends_it() {
        let mut s = Sound::new();
        s.request_tone(440, 1000, false, 4);
        run(&mut s, 0, 50);
        s.request_tone(880, 1000, false, 4);
        run(&mut s, 50, 900);
        assert_eq!(s.map[offset::STATE], FREQ, "the second tone still plays");
        s.map[offset::STATE] = STOP;
        run(&mut s, 900, 901);
        assert_eq!((s.map[offset::STATE], s.map[offset::FLAGS]), (IDLE, 0));
    }

    #[test]
    fn a_missing_file_clears_the_update_and_leaves_what_plays() {
        let mut s = Sound::new();
        s.request_tone(440, 500, false, 4);
        run(&mut s, 0, 10);
        s.request_file("none.rso", false, 2);
        run(&mut s, 10, 11);
        assert_eq!(s.map[offset::STATE], FREQ);
        assert_eq!(s.map[offset::FLAGS], RUNNING);
        assert_eq!(s.filename(), "none.rso");
    }

    #[test]
    fn a_sound_file_on_the_flash_plays_its_length_at_its_rate() {
        let mut rso = vec![0x01, 0x00, 0x00, 0x64, 0x1F, 0x40, 0, 0];
        rso.extend([0x80; 800]); // 800 samples at 8000 Hz: 100 ms
        let mut s = Sound::new();
        s.request_file("a.rso", false, 4);
        let f = |n: &str| (n == "a.rso").then_some(rso.as_slice());
        s.ctrl(0, f);
        assert_eq!(s.map[offset::STATE], BUSY);
        for t in 1..100 {
            s.ctrl(t, f);
        }
        assert_eq!(s.map[offset::STATE], BUSY);
        s.ctrl(100, f);
        assert_eq!(s.map[offset::STATE], IDLE);
    }
}
