//! Plausibility limits on what a brick measures, in one place: what an NXT's motor, battery and
//! HiTechnic gyro can report at all. A brick (or a link, or a fake brick) that reports past them
//! is lying or broken, and `motor-test`, `gyro-idle` and `calibrate` then refuse to store what
//! they measured (`--write-config`), naming the value and its limit; the CSV they captured is
//! kept.
//!
//! The limits are wide on purpose: they catch garbage (an encoder that jumps millions of
//! degrees, a 65,535 mV battery, a gyro port with nothing plugged in), not a motor a little
//! faster than the rest.

/// The fastest an NXT motor can turn, deg/s: unloaded at full power it turns about 170 rpm
/// (1,020 deg/s) on 9 V (Philippe Hurbain's published NXT motor measurements), so at most about
/// 1,190 deg/s at [`MAX_BATTERY_MV`]; 1,500 leaves 25 % for a motor that runs free.
pub const MAX_MOTOR_SPEED_DEG_S: f64 = 1500.0;

/// Encoder counts (1 deg each) a step between two samples may exceed [`MAX_MOTOR_SPEED_DEG_S`]
/// times their interval by: one count of quantisation at each end.
pub const ENCODER_SLACK_DEG: f64 = 2.0;

/// Time a step's interval is widened by, s: the host stamps a sample when it asks, the brick
/// reads the encoder when the request arrives, and the two differ by the link's jitter (a few ms
/// on USB, tens on Bluetooth), so a step may span more time than its stamps say.
pub const LINK_JITTER_S: f64 = 0.05;

/// The lowest battery level an NXT reports while it runs, mV: its 6 AA cells (or the 7.4 V
/// rechargeable pack) are flat long before 3 V, and the brick switches itself off.
pub const MIN_BATTERY_MV: u16 = 3000;

/// The highest battery level an NXT can report, mV: six fresh alkaline AA cells give about
/// 6 × 1.6 = 9.6 V, a mains adapter on the rechargeable pack's socket about 10 V.
pub const MAX_BATTERY_MV: u16 = 10_500;

/// The gyro's readings are the brick's 10-bit A/D conversion: 0..=1023. A reading at either
/// rail is not a rate: the sensor is saturated, or nothing analog is plugged into the port (an
/// open input is pulled up to 1023), so a plausible reading at rest is strictly inside.
pub const GYRO_ADC_MAX: u16 = 1023;

/// A measurement past its limit.
#[derive(Debug, Clone, PartialEq, thiserror::Error)]
pub enum Implausible {
    /// An encoder step between two samples faster than any NXT motor turns.
    #[error(
        "the encoder moved {step_deg} deg in {interval_ms:.1} ms at t = {t_s:.3} s ({speed_deg_s:.0} deg/s): \
         an NXT motor turns at most {MAX_MOTOR_SPEED_DEG_S} deg/s, so in that time it moves at most \
         {limit_deg:.0} deg (with {} ms for the link's jitter and {ENCODER_SLACK_DEG} deg for the \
         encoder's counts)",
        LINK_JITTER_S * 1000.0
    )]
    EncoderStep {
        /// When the second sample was taken, s.
        t_s: f64,
        /// The step, deg.
        step_deg: f64,
        /// The samples' interval, ms.
        interval_ms: f64,
        /// The step over the interval, deg/s.
        speed_deg_s: f64,
        /// The largest step plausible in that interval, deg.
        limit_deg: f64,
    },
    /// A battery level no NXT reports.
    #[error(
        "the brick reports a battery of {battery_mv} mV: an NXT's battery reads \
         {MIN_BATTERY_MV}..={MAX_BATTERY_MV} mV"
    )]
    Battery {
        /// What the brick reported, mV.
        battery_mv: u16,
    },
    /// A speed faster than any NXT motor turns.
    #[error("{what} is {speed_deg_s:.0} deg/s: an NXT motor turns at most {MAX_MOTOR_SPEED_DEG_S} deg/s")]
    Speed {
        /// Which speed (a config key, or what the fit calls it).
        what: String,
        /// Its value, deg/s.
        speed_deg_s: f64,
    },
    /// A gyro reading at or past the A/D converter's rails.
    #[error(
        "gyro reading {index} (t = {t_s:.3} s) is {raw_counts} counts: a gyro at rest reads \
         1..={} (0 and {GYRO_ADC_MAX} are the 10-bit A/D converter's rails; a port with nothing \
         plugged in reads {GYRO_ADC_MAX})",
        GYRO_ADC_MAX - 1
    )]
    GyroReading {
        /// 0-based index of the reading.
        index: usize,
        /// When it was taken, s.
        t_s: f64,
        /// The reading, counts.
        raw_counts: u16,
    },
    /// A gyro offset at or past the A/D converter's rails.
    #[error(
        "the gyro offset is {offset_counts:.2} counts: a gyro at rest reads 1..={} (0 and \
         {GYRO_ADC_MAX} are the 10-bit A/D converter's rails; a port with nothing plugged in \
         reads {GYRO_ADC_MAX})",
        GYRO_ADC_MAX - 1
    )]
    GyroOffset {
        /// The offset, counts.
        offset_counts: f64,
    },
}

