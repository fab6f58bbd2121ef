//! The flight record the balancing programs write on the brick (`deploy.flight_recorder`,
//! [`crate::config::FLIGHT_FILE`]): its decoding, `flight.csv` and the figures a run's report
//! takes from it. The layout is in docs/flight-recorder.md; the writer is common.nxc's
//! `fr_log`/`task flight_recorder`.
//!
//! The file is a sequence of 256-byte blocks (one flash page each), each of
//! [`RECORDS_PER_BLOCK`] loops stored column by column, little-endian: a 16-byte header
//! (`"NXFR"`, version, template, records used, flags, period ms, block number, reserved), then the
//! columns tick (i32 ms), left and right encoders (i32 deg), pitch (f32 deg), pitch rate (f32
//! deg/s), gyro offset (f32 counts), raw gyro (u16 counts), battery (u16 mV), power (i8 %),
//! phase (u8).

use crate::control::deployed::Phase;
use crate::control::program::TemplateKind;

/// Bytes in a block: one flash page (`SECTORSIZE` in the firmware's d_loader.h).
pub const BLOCK_BYTES: usize = 256;
/// Loops per block.
pub const RECORDS_PER_BLOCK: usize = 8;
/// Bytes of one loop's record (the columns' widths).
pub const RECORD_BYTES: usize = 30;
/// A block's header, bytes.
pub const HEADER_BYTES: usize = 16;
/// The first four bytes of every block.
pub const MAGIC: [u8; 4] = *b"NXFR";

/// The loops a record file of `file_bytes` holds: whole blocks of [`RECORDS_PER_BLOCK`] (32
/// bytes a loop, the block's header shared).
pub fn capacity_loops(file_bytes: u32) -> usize {
    file_bytes as usize / BLOCK_BYTES * RECORDS_PER_BLOCK
}
/// The layout's version.
pub const VERSION: u8 = 1;

/// The template's number in a block's header.
pub fn template_code(kind: TemplateKind) -> u8 {
    match kind {
        TemplateKind::Seed => 0,
        TemplateKind::Htway => 1,
        TemplateKind::Servo => 2,
    }
}

/// One loop as the program saw it.
#[derive(Debug, Clone, PartialEq)]
pub struct FlightRecord {
    /// CurrentTick() at the loop's start, ms.
    pub tick_ms: i32,
    /// The gyro as the program read it (SensorHTGyro), counts.
    pub gyro_raw: u16,
    /// The left motor's rotation count, deg.
    pub enc_left_deg: i32,
    /// The right motor's rotation count, deg.
    pub enc_right_deg: i32,
    /// The power applied to both wheels, % (after the motor sign).
    pub power: i8,
    /// The battery, mV (the servo template's own reading each loop; the others' once a block).
    pub battery_mv: u16,
    /// The program's pitch estimate (its integrated gyro), deg.
    pub pitch_deg: f32,
    /// Its pitch rate, deg/s (gyro minus offset).
    pub pitch_rate_deg_s: f32,
    /// Its gyro offset estimate, counts.
    pub gyro_offset_counts: f32,
    /// Its phase.
    pub phase: Phase,
}

/// A decoded flight record file.
#[derive(Debug, Clone, PartialEq)]
pub struct FlightLog {
    /// The template that wrote it.
    pub template: TemplateKind,
    /// Its loop period as deployed, ms.
    pub period_ms: u16,
    /// One per loop.
    pub records: Vec<FlightRecord>,
    /// Whether the program closed it itself (a fall); otherwise it was stopped, and the loops
    /// of its last unwritten block (at most 15) are not in the file.
    pub closed_by_program: bool,
}

/// Why a flight record cannot be read.
#[derive(Debug, Clone, PartialEq, thiserror::Error)]
pub enum FlightError {
    /// A block does not start with the magic.
    #[error("block {block} of the flight record does not start with \"NXFR\" (not a flight record, or damaged)")]
    BadMagic {
        /// Which block (0-based).
        block: usize,
    },
    /// A block of another version or content.
    #[error("block {block} of the flight record is invalid: {why}")]
    BadBlock {
        /// Which block.
        block: usize,
        /// Why.
        why: String,
    },
    /// No block at all.
    #[error("the flight record is empty (the program logged no loop: did it balance?)")]
    Empty,
}

fn u16_at(b: &[u8], at: usize) -> u16 {
    u16::from_le_bytes([b[at], b[at + 1]])
}

