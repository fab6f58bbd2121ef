//! The HiTechnic gyro (NGY1044) as the brick's ADC sees it: raw ≈ offset + rate in deg/s, plus a
//! drift of the offset over time and white noise, quantised to whole counts in 0..=1023.

use rand_xoshiro::rand_core::{Rng, SeedableRng};
use rand_xoshiro::Xoshiro256PlusPlus;

/// Gyro constants.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct GyroParams {
    /// Output at rest at t = 0, counts (about 600 on real units).
    pub offset_counts: f64,
    /// Standard deviation of the white noise, counts.
    pub noise_std_counts: f64,
    /// Linear drift of the offset, counts per minute.
    pub drift_counts_per_min: f64,
    /// Sensitivity, counts per deg/s (about 1).
    pub counts_per_deg_s: f64,
}

/// The ADC's whole counts of a signal: rounded, within 0..=1023 (a NaN reads 0).
#[inline(always)]
pub fn raw_counts(signal_counts: f64) -> u16 {
    signal_counts.round().clamp(0.0, 1023.0) as u16
}

/// A gyro with its own seeded noise stream.
#[derive(Debug, Clone)]
pub struct Gyro {
    params: GyroParams,
    rng: Xoshiro256PlusPlus,
}

impl Gyro {
    /// A gyro whose noise comes from `seed`.
    pub fn new(params: GyroParams, seed: u64) -> Gyro {
        Gyro {
            params,
            rng: Xoshiro256PlusPlus::seed_from_u64(seed),
        }
    }

    /// The constants.
    pub fn params(&self) -> &GyroParams {
        &self.params
    }

    /// Shifts the offset by `counts` from now on (e.g. the gyro warming up after calibration).
    pub fn shift_offset(&mut self, counts: f64) {
        self.params.offset_counts += counts;
    }

    /// The offset (without noise) at time `t_s`, counts.
    pub fn offset_at(&self, t_s: f64) -> f64 {
        self.params.offset_counts + self.params.drift_counts_per_min * t_s / 60.0
    }

    /// One raw reading at time `t_s` for a true rate of `rate_deg_s`.
    pub fn read_raw(&mut self, t_s: f64, rate_deg_s: f64) -> u16 {
        let noise = self.next_noise();
        raw_counts(self.signal(self.offset_at(t_s), rate_deg_s, noise))
    }

    /// The next reading's noise, counts (one draw of the stream, as [`Gyro::read_raw`] takes).
    pub fn next_noise(&mut self) -> f64 {
        self.params.noise_std_counts * self.gaussian()
    }

    /// The signal before the ADC rounds it, counts: `offset + sensitivity · rate + noise`, with
    /// the offset at the reading's time ([`Gyro::offset_at`]).
    #[inline(always)]
    pub fn signal(&self, offset_counts: f64, rate_deg_s: f64, noise_counts: f64) -> f64 {
        offset_counts + self.params.counts_per_deg_s * rate_deg_s + noise_counts
    }

    /// A standard normal draw (Box–Muller).
    fn gaussian(&mut self) -> f64 {
        let u1 = ((self.rng.next_u64() >> 11) as f64 + 1.0) / (1u64 << 53) as f64;
        let u2 = (self.rng.next_u64() >> 11) as f64 / (1u64 << 53) as f64;
        (-2.0 * u1.ln()).sqrt() * (std::f64::consts::TAU * u2).cos()
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn readings_have_the_configured_statistics() {
        let p = GyroParams {
            offset_counts: 600.0,
            noise_std_counts: 2.0,
            drift_counts_per_min: 0.0,
            counts_per_deg_s: 1.0,
        };
        let mut g = Gyro::new(p, 1);
        let n = 20_000;
        let xs: Vec<f64> = (0..n).map(|_| g.read_raw(0.0, 10.0) as f64).collect();
        let mean = xs.iter().sum::<f64>() / n as f64;
        let var = xs.iter().map(|x| (x - mean).powi(2)).sum::<f64>() / (n - 1) as f64;
        assert!((mean - 610.0).abs() < 0.1, "{mean}");
        // Rounding adds a uniform ±0.5 count: variance + 1/12.
        assert!((var - (4.0 + 1.0 / 12.0)).abs() < 0.2, "{var}");
    }

    #[test]
    fn a_reading_is_the_signal_rounded_once() {
        // The same stream drawn beside the gyro: each reading is round(offset(t) + rate + noise),
        // with no other quantisation on the way (the virtual brick's ADC and the driver take
        // this u16 as it is).
        let p = GyroParams {
            offset_counts: 599.6,
            noise_std_counts: 0.7,
            drift_counts_per_min: 1.5,
            counts_per_deg_s: 1.0,
        };
        let mut g = Gyro::new(p, 42);
        let mut shadow = g.clone();
        for k in 0..5000 {
            let t = f64::from(k) * 0.005;
            let rate = 3.0 * (t * 2.0).sin();
            let signal = 599.6 + 1.5 * t / 60.0 + rate + 0.7 * shadow.gaussian();
            assert_eq!(g.read_raw(t, rate), signal.round() as u16, "reading {k}");
        }
    }

    #[test]
    fn drift_moves_the_offset_and_output_is_clamped() {
        let p = GyroParams {
            offset_counts: 600.0,
            noise_std_counts: 0.0,
            drift_counts_per_min: 3.0,
            counts_per_deg_s: 1.0,
        };
        let mut g = Gyro::new(p, 1);
        assert_eq!(g.read_raw(120.0, 0.0), 606);
        assert_eq!(g.read_raw(0.0, 5000.0), 1023);
        assert_eq!(g.read_raw(0.0, -5000.0), 0);
    }
}
