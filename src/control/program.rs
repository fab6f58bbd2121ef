//! What a deployed program is, in one place: the templates ([`TemplateKind`]), the gains each
//! takes with their names and units ([`TemplateKind::gains`], the table the result file, the
//! generator, the command line's help and the driver read), the gains of one program
//! ([`ProgramGains`], with the one parser of `--gains` and of a result file's gains), and the
//! law each runs ([`ProgramGains::law`], the laws of [`crate::control::deployed`]).

use crate::control::deployed::{
    DeployedLaw, HtwayController, LoopOutput, ProgramSettings, Readings, SeedController,
    ServoController,
};
use crate::model::Gains;
use serde::{Deserialize, Serialize};

/// Which NXC template `deploy` fills (`deploy.template`, a result's `template`, `--template`).
#[derive(Debug, Clone, Copy, PartialEq, Eq, Serialize, Deserialize, Default)]
#[serde(rename_all = "kebab-case")]
pub enum TemplateKind {
    /// The seed's final controller: u = -K x on [angle, rate], mapped to motor power.
    #[default]
    Seed,
    /// HiTechnic's HTWay 4-gain law (gyro angle and speed, motor position and speed).
    Htway,
    /// The NXTway-GS servo controller: u = -(k_f x + k_i ∫theta) in volts on x = [theta, psi,
    /// theta_dot, psi_dot], battery-compensated into PWM (control-reference §3c).
    Servo,
}

/// One gain of a template.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub struct GainSpec {
    /// The template's constant (`K1`, `KGYROANGLE`, `K_THETA`, ...), also its name in a result.
    pub name: &'static str,
    /// Its unit, as a result file writes it.
    pub unit: &'static str,
    /// What it multiplies, as the generated program's declaration says.
    pub meaning: &'static str,
}

const SEED_GAINS: &[GainSpec] = &[
    GainSpec {
        name: "K1",
        unit: "m/s^2 per rad",
        meaning: "(m/s^2) per rad of tilt",
    },
    GainSpec {
        name: "K2",
        unit: "m/s^2 per rad/s",
        meaning: "(m/s^2) per rad/s of tilt rate",
    },
];

/// The seed tune's integral gain (a Ziegler–Nichols PI/PID row), kept in its result as a third
/// gain; the seed's program does not run it.
pub const SEED_INTEGRAL_GAIN: GainSpec = GainSpec {
    name: "KI",
    unit: "m/s^2 per rad s",
    meaning: "(m/s^2) per rad s of the integral of tilt (not in the seed's program)",
};

const HTWAY_GAINS: &[GainSpec] = &[
    GainSpec {
        name: "KGYROANGLE",
        unit: "% per deg",
        meaning: "power per deg of gyro angle",
    },
    GainSpec {
        name: "KGYROSPEED",
        unit: "% per deg/s",
        meaning: "power per deg/s of gyro speed",
    },
    GainSpec {
        name: "KPOS",
        unit: "% per deg",
        meaning: "power per deg of motor position",
    },
    GainSpec {
        name: "KSPEED",
        unit: "% per deg/s",
        meaning: "power per deg/s of motor speed",
    },
];

const SERVO_GAINS: &[GainSpec] = &[
    GainSpec {
        name: "K_THETA",
        unit: "V/rad",
        meaning: "V per rad of wheel angle theta",
    },
    GainSpec {
        name: "K_PSI",
        unit: "V/rad",
        meaning: "V per rad of body pitch psi",
    },
    GainSpec {
        name: "K_THETA_DOT",
        unit: "V s/rad",
        meaning: "V per rad/s of wheel speed",
    },
    GainSpec {
        name: "K_PSI_DOT",
        unit: "V s/rad",
        meaning: "V per rad/s of pitch rate",
    },
    GainSpec {
        name: "K_I",
        unit: "V/(rad s)",
        meaning: "V per rad s of the integral of theta",
    },
];

impl TemplateKind {
    /// Every template, in the order the help lists them.
    pub const ALL: [TemplateKind; 3] =
        [TemplateKind::Seed, TemplateKind::Htway, TemplateKind::Servo];