fn i32_at(b: &[u8], at: usize) -> i32 {
    i32::from_le_bytes([b[at], b[at + 1], b[at + 2], b[at + 3]])
}

fn f32_at(b: &[u8], at: usize) -> f32 {
    f32::from_le_bytes([b[at], b[at + 1], b[at + 2], b[at + 3]])
}

/// Decodes the file's bytes. A trailing piece shorter than a block, and blocks that are all
/// 0x00 or 0xFF (never written), end it.
pub fn decode(bytes: &[u8]) -> Result<FlightLog, FlightError> {
    let n = RECORDS_PER_BLOCK;
    let mut records = Vec::new();
    let mut head: Option<(TemplateKind, u16)> = None;
    let mut closed = false;
    for (k, b) in bytes.chunks_exact(BLOCK_BYTES).enumerate() {
        if b.iter().all(|&x| x == 0) || b.iter().all(|&x| x == 0xFF) {
            break;
        }
        if b[..4] != MAGIC {
            return Err(FlightError::BadMagic { block: k });
        }
        let bad = |why: String| FlightError::BadBlock { block: k, why };
        if b[4] != VERSION {
            return Err(bad(format!(
                "version {} (this nxtbal reads {VERSION})",
                b[4]
            )));
        }
        let template = match b[5] {
            0 => TemplateKind::Seed,
            1 => TemplateKind::Htway,
            2 => TemplateKind::Servo,
            t => return Err(bad(format!("template {t} (0 seed, 1 htway, 2 servo)"))),
        };
        let count = usize::from(b[6]);
        if !(1..=n).contains(&count) {
            return Err(bad(format!("{count} records (1..={n})")));
        }
        let period_ms = u16_at(b, 8);
        let block_no = usize::from(u16_at(b, 10));
        if block_no != k % 65_536 {
            return Err(bad(format!("numbered {block_no} (a block missing?)")));
        }
        head.get_or_insert((template, period_ms));
        // Column offsets.
        let tick = HEADER_BYTES;
        let enc_l = tick + 4 * n;
        let enc_r = enc_l + 4 * n;
        let pitch = enc_r + 4 * n;
        let rate = pitch + 4 * n;
        let offset = rate + 4 * n;
        let gyro = offset + 4 * n;
        let battery = gyro + 2 * n;
        let power = battery + 2 * n;
        let phase = power + n;
        for i in 0..count {
            let phase = match b[phase + i] {
                0 => Phase::Calibrating,
                1 => Phase::Balancing,
                2 => Phase::Fallen,
                p => return Err(bad(format!("record {i} has phase {p} (0, 1 or 2)"))),
            };
            records.push(FlightRecord {
                tick_ms: i32_at(b, tick + 4 * i),
                gyro_raw: u16_at(b, gyro + 2 * i),
                enc_left_deg: i32_at(b, enc_l + 4 * i),
                enc_right_deg: i32_at(b, enc_r + 4 * i),
                power: b[power + i] as i8,
                battery_mv: u16_at(b, battery + 2 * i),
                pitch_deg: f32_at(b, pitch + 4 * i),
                pitch_rate_deg_s: f32_at(b, rate + 4 * i),
                gyro_offset_counts: f32_at(b, offset + 4 * i),
                phase,
            });
        }
        if b[7] & 1 != 0 {
            closed = true;
            break;
        }
    }
    let (template, period_ms) = head.ok_or(FlightError::Empty)?;
    Ok(FlightLog {
        template,
        period_ms,
        records,
        closed_by_program: closed,
    })
}

/// `flight.csv`'s header (docs/flight-recorder.md).
pub const CSV_HEADER: &str = "tick_ms,t_s,gyro_raw,enc_left_deg,enc_right_deg,power,battery_mv,\
pitch_deg,pitch_rate_deg_s,gyro_offset_counts,phase";

/// `flight.csv`: the header and one row per loop; `t_s` is from the first loop.
pub fn to_csv(log: &FlightLog) -> String {
    let mut out = String::from(CSV_HEADER);
    out.push('\n');
    let t0 = log.records.first().map_or(0, |r| r.tick_ms);
    for r in &log.records {
        out.push_str(&format!(
            "{},{:.3},{},{},{},{},{},{},{},{},{}\n",
            r.tick_ms,
            f64::from(r.tick_ms.wrapping_sub(t0)) / 1000.0,
            r.gyro_raw,
            r.enc_left_deg,
            r.enc_right_deg,
            r.power,
            r.battery_mv,
            r.pitch_deg,
            r.pitch_rate_deg_s,
            r.gyro_offset_counts,
            r.phase.name()
        ));
    }
    out
}