/// Checks a battery level the brick reported.
pub fn battery(battery_mv: u16) -> Result<(), Implausible> {
    if (MIN_BATTERY_MV..=MAX_BATTERY_MV).contains(&battery_mv) {
        Ok(())
    } else {
        Err(Implausible::Battery { battery_mv })
    }
}

/// Every encoder step is also judged over this span (from each sample to the first one at
/// least this much later), where [`LINK_JITTER_S`] is a tenth of the time: the steps of one
/// sample period may each pass while the motor turns faster than any NXT motor on average.
pub const SPEED_WINDOW_S: f64 = 0.5;

/// Checks an encoder record, `(t_s, rotation_deg)` in time order: the rotation between any
/// two samples at most [`MAX_MOTOR_SPEED_DEG_S`] times their interval (plus [`LINK_JITTER_S`])
/// plus [`ENCODER_SLACK_DEG`]. Checked for neighbours (92 deg for a 10 ms sample, where the
/// garbage this catches is millions) and for each sample and the first one
/// [`SPEED_WINDOW_S`] later (827 deg in 0.5 s: 1,650 deg/s). Times that go backwards count as
/// interval 0.
pub fn encoder(samples: impl IntoIterator<Item = (f64, f64)>) -> Result<(), Implausible> {
    let samples: Vec<(f64, f64)> = samples.into_iter().collect();
    let check = |(t0, r0): (f64, f64), (t_s, rotation_deg): (f64, f64)| {
        let interval_s = (t_s - t0).max(0.0);
        let step_deg = (rotation_deg - r0).abs();
        let limit_deg = MAX_MOTOR_SPEED_DEG_S * (interval_s + LINK_JITTER_S) + ENCODER_SLACK_DEG;
        // NaN (a broken record) is refused too.
        if step_deg <= limit_deg {
            return Ok(());
        }
        Err(Implausible::EncoderStep {
            t_s,
            step_deg,
            interval_ms: interval_s * 1000.0,
            speed_deg_s: if interval_s > 0.0 {
                step_deg / interval_s
            } else {
                f64::INFINITY
            },
            limit_deg,
        })
    };
    for w in samples.windows(2) {
        check(w[0], w[1])?;
    }
    let mut j = 0;
    for (i, &from) in samples.iter().enumerate() {
        j = j.max(i + 1);
        while j < samples.len() && samples[j].0 - from.0 < SPEED_WINDOW_S {
            j += 1;
        }
        match samples.get(j) {
            Some(&to) => check(from, to)?,
            None => break,
        }
    }
    Ok(())
}

/// Checks a speed (`what`: the key or quantity it is, for the message).
pub fn speed(what: &str, speed_deg_s: f64) -> Result<(), Implausible> {
    if speed_deg_s.abs() <= MAX_MOTOR_SPEED_DEG_S {
        Ok(())
    } else {
        Err(Implausible::Speed {
            what: what.into(),
            speed_deg_s,
        })
    }
}

/// Checks a gyro record, `(t_s, raw_counts)`: every reading strictly inside the A/D rails.
pub fn gyro(readings: impl IntoIterator<Item = (f64, u16)>) -> Result<(), Implausible> {
    for (index, (t_s, raw_counts)) in readings.into_iter().enumerate() {
        if raw_counts == 0 || raw_counts >= GYRO_ADC_MAX {
            return Err(Implausible::GyroReading {
                index,
                t_s,
                raw_counts,
            });
        }
    }
    Ok(())
}