    /// The name used in the config and on the command line.
    pub fn name(self) -> &'static str {
        match self {
            TemplateKind::Seed => "seed",
            TemplateKind::Htway => "htway",
            TemplateKind::Servo => "servo",
        }
    }

    /// The template of a name ([`TemplateKind::name`]).
    pub fn from_name(name: &str) -> Option<TemplateKind> {
        TemplateKind::ALL.into_iter().find(|k| k.name() == name)
    }

    /// The law the template runs, in a few words.
    pub fn summary(self) -> &'static str {
        match self {
            TemplateKind::Seed => {
                "The seed's controller: u = -K x from the gyro angle and rate, with the seed's \
                 power mapping"
            }
            TemplateKind::Htway => "HiTechnic's HTWay law",
            TemplateKind::Servo => "The NXTway-GS servo law in volts with battery compensation",
        }
    }

    /// The gains the program takes, in `--gains` order.
    pub fn gains(self) -> &'static [GainSpec] {
        match self {
            TemplateKind::Seed => SEED_GAINS,
            TemplateKind::Htway => HTWAY_GAINS,
            TemplateKind::Servo => SERVO_GAINS,
        }
    }

    /// The gain names, in `--gains` order.
    pub fn gain_names(self) -> Vec<&'static str> {
        self.gains().iter().map(|g| g.name).collect()
    }

    /// The gain names joined by commas, as `--gains` takes them (`K1,K2`).
    pub fn gain_list(self) -> String {
        self.gain_names().join(",")
    }

    /// Whether the program uses the seed's angle convention (positive pitch leans the way the
    /// base's acceleration pushes it, the reverse of NXTway-GS's).
    pub fn seed_convention(self) -> bool {
        self == TemplateKind::Seed
    }
}

/// Why gains do not make a program.
#[derive(Debug, Clone, PartialEq, thiserror::Error)]
pub enum GainsError {
    /// The text is not a list of numbers.
    #[error("`{text}`: expected finite numbers separated by commas, e.g. 19800,630")]
    NotNumbers {
        /// The text given.
        text: String,
    },
    /// The template takes another number of gains.
    #[error("the {template} template takes {expected} gains ({names}), got {got}")]
    Count {
        /// The template.
        template: &'static str,
        /// How many it takes.
        expected: usize,
        /// Their names, joined by commas.
        names: String,
        /// How many were given.
        got: usize,
    },
    /// A gain that is not a finite number.
    #[error("the {template} template's {name} = {value} is not a finite number")]
    NotFinite {
        /// The template.
        template: &'static str,
        /// The gain.
        name: &'static str,
        /// Its value.
        value: f64,
    },
}

/// The numbers of a `--gains` list: finite numbers separated by commas.
pub fn parse_gain_values(text: &str) -> Result<Vec<f64>, GainsError> {
    let values: Result<Vec<f64>, _> = text.split(',').map(|p| p.trim().parse::<f64>()).collect();
    match values {
        Ok(v) if !v.is_empty() && v.iter().all(|x| x.is_finite()) => Ok(v),
        _ => Err(GainsError::NotNumbers {
            text: text.to_string(),
        }),
    }
}

/// The gains of one deployed program, by template.
#[derive(Debug, Clone, Copy, PartialEq)]
pub enum ProgramGains {
    /// The seed's program: `u = -(K1 theta + K2 theta_dot)` in m/s² (a tune's `ki`, when it has
    /// one, is kept but not run).
    Seed(Gains),
    /// HTWay's `[KGYROANGLE, KGYROSPEED, KPOS, KSPEED]`.
    Htway([f64; 4]),
    /// The NXTway-GS servo law's `[k_f(4), k_i]`, V per rad, rad, rad/s, rad/s and rad s.
    Servo([f64; 5]),
}

impl ProgramGains {
    /// The gains of `kind` from `values` in the template's order (`--gains`, a result's gains):
    /// the template's count (the seed's may carry a tune's KI third), every one finite.
    pub fn from_values(kind: TemplateKind, values: &[f64]) -> Result<ProgramGains, GainsError> {
        let specs = kind.gains();
        let optional = usize::from(kind == TemplateKind::Seed);
        if !(specs.len()..=specs.len() + optional).contains(&values.len()) {
            return Err(GainsError::Count {
                template: kind.name(),
                expected: specs.len(),
                names: kind.gain_list(),
                got: values.len(),
            });
        }
        let names = specs
            .iter()
            .map(|s| s.name)
            .chain([SEED_INTEGRAL_GAIN.name]);
        if let Some((name, &value)) = names.zip(values).find(|(_, v)| !v.is_finite()) {
            return Err(GainsError::NotFinite {
                template: kind.name(),
                name,
                value,
            });
        }
        let v = values;
        Ok(match kind {
            TemplateKind::Seed => ProgramGains::Seed(Gains {
                k1: v[0],
                k2: v[1],
                ki: v.get(2).copied().unwrap_or(0.0),
            }),
            TemplateKind::Htway => ProgramGains::Htway([v[0], v[1], v[2], v[3]]),
            TemplateKind::Servo => ProgramGains::Servo([v[0], v[1], v[2], v[3], v[4]]),
        })
    }

    /// The gains of `kind` from a `--gains` text (see [`ProgramGains::from_values`]).
    pub fn parse(kind: TemplateKind, text: &str) -> Result<ProgramGains, GainsError> {
        ProgramGains::from_values(kind, &parse_gain_values(text)?)
    }