/// The figures a run's report takes from the flight record.
#[derive(Debug, Clone, PartialEq, serde::Serialize)]
pub struct FlightSummary {
    /// Loops recorded.
    pub loops: usize,
    /// Mean time between loops, from the ticks, ms.
    pub loop_period_ms: f64,
    /// The longest, ms.
    pub loop_period_max_ms: f64,
    /// RMS of the program's own pitch estimate about its mean over the loops, deg: the wobble.
    /// The estimate starts at 0 where the program calibrates, so a robot that stood tilted
    /// then reads that tilt, less, as a constant lean the mean removes.
    pub rms_pitch_deg: f64,
    /// The largest |power|, %.
    pub max_power: i32,
    /// Share of loops at full power (|power| = 100).
    pub saturated_share: f64,
    /// The phase of the last loop.
    pub phase: Phase,
    /// When the program's final run at full power began, s after the first loop, if it fell.
    pub fell_at_s: Option<f64>,
}

/// The summary of a decoded record (None: no loop).
pub fn summarize(log: &FlightLog) -> Option<FlightSummary> {
    let r = &log.records;
    let first = r.first()?;
    let last = r.last()?;
    let gaps: Vec<f64> = r
        .windows(2)
        .map(|w| f64::from(w[1].tick_ms.wrapping_sub(w[0].tick_ms)))
        .collect();
    let mean = if gaps.is_empty() {
        f64::from(log.period_ms)
    } else {
        gaps.iter().sum::<f64>() / gaps.len() as f64
    };
    let n = r.len() as f64;
    let mean_pitch = r.iter().map(|x| f64::from(x.pitch_deg)).sum::<f64>() / n;
    let ms = r
        .iter()
        .map(|x| (f64::from(x.pitch_deg) - mean_pitch).powi(2))
        .sum::<f64>()
        / n;
    let saturated = r.iter().filter(|x| x.power.unsigned_abs() >= 100).count();
    let fell_at_s = (last.phase == Phase::Fallen).then(|| {
        let k = r
            .iter()
            .rposition(|x| x.power.unsigned_abs() < 100)
            .map_or(0, |k| (k + 1).min(r.len() - 1));
        f64::from(r[k].tick_ms.wrapping_sub(first.tick_ms)) / 1000.0
    });
    Some(FlightSummary {
        loops: r.len(),
        loop_period_ms: mean,
        loop_period_max_ms: gaps.iter().copied().fold(mean, f64::max),
        rms_pitch_deg: ms.sqrt(),
        max_power: r
            .iter()
            .map(|x| i32::from(x.power).abs())
            .max()
            .unwrap_or(0),
        saturated_share: saturated as f64 / r.len() as f64,
        phase: last.phase,
        fell_at_s,
    })
}

/// The flight recorder's file on the brick (`deploy.flight_recorder`).
pub const FLIGHT_FILE: &str = "nxtbal_flight.dat";

#[cfg(test)]
mod tests {
    use super::*;

    /// A hand-made row: tick, gyro, encoders, power, battery, pitch, phase.
    type Row = (i32, u16, i32, i32, i8, u16, f32, u8);

    /// A block as common.nxc's flatten lays it out, by hand.
    fn block(no: u16, count: u8, flags: u8, rows: &[Row]) -> Vec<u8> {
        let n = RECORDS_PER_BLOCK;
        let mut b = Vec::new();
        b.extend_from_slice(b"NXFR");
        b.extend_from_slice(&[1, 2, count, flags]);
        b.extend_from_slice(&4u16.to_le_bytes());
        b.extend_from_slice(&no.to_le_bytes());
        b.extend_from_slice(&[0; 4]);
        let col = |b: &mut Vec<u8>, f: &dyn Fn(usize) -> Vec<u8>, width: usize| {
            for i in 0..n {
                if i < rows.len() {
                    b.extend(f(i));
                } else {
                    b.extend(std::iter::repeat_n(0xAA, width));
                }
            }
        };
        col(&mut b, &|i| rows[i].0.to_le_bytes().to_vec(), 4);
        col(&mut b, &|i| rows[i].2.to_le_bytes().to_vec(), 4);
        col(&mut b, &|i| rows[i].3.to_le_bytes().to_vec(), 4);
        col(&mut b, &|i| rows[i].6.to_le_bytes().to_vec(), 4);
        col(&mut b, &|i| (rows[i].6 * 10.0).to_le_bytes().to_vec(), 4);
        col(&mut b, &|_| 600.5f32.to_le_bytes().to_vec(), 4);
        col(&mut b, &|i| rows[i].1.to_le_bytes().to_vec(), 2);
        col(&mut b, &|i| rows[i].5.to_le_bytes().to_vec(), 2);
        col(&mut b, &|i| vec![rows[i].4 as u8], 1);
        col(&mut b, &|i| vec![rows[i].7], 1);
        assert_eq!(b.len(), BLOCK_BYTES);
        b
    }