/// Checks a gyro offset (a mean of readings): strictly inside the A/D rails.
pub fn gyro_offset(offset_counts: f64) -> Result<(), Implausible> {
    // Readings at most one count apart (HTWay's rule) all at 1022 average to 1022 at most.
    if offset_counts >= 1.0 && offset_counts <= f64::from(GYRO_ADC_MAX - 1) {
        Ok(())
    } else {
        Err(Implausible::GyroOffset { offset_counts })
    }
}

/// Checks what a motor test captured: the battery it read (0: not read) and the encoder.
pub fn motor_capture(capture: &super::motor_test::MotorCapture) -> Result<(), Implausible> {
    if capture.battery_mv != 0 {
        battery(capture.battery_mv)?;
    }
    encoder(capture.records.iter().map(|r| (r.t_s, r.rotation_deg)))
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn an_nxt_motor_at_full_speed_passes_and_garbage_does_not() {
        // 1,190 deg/s (170 rpm at 10.5 V) sampled every 10 ms: 11.9 deg a step, quantised.
        let real = (0..500).map(|k| (k as f64 * 0.01, (k as f64 * 11.9).round()));
        assert_eq!(encoder(real), Ok(()));
        // A late sample moves further, and is judged by its own interval.
        assert_eq!(encoder([(0.0, 0.0), (0.5, 795.0)]), Ok(()));
        // 10 ms: 1,500 deg/s over 10 + 50 ms of jitter, and 2 counts, is 92 deg; one more is not.
        assert_eq!(encoder([(0.0, 0.0), (0.01, 92.0)]), Ok(()));
        let e = encoder([(0.0, 0.0), (0.01, 93.0)]).unwrap_err();
        match &e {
            Implausible::EncoderStep {
                step_deg,
                limit_deg,
                speed_deg_s,
                ..
            } => {
                assert_eq!(*step_deg, 93.0);
                assert!((limit_deg - 92.0).abs() < 1e-9);
                assert!((speed_deg_s - 9300.0).abs() < 1e-6);
            }
            other => panic!("{other:?}"),
        }
        // The attack's garbage: 2,591,364,403 deg/s from counts that jump.
        let e = encoder([(0.0, 0.0), (0.01, 25_913_644.03)]).unwrap_err();
        let msg = e.to_string();
        assert!(
            msg.contains("25913644.03 deg") && msg.contains("at most 1500 deg/s"),
            "{msg}"
        );
        assert!(encoder([(0.0, 0.0), (0.01, f64::NAN)]).is_err());
        // Steps that pass one by one, but 1,800 deg/s for a second, do not.
        let fast = (0..100).map(|k| (k as f64 * 0.01, k as f64 * 18.0));
        let msg = encoder(fast).unwrap_err().to_string();
        assert!(msg.contains("in 500.0 ms"), "{msg}");
        // Two samples stamped at one time, or out of order, get the jitter and the slack only.
        assert!(encoder([(0.0, 0.0), (0.0, 77.0)]).is_ok());
        assert!(encoder([(0.1, 0.0), (0.0, 78.0)]).is_err());
    }

    #[test]
    fn battery_speed_and_gyro_limits() {
        for mv in [3000, 7400, 9000, 10_500] {
            assert_eq!(battery(mv), Ok(()));
        }
        let msg = battery(65_535).unwrap_err().to_string();
        assert!(
            msg.contains("65535 mV") && msg.contains("3000..=10500 mV"),
            "{msg}"
        );
        assert!(battery(2999).is_err() && battery(10_501).is_err());
        assert_eq!(speed("x", -1500.0), Ok(()));
        let msg = speed("actuator.max_velocity_deg_s", 2_591_364_403.0)
            .unwrap_err()
            .to_string();
        assert!(
            msg.starts_with("actuator.max_velocity_deg_s is 2591364403 deg/s"),
            "{msg}"
        );
        assert!(speed("x", f64::NAN).is_err());
        assert_eq!(gyro([(0.0, 1), (0.02, 600), (0.04, 1022)]), Ok(()));
        let msg = gyro([(0.0, 600), (0.02, 1023)]).unwrap_err().to_string();
        assert!(
            msg.starts_with("gyro reading 1 (t = 0.020 s) is 1023 counts")
                && msg.contains("1..=1022"),
            "{msg}"
        );
        assert!(gyro([(0.0, 0)]).is_err() && gyro([(0.0, 65_535)]).is_err());
        assert_eq!(gyro_offset(599.6), Ok(()));
        assert!(gyro_offset(1023.0).is_err() && gyro_offset(0.5).is_err());
        assert!(gyro_offset(f64::NAN).is_err());
    }
}