    /// The template.
    pub fn kind(&self) -> TemplateKind {
        match self {
            ProgramGains::Seed(_) => TemplateKind::Seed,
            ProgramGains::Htway(_) => TemplateKind::Htway,
            ProgramGains::Servo(_) => TemplateKind::Servo,
        }
    }

    /// The gains the program runs, in the template's order ([`TemplateKind::gains`]).
    pub fn values(&self) -> Vec<f64> {
        match self {
            ProgramGains::Seed(g) => vec![g.k1, g.k2],
            ProgramGains::Htway(k) => k.to_vec(),
            ProgramGains::Servo(k) => k.to_vec(),
        }
    }

    /// A gain given that the program does not run (the seed tune's KI), with its value.
    pub fn unused(&self) -> Option<(GainSpec, f64)> {
        match self {
            ProgramGains::Seed(g) if g.ki != 0.0 => Some((SEED_INTEGRAL_GAIN, g.ki)),
            _ => None,
        }
    }

    /// The law the program runs, with the settings `deploy` writes into it and the calibrated
    /// gyro offset (counts).
    pub fn law(&self, settings: &ProgramSettings, offset_counts: f64) -> Law {
        match self {
            ProgramGains::Seed(g) => Law::Seed(SeedController::new(*g, settings, offset_counts)),
            ProgramGains::Htway(k) => Law::Htway(HtwayController::new(*k, settings, offset_counts)),
            ProgramGains::Servo(k) => Law::Servo(ServoController::new(*k, settings, offset_counts)),
        }
    }
}

/// The deployed programs' laws, statically dispatched (the driver's loop is the tuners' hot
/// path).
#[derive(Debug, Clone, PartialEq)]
pub enum Law {
    /// The seed's program.
    Seed(SeedController),
    /// HTWay's.
    Htway(HtwayController),
    /// The NXTway-GS servo law.
    Servo(ServoController),
}

impl DeployedLaw for Law {
    fn step(&mut self, r: &Readings) -> LoopOutput {
        match self {
            Law::Seed(l) => DeployedLaw::step(l, r),
            Law::Htway(l) => l.step(r),
            Law::Servo(l) => l.step(r),
        }
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn one_parser_checks_the_count_and_names_the_template() {
        assert_eq!(
            ProgramGains::parse(TemplateKind::Seed, "19800, 630").unwrap(),
            ProgramGains::Seed(Gains::state_feedback(19800.0, 630.0))
        );
        // A seed tune's KI rides along, and is said to be unused.
        let with_ki = ProgramGains::parse(TemplateKind::Seed, "1,2,3").unwrap();
        assert_eq!(with_ki.values(), vec![1.0, 2.0]);
        assert_eq!(
            with_ki.unused().map(|(s, v)| (s.name, v)),
            Some(("KI", 3.0))
        );
        let e = ProgramGains::parse(TemplateKind::Servo, "1,2,3,4").unwrap_err();
        assert_eq!(
            e.to_string(),
            "the servo template takes 5 gains (K_THETA,K_PSI,K_THETA_DOT,K_PSI_DOT,K_I), got 4"
        );
        let e = ProgramGains::from_values(TemplateKind::Htway, &[1.0, 2.0]).unwrap_err();
        assert_eq!(
            e.to_string(),
            "the htway template takes 4 gains (KGYROANGLE,KGYROSPEED,KPOS,KSPEED), got 2"
        );
        let e = ProgramGains::from_values(TemplateKind::Seed, &[1.0, 2.0, 3.0, 4.0]).unwrap_err();
        assert!(
            e.to_string().contains("takes 2 gains (K1,K2), got 4"),
            "{e}"
        );
        let e = ProgramGains::from_values(TemplateKind::Servo, &[0.0, f64::NAN, 0.0, 0.0, 0.0])
            .unwrap_err();
        assert!(e.to_string().contains("K_PSI"), "{e}");
        for bad in ["", "1,,2", "1,x", "1,inf"] {
            let e = ProgramGains::parse(TemplateKind::Seed, bad).unwrap_err();
            assert!(matches!(e, GainsError::NotNumbers { .. }), "{bad}: {e}");
        }
    }

    #[test]
    fn every_template_round_trips_through_its_name_and_its_values() {
        for kind in TemplateKind::ALL {
            assert_eq!(TemplateKind::from_name(kind.name()), Some(kind));
            let values: Vec<f64> = (1..=kind.gains().len()).map(|i| i as f64).collect();
            let gains = ProgramGains::from_values(kind, &values).unwrap();
            assert_eq!((gains.kind(), gains.values()), (kind, values));
        }
        assert_eq!(TemplateKind::from_name("nope"), None);
    }
}