    fn rows(t0: i32, k: usize) -> Vec<Row> {
        (0..k)
            .map(|i| {
                let i32i = i as i32;
                (
                    t0 + 4 * i32i,
                    600 + i as u16,
                    -i32i,
                    i32i,
                    -(i as i8) * 10,
                    8200,
                    0.5 * i as f32,
                    1,
                )
            })
            .collect()
    }

    #[test]
    fn decodes_hand_made_blocks_column_by_column() {
        assert_eq!(HEADER_BYTES + RECORDS_PER_BLOCK * RECORD_BYTES, BLOCK_BYTES);
        let mut bytes = block(0, 8, 0, &rows(1000, 8));
        let mut last = rows(1032, 3);
        last[2].4 = -100;
        last[2].7 = 2;
        bytes.extend(block(1, 3, 1, &last));
        // What a full file holds past the close: nothing is read after the last block.
        bytes.extend(block(2, 8, 0, &rows(0, 8)));
        let log = decode(&bytes).unwrap();
        assert_eq!(log.template, TemplateKind::Servo);
        assert_eq!(log.period_ms, 4);
        assert!(log.closed_by_program);
        assert_eq!(log.records.len(), 11);
        let r = &log.records[9];
        assert_eq!(r.tick_ms, 1036);
        assert_eq!(r.gyro_raw, 601);
        assert_eq!((r.enc_left_deg, r.enc_right_deg), (-1, 1));
        assert_eq!(r.power, -10);
        assert_eq!(r.battery_mv, 8200);
        assert_eq!(r.pitch_deg, 0.5);
        assert_eq!(r.pitch_rate_deg_s, 5.0);
        assert_eq!(r.gyro_offset_counts, 600.5);
        assert_eq!(r.phase, Phase::Balancing);
        assert_eq!(log.records[10].phase, Phase::Fallen);
        let s = summarize(&log).unwrap();
        assert_eq!(s.loops, 11);
        assert!((s.loop_period_ms - 4.0).abs() < 1e-12);
        assert_eq!(s.max_power, 100);
        assert_eq!(s.phase, Phase::Fallen);
        assert_eq!(s.fell_at_s, Some(0.040));
        let csv = to_csv(&log);
        assert_eq!(csv.lines().count(), 12);
        assert!(csv.starts_with(CSV_HEADER));
        assert_eq!(
            csv.lines().nth(10).unwrap(),
            "1036,0.036,601,-1,1,-10,8200,0.5,5,600.5,balancing"
        );
    }

    #[test]
    fn a_stopped_program_leaves_whole_blocks_and_bad_bytes_are_named() {
        let mut bytes = block(0, 8, 0, &rows(0, 8));
        bytes.extend(block(1, 8, 0, &rows(32, 8)));
        bytes.extend([0xFF; 100]); // a trailing piece is ignored
        let log = decode(&bytes).unwrap();
        assert_eq!(log.records.len(), 16);
        assert!(!log.closed_by_program);
        assert_eq!(summarize(&log).unwrap().fell_at_s, None);
        assert_eq!(decode(&[]), Err(FlightError::Empty));
        assert_eq!(decode(&[0xFF; 256]), Err(FlightError::Empty));
        let mut bad = bytes.clone();
        bad[256] = b'X';
        assert_eq!(decode(&bad), Err(FlightError::BadMagic { block: 1 }));
        let mut skipped = block(0, 8, 0, &rows(0, 8));
        skipped.extend(block(2, 8, 0, &rows(32, 8)));
        assert!(matches!(
            decode(&skipped),
            Err(FlightError::BadBlock { block: 1, .. })
        ));
        let mut phase = block(0, 8, 0, &rows(0, 8));
        phase[255] = 7;
        assert!(decode(&phase).unwrap_err().to_string().contains("phase 7"));
    }
}
