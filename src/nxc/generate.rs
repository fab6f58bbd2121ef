//! NXC sources from the templates under `data/nxc/`, filled from gains and the config.
//!
//! Templates hold `@NAME@` placeholders; every one must be filled, so a template edit that adds
//! a placeholder without a value is an error, not a program with a hole in it. Every number goes
//! through [`brick_float`], so it reaches the brick's 32-bit floats exactly and the header says
//! what the brick holds.

use super::deploy::Deploy;
use super::literal::{brick_float, float_literal, BrickFloat, LiteralError};
use crate::control::deployed::{
    CALIBRATION_MAX_ATTEMPTS, CALIBRATION_MAX_RANGE_COUNTS, CALIBRATION_PERIOD_MS,
    CALIBRATION_SAMPLES, PHASE_MAILBOX,
};
use crate::control::program::TemplateKind;
use crate::control::program::{GainsError, ProgramGains};

/// Constants and tasks shared by the balancing templates.
pub const COMMON_TEMPLATE: &str = include_str!("../../data/nxc/common.nxc");
/// The seed's controller.
pub const SEED_TEMPLATE: &str = include_str!("../../data/nxc/seed.nxc");
/// HTWay's 4-gain law.
pub const HTWAY_TEMPLATE: &str = include_str!("../../data/nxc/htway.nxc");
/// The NXTway-GS servo controller (state feedback plus the integral of theta, in volts).
pub const SERVO_TEMPLATE: &str = include_str!("../../data/nxc/servo.nxc");

/// The servo template's filters and voltage floor live with the law the template runs.
pub use crate::control::deployed::{
    SERVO_BATTERY_FILTER, SERVO_THETA_DOT_FILTER, SERVO_VMAX_FLOOR_V,
};

/// The gain names `kind` takes, in `--gains` order (the table of [`crate::control::program`]).
pub fn gain_names(kind: TemplateKind) -> Vec<&'static str> {
    kind.gain_names()
}
/// The on-brick gyro logger.
pub const GYRO_IDLE_TEMPLATE: &str = include_str!("../../data/nxc/gyro_idle.nxc");
/// The on-brick motor test.
pub const MOTOR_TEST_TEMPLATE: &str = include_str!("../../data/nxc/motor_test.nxc");
/// The template of the DC motor identification logged on the brick.
pub const MOTOR_TEST_DC_TEMPLATE: &str = include_str!("../../data/nxc/motor_test_dc.nxc");
/// The timing calibration program (`nxtbal vm timing-program`): it times each class of VM
/// instruction on the brick and writes `timing.csv`, which `nxtbal vm fit-timing` turns into
/// the VM's cost table (`vm::timing`). Plain NXC, no placeholders.
pub const TIMING_PROGRAM: &str = include_str!("../../data/nxc/timing.nxc");

/// Where the gains came from, for the program's provenance header.
#[derive(Debug, Clone, PartialEq, Eq)]
pub enum GainSource {
    /// A tune result file.
    ResultFile {
        /// Its path as given.
        path: String,
        /// SHA-256 of the file's bytes, hex.
        sha256: String,
        /// The hash of the config it records.
        config_hash: String,
    },
    /// `--gains` on the command line.
    CommandLine,
    /// The config's `deploy.htway_gains`.
    Config,
    /// The NXTway-GS servo LQR with the published parameters and weights
    /// ([`crate::control::servo::ServoLqrSettings::default`] on
    /// [`crate::model::nxtway::NxtwayParams::nxtway_gs`]).
    ServoDesign,
    /// The servo LQR designed on the robot file's own `[robot]` and `[robot.lqr]`.
    RobotDesign,
}

impl GainSource {
    fn describe(&self) -> String {
        match self {
            GainSource::ResultFile {
                path,
                sha256,
                config_hash,
            } => format!("result {path} (sha256 {sha256}, config hash {config_hash})"),
            GainSource::CommandLine => "--gains".into(),
            GainSource::Config => "the config's deploy.htway_gains".into(),
            GainSource::ServoDesign => "the NXTway-GS servo LQR (published parameters; Q = \
                 diag(1, 600000, 1, 1, 400), R = 1000 I2; theta_dot gain x 0.85)"
                .into(),
            GainSource::RobotDesign => {
                "the servo LQR designed on the robot file's [robot] and [robot.lqr]".into()
            }
        }
    }
}

/// A generated program, ready for [`crate::nxc::nbc::Nbc::compile`].
#[derive(Debug, Clone, PartialEq)]
pub struct Program {
    /// What it is: `seed`, `htway`, `servo`, `gyro_idle` or `motor_test`.
    pub kind: &'static str,
    /// The NXC source.
    pub source: String,
    /// Every numeric constant it sets, by its NXC name, as the brick holds it.
    pub constants: Vec<(String, BrickFloat)>,
}

impl Program {
    /// The constant named `name`, if the program has it.
    pub fn constant(&self, name: &str) -> Option<&BrickFloat> {
        self.constants
            .iter()
            .find(|(n, _)| n == name)
            .map(|(_, c)| c)
    }
}

/// Why a program could not be generated.
#[derive(Debug, Clone, PartialEq, thiserror::Error)]
pub enum GenerateError {
    /// The template takes another number of gains.
    #[error("the {template} template takes {expected} gains ({names}), got {got}")]
    GainCount {
        /// The template.
        template: &'static str,
        /// How many it takes.
        expected: usize,
        /// Their names, joined by commas.
        names: String,
        /// How many were given.
        got: usize,
    },
    /// Gains that are not a program's (not finite).
    #[error(transparent)]
    Gains(GainsError),
    /// A number the brick cannot hold.
    #[error(transparent)]
    Literal(#[from] LiteralError),
    /// A parameter out of range.
    #[error("{what} = {value} is invalid: {rule}")]
    Parameter {
        /// Which parameter.
        what: &'static str,
        /// Its value.
        value: String,
        /// The rule.
        rule: &'static str,
    },
    /// A placeholder left unfilled (a template bug).
    #[error("the {template} template has a placeholder @{name}@ that nxtbal does not fill")]
    Unfilled {
        /// The template.
        template: &'static str,
        /// The placeholder.
        name: String,
    },
}

impl From<GainsError> for GenerateError {
    fn from(e: GainsError) -> GenerateError {
        match e {
            GainsError::Count {
                template,
                expected,
                names,
                got,
            } => GenerateError::GainCount {
                template,
                expected,
                names,
                got,
            },
            other => GenerateError::Gains(other),
        }
    }
}

fn fill(
    template_name: &'static str,
    template: &str,
    values: &[(&str, String)],
) -> Result<String, GenerateError> {
    // Every @WORD@ in the template must have a value (checked on the template, so values that
    // happen to contain '@' cannot confuse it).
    let mut rest = template;
    while let Some(start) = rest.find('@') {
        let after = &rest[start + 1..];
        if let Some(end) = after.find('@') {
            let word = &after[..end];
            if !word.is_empty()
                && word.chars().all(|c| c.is_ascii_uppercase() || c == '_')
                && !values.iter().any(|(n, _)| *n == word)
            {
                return Err(GenerateError::Unfilled {
                    template: template_name,
                    name: word.to_string(),
                });
            }
        }
        rest = after;
    }
    let mut out = template.to_string();
    for (name, value) in values {
        out = out.replace(&format!("@{name}@"), value);
    }
    Ok(out)
}

fn sensor_port(port: u8) -> Result<String, GenerateError> {
    if (1..=4).contains(&port) {
        Ok(format!("S{port}"))
    } else {
        Err(GenerateError::Parameter {
            what: "gyro port",
            value: port.to_string(),
            rule: "must be 1..=4 (S1..S4)",
        })
    }
}

fn output_port(port: &str) -> Result<String, GenerateError> {
    match port {
        "A" | "B" | "C" => Ok(format!("OUT_{port}")),
        _ => Err(GenerateError::Parameter {
            what: "motor port",
            value: format!("{port:?}"),
            rule: "must be \"A\", \"B\" or \"C\"",
        }),
    }
}

/// One line per constant: `  NAME = expr;   // given ..., on the brick ...`.
fn constant_lines(constants: &[(String, BrickFloat, &str)]) -> (String, String) {
    let mut decls = String::new();
    let mut assigns = String::new();
    for (name, c, meaning) in constants {
        if !matches!(name.as_str(), "EMA_WEIGHT" | "MOTOR_SIGN") {
            decls.push_str(&format!("float {name};   // {meaning}\n"));
        }
        let given = float_literal(c.given).unwrap_or_default();
        let note = if c.is_exact() {
            format!("exactly {given}")
        } else {
            format!(
                "given {given}; the nearest 32-bit float is {}",
                float_literal(f64::from(c.on_brick)).unwrap_or_default()
            )
        };
        assigns.push_str(&format!("  {name} = {};   // {note}\n", c.expression));
    }
    (decls.trim_end().to_string(), assigns.trim_end().to_string())
}

fn header(title: &str, lines: &[String], created_utc: &str) -> String {
    let mut h = format!(
        "// {title}\n// Generated by nxtbal {} on {created_utc} (UTC). Regenerate rather than edit.\n",
        env!("CARGO_PKG_VERSION")
    );
    for l in lines {
        h.push_str(&format!("// {l}\n"));
    }
    h.push_str(
        "// Targets the standard NXT firmware (1.28 or later; no enhanced-firmware features).",
    );
    h
}

/// The balancing program for `kind` with `gains` in the template's order (see
/// [`ProgramGains::from_values`], which checks them), as [`program_for`] makes it.
pub fn balance_program(
    kind: TemplateKind,
    gains: &[f64],
    source: &GainSource,
    spec: &ProgramSpec<'_>,
    created_utc: &str,
) -> Result<Program, GenerateError> {
    let gains = ProgramGains::from_values(kind, gains)?;
    program_for(&gains, source, spec, created_utc)
}

/// What a balancing program is built with besides its gains: `[deploy]`, the wheel, and the
/// hash of the config it came from (written in the program's header).
#[derive(Debug, Clone, PartialEq)]
pub struct ProgramSpec<'a> {
    /// The `[deploy]` settings.
    pub deploy: &'a Deploy,
    /// The wheel diameter, mm (the seed's deg2m, HTWay's RATIO_WHEEL).
    pub wheel_diameter_mm: f64,
    /// The config's hash, as `config.hash_hex()` gives it.
    pub config_hash: String,
}

/// The balancing program running `gains` (the template's constants, named and explained by its
/// table, [`TemplateKind::gains`]), `spec`'s `[deploy]` and wheel diameter, and a provenance
/// header naming `source` and `created_utc`.
pub fn program_for(
    gains: &ProgramGains,
    source: &GainSource,
    spec: &ProgramSpec<'_>,
    created_utc: &str,
) -> Result<Program, GenerateError> {
    let d = spec.deploy;
    let kind = gains.kind();
    let template = match kind {
        TemplateKind::Seed => SEED_TEMPLATE,
        TemplateKind::Htway => HTWAY_TEMPLATE,
        TemplateKind::Servo => SERVO_TEMPLATE,
    };
    let specs = kind.gains();
    let values = gains.values();
    let mut constants: Vec<(String, BrickFloat, &str)> = Vec::new();
    for (spec, g) in specs.iter().zip(&values) {
        constants.push((
            spec.name.to_string(),
            brick_float(spec.name, *g)?,
            spec.meaning,
        ));
    }
    let wheel_mm = spec.wheel_diameter_mm;
    match kind {
        TemplateKind::Seed => {
            let deg2m = crate::model::deg2m(wheel_mm);
            constants.push((
                "DEG2M_M_PER_DEG".into(),
                brick_float("deg2m", deg2m)?,
                "m of wheel travel per wheel degree",
            ));
            constants.push((
                "POWER_PER_DEG_S".into(),
                brick_float("deploy.power_per_deg_s", d.power_per_deg_s)?,
                "motor power per deg/s",
            ));
        }
        TemplateKind::Htway => {
            // leJOS's ratioWheel: the wheel diameter over the NXT 1.0 wheel's 56 mm.
            constants.push((
                "RATIO_WHEEL".into(),
                brick_float("wheel ratio", wheel_mm / 56.0)?,
                "wheel diameter / 56 mm",
            ));
        }
        TemplateKind::Servo => {
            use crate::model::nxtway::{PWM_OFFSET_V, PWM_SCALE_V_PER_MV};
            let servo_constants: [(&str, &str, f64, &'static str); 6] = [
                (
                    "RAD_PER_DEG",
                    "rad per deg",
                    std::f64::consts::PI / 180.0,
                    "rad per degree",
                ),
                (
                    "THETA_DOT_FILTER",
                    "theta_dot filter",
                    SERVO_THETA_DOT_FILTER,
                    "wheel-speed low-pass, weight of the old value",
                ),
                (
                    "BATTERY_FILTER",
                    "battery filter",
                    SERVO_BATTERY_FILTER,
                    "battery low-pass, weight of the old value",
                ),
                (
                    "PWM_SCALE_V_PER_MV",
                    "PWM scale",
                    PWM_SCALE_V_PER_MV,
                    "V of full-scale drive per mV of battery",
                ),
                (
                    "PWM_OFFSET_V",
                    "PWM offset",
                    PWM_OFFSET_V,
                    "V lost at full-scale drive",
                ),
                (
                    "VMAX_FLOOR_V",
                    "full-scale voltage floor",
                    SERVO_VMAX_FLOOR_V,
                    "smallest full-scale voltage used, V",
                ),
            ];
            for (name, what, value, meaning) in servo_constants {
                constants.push((name.into(), brick_float(what, value)?, meaning));
            }
        }
    }
    constants.push((
        "EMA_WEIGHT".into(),
        brick_float("deploy.gyro_ema_weight", d.gyro_ema_weight)?,
        "",
    ));
    constants.push((
        "MOTOR_SIGN".into(),
        brick_float("deploy.motor_sign", f64::from(d.motor_sign))?,
        "",
    ));
    let (decls, assigns) = constant_lines(&constants);
    let gain_text: Vec<String> = specs
        .iter()
        .zip(&values)
        .map(|(s, g)| format!("{} = {}", s.name, float_literal(*g).unwrap_or_default()))
        .collect();
    let head = header(
        &format!("{}: self-balancing controller, template \"{}\"", d.program, kind.name()),
        &[
            format!("Gains from {}: {}", source.describe(), gain_text.join(", ")),
            format!(
                "Config hash {}; wheel {} mm; loop {} ms; gyro S{}; motors {} (left) and {} (right).",
                spec.config_hash,
                float_literal(wheel_mm).unwrap_or_default(),
                d.loop_period_ms,
                d.gyro_port,
                d.left_motor_port,
                d.right_motor_port
            ),
        ],
        created_utc,
    );
    let common = fill(
        "common",
        COMMON_TEMPLATE,
        &[
            ("GYRO_PORT", sensor_port(d.gyro_port)?),
            ("LEFT_MOTOR", output_port(&d.left_motor_port)?),
            ("RIGHT_MOTOR", output_port(&d.right_motor_port)?),
            ("LOOP_PERIOD_MS", d.loop_period_ms.to_string()),
            ("FALL_TIME_MS", d.fall_time_ms.to_string()),
            ("CAL_SAMPLES", CALIBRATION_SAMPLES.to_string()),
            ("CAL_PERIOD_MS", CALIBRATION_PERIOD_MS.to_string()),
            ("CAL_MAX_RANGE", CALIBRATION_MAX_RANGE_COUNTS.to_string()),
            ("CAL_MAX_TRIES", CALIBRATION_MAX_ATTEMPTS.to_string()),
            ("PHASE_MAILBOX", PHASE_MAILBOX.to_string()),
            ("FR_ENABLED", u8::from(d.flight_recorder).to_string()),
            ("FR_FILE", super::flight::FLIGHT_FILE.to_string()),
            (
                "FR_BLOCKS",
                (d.flight_recorder_bytes / crate::nxc::flight::BLOCK_BYTES as u32).to_string(),
            ),
            (
                "FR_TEMPLATE",
                crate::nxc::flight::template_code(kind).to_string(),
            ),
            ("CONSTANT_DECLARATIONS", decls),
            ("CONSTANT_ASSIGNMENTS", assigns),
        ],
    )?;
    let source = fill(
        kind.name(),
        template,
        &[("HEADER", head), ("COMMON", common)],
    )?;
    Ok(Program {
        kind: kind.name(),
        source,
        constants: constants.into_iter().map(|(n, c, _)| (n, c)).collect(),
    })
}

/// The on-brick gyro logger: `samples` readings `period_ms` apart into `csv_name`.
#[derive(Debug, Clone, PartialEq, Eq)]
pub struct GyroIdleSpec {
    /// Readings to take (the seed: 513).
    pub samples: u32,
    /// Time between readings, ms (the seed: 20).
    pub period_ms: u32,
    /// Sensor port of the gyro, 1..=4.
    pub gyro_port: u8,
    /// The CSV's name on the brick.
    pub csv_name: String,
}

impl Default for GyroIdleSpec {
    fn default() -> Self {
        GyroIdleSpec {
            samples: 513,
            period_ms: 20,
            gyro_port: 4,
            csv_name: "gyro_idle.csv".into(),
        }
    }
}

/// The on-brick motor test: full forward and reverse, 2 s each, twice, logging every
/// `period_ms` for `duration_ms`.
#[derive(Debug, Clone, PartialEq, Eq)]
pub struct MotorTestSpec {
    /// Output port: "A", "B" or "C".
    pub port: String,
    /// Time between records, ms (the seed: 10).
    pub period_ms: u32,
    /// Length of the run, ms (the seed: 10 000).
    pub duration_ms: u32,
    /// The CSV's name on the brick.
    pub csv_name: String,
}

impl Default for MotorTestSpec {
    fn default() -> Self {
        MotorTestSpec {
            port: "A".into(),
            period_ms: 10,
            duration_ms: 10_000,
            csv_name: "motor_test.csv".into(),
        }
    }
}

/// The on-brick DC motor identification: each power level held, then a coast-down, the encoder
/// read every `period_ms` and written at the end as differences (`dt_ms,drot_deg` lines).
#[derive(Debug, Clone, PartialEq, Eq)]
pub struct MotorTestDcSpec {
    /// Output port: "A", "B" or "C".
    pub port: String,
    /// The power levels, %, in order.
    pub levels: Vec<i8>,
    /// How long each level is held, ms.
    pub drive_ms: u32,
    /// How long the motor then coasts, ms.
    pub coast_ms: u32,
    /// Time between readings, ms (1 or 2).
    pub period_ms: u32,
    /// The CSV's name on the brick.
    pub csv_name: String,
}

impl Default for MotorTestDcSpec {
    fn default() -> Self {
        MotorTestDcSpec {
            port: "A".into(),
            levels: vec![100, -100, 60, -60, 30, -30],
            drive_ms: 600,
            coast_ms: 1000,
            period_ms: 2,
            csv_name: "motor_dc.csv".into(),
        }
    }
}

impl MotorTestDcSpec {
    /// Readings the program takes (from tick 0 to the end of the last coast-down).
    pub fn samples(&self) -> u32 {
        self.levels.len() as u32 * (self.drive_ms + self.coast_ms) / self.period_ms.max(1) + 1
    }
}

/// The most readings [`motor_test_dc_program`] buffers: two 2-byte ints each, 24 KB of the VM's
/// 32 KB pool.
pub const MOTOR_TEST_DC_MAX_SAMPLES: u32 = 6000;

/// Bytes reserved per line of the DC log: "dt,drot" differences of a program that keeps up are
/// one or two digits each ("2,-17" plus CR LF is 7); 10 leaves room for a late tick.
const DC_LINE_BYTES: u32 = 10;

/// The DC motor identification program.
pub fn motor_test_dc_program(
    spec: &MotorTestDcSpec,
    created_utc: &str,
) -> Result<Program, GenerateError> {
    check_csv_name(&spec.csv_name)?;
    let motor = output_port(&spec.port)?;
    if !(1..=2).contains(&spec.period_ms) {
        return Err(GenerateError::Parameter {
            what: "period_ms",
            value: spec.period_ms.to_string(),
            rule: "must be 1 or 2",
        });
    }
    if spec.levels.is_empty() || spec.levels.iter().any(|p| !(-100..=100).contains(p)) {
        return Err(GenerateError::Parameter {
            what: "levels",
            value: format!("{:?}", spec.levels),
            rule: "must be 1 or more powers in -100..=100",
        });
    }
    if spec.drive_ms == 0 || spec.samples() > MOTOR_TEST_DC_MAX_SAMPLES {
        return Err(GenerateError::Parameter {
            what: "schedule",
            value: format!(
                "{} levels of {} + {} ms every {} ms",
                spec.levels.len(),
                spec.drive_ms,
                spec.coast_ms,
                spec.period_ms
            ),
            rule: "must drive for a while and take at most 6000 readings (the VM's 32 KB pool)",
        });
    }
    let levels = spec
        .levels
        .iter()
        .map(|p| p.to_string())
        .collect::<Vec<_>>()
        .join(", ");
    let head = header(
        "motor_test_dc: power steps and coast-downs, encoder logged on the brick",
        &[],
        created_utc,
    );
    let source = fill(
        "motor_test_dc",
        MOTOR_TEST_DC_TEMPLATE,
        &[
            ("HEADER", head),
            ("MOTOR", motor),
            ("PORT_NAME", spec.port.clone()),
            ("LEVELS", levels),
            ("LEVEL_COUNT", spec.levels.len().to_string()),
            ("DRIVE_MS", spec.drive_ms.to_string()),
            ("COAST_MS", spec.coast_ms.to_string()),
            ("SEGMENT_MS", (spec.drive_ms + spec.coast_ms).to_string()),
            ("PERIOD_MS", spec.period_ms.to_string()),
            ("SAMPLES", spec.samples().to_string()),
            ("CSV", spec.csv_name.clone()),
            (
                "CSV_BYTES",
                csv_bytes(spec.samples(), DC_LINE_BYTES).to_string(),
            ),
        ],
    )?;
    Ok(Program {
        kind: "motor_test_dc",
        source,
        constants: Vec::new(),
    })
}

/// Bytes to reserve for a CSV of `lines` lines of at most `line_bytes` bytes (the NXT's files
/// have a fixed size chosen at creation).
fn csv_bytes(lines: u32, line_bytes: u32) -> u32 {
    lines.saturating_add(1).saturating_mul(line_bytes).max(64)
}

fn check_csv_name(name: &str) -> Result<(), GenerateError> {
    if super::brick_name_problem(name).is_some() {
        return Err(GenerateError::Parameter {
            what: "CSV name",
            value: format!("{name:?}"),
            rule: "must be 1..=19 printable ASCII characters without spaces, wildcards or path characters",
        });
    }
    Ok(())
}

/// The gyro logger program.
pub fn gyro_idle_program(spec: &GyroIdleSpec, created_utc: &str) -> Result<Program, GenerateError> {
    check_csv_name(&spec.csv_name)?;
    if !(1..=10_000).contains(&spec.samples) {
        return Err(GenerateError::Parameter {
            what: "samples",
            value: spec.samples.to_string(),
            rule: "must be in 1..=10000",
        });
    }
    if !(1..=60_000).contains(&spec.period_ms) {
        return Err(GenerateError::Parameter {
            what: "period_ms",
            value: spec.period_ms.to_string(),
            rule: "must be in 1..=60000",
        });
    }
    let head = header(
        "gyro_idle: raw gyro readings at rest, logged on the brick",
        &[],
        created_utc,
    );
    let source = fill(
        "gyro_idle",
        GYRO_IDLE_TEMPLATE,
        &[
            ("HEADER", head),
            ("GYRO_PORT", sensor_port(spec.gyro_port)?),
            ("SAMPLES", spec.samples.to_string()),
            ("PERIOD_MS", spec.period_ms.to_string()),
            ("CSV", spec.csv_name.clone()),
            // "tick,raw" is at most 11 + 1 + 5 characters plus CR LF.
            ("CSV_BYTES", csv_bytes(spec.samples, 20).to_string()),
        ],
    )?;
    Ok(Program {
        kind: "gyro_idle",
        source,
        constants: Vec::new(),
    })
}

/// The motor test program.
pub fn motor_test_program(
    spec: &MotorTestSpec,
    created_utc: &str,
) -> Result<Program, GenerateError> {
    check_csv_name(&spec.csv_name)?;
    let motor = output_port(&spec.port)?;
    if !(1..=1000).contains(&spec.period_ms) {
        return Err(GenerateError::Parameter {
            what: "period_ms",
            value: spec.period_ms.to_string(),
            rule: "must be in 1..=1000",
        });
    }
    if !(1..=120_000).contains(&spec.duration_ms) {
        return Err(GenerateError::Parameter {
            what: "duration_ms",
            value: spec.duration_ms.to_string(),
            rule: "must be in 1..=120000",
        });
    }
    let lines = spec.duration_ms / spec.period_ms + 1;
    let head = header(
        "motor_test: full forward and reverse, encoder logged on the brick",
        &[],
        created_utc,
    );
    let source = fill(
        "motor_test",
        MOTOR_TEST_TEMPLATE,
        &[
            ("HEADER", head),
            ("MOTOR", motor),
            ("PORT_NAME", spec.port.clone()),
            ("PERIOD_MS", spec.period_ms.to_string()),
            ("DURATION_MS", spec.duration_ms.to_string()),
            ("CSV", spec.csv_name.clone()),
            // "tick,rotation": two longs and a comma plus CR LF.
            ("CSV_BYTES", csv_bytes(lines, 26).to_string()),
        ],
    )?;
    Ok(Program {
        kind: "motor_test",
        source,
        constants: Vec::new(),
    })
}

#[cfg(test)]
mod tests {
    use super::*;

    const NOW: &str = "2024-05-01T12:00:00Z";

    /// `deploy` on the seed's 81.6 mm wheel, from a config whose hash is `c0ffee`.
    fn spec(deploy: &Deploy) -> ProgramSpec<'_> {
        ProgramSpec {
            deploy,
            wheel_diameter_mm: 81.6,
            config_hash: "c0ffee".into(),
        }
    }

    #[test]
    fn seed_program_carries_gains_and_provenance() {
        let d = Deploy::default();
        let c = spec(&d);
        let p = balance_program(
            TemplateKind::Seed,
            &[19800.0, -630.5],
            &GainSource::CommandLine,
            &c,
            NOW,
        )
        .unwrap();
        assert!(p.source.contains("K1 = 19800.0;"), "{}", p.source);
        assert!(p.source.contains("K2 = -630.5;"));
        assert!(p
            .source
            .contains("Gains from --gains: K1 = 19800.0, K2 = -630.5"));
        assert!(p.source.contains(NOW));
        assert!(p.source.contains(&c.config_hash));
        assert!(!p.source.contains('@'), "unfilled placeholder");
        // The calibration is bounded as the simulated program's, and the phase is reported.
        assert!(
            p.source.contains("#define CAL_MAX_TRIES  10 "),
            "{}",
            p.source
        );
        assert!(p.source.contains("#define PHASE_MAILBOX  10 "));
        assert!(p.source.contains("report_phase(\"fallen\")"));
        let deg2m = p.constant("DEG2M_M_PER_DEG").unwrap();
        assert_eq!(deg2m.on_brick, crate::model::deg2m(81.6) as f32);
        assert_eq!(p.constant("MOTOR_SIGN").unwrap().on_brick, -1.0);
    }

    #[test]
    fn htway_takes_four_gains() {
        let d = Deploy::default();
        let c = spec(&d);
        let e = balance_program(
            TemplateKind::Htway,
            &[1.0, 2.0],
            &GainSource::CommandLine,
            &c,
            NOW,
        )
        .unwrap_err();
        assert!(e.to_string().contains("takes 4 gains"), "{e}");
        let p = balance_program(
            TemplateKind::Htway,
            &d.htway_gains,
            &GainSource::Config,
            &c,
            NOW,
        )
        .unwrap();
        assert!(p.source.contains("KGYROANGLE = 7.5;"));
        assert_eq!(p.constant("KGYROSPEED").unwrap().on_brick, 1.15f32);
    }

    #[test]
    fn servo_takes_five_gains_and_the_battery_constants() {
        let d = Deploy::default();
        let c = spec(&d);
        let e = balance_program(
            TemplateKind::Servo,
            &[1.0, 2.0, 3.0, 4.0],
            &GainSource::CommandLine,
            &c,
            NOW,
        )
        .unwrap_err();
        assert!(e.to_string().contains("takes 5 gains"), "{e}");
        assert!(e.to_string().contains("K_THETA,K_PSI"), "{e}");
        let p = balance_program(
            TemplateKind::Servo,
            &[-0.8351, -34.1896, -1.2935, -2.8141, -0.4472],
            &GainSource::ServoDesign,
            &c,
            NOW,
        )
        .unwrap();
        assert_eq!(p.kind, "servo");
        assert!(!p.source.contains('@'), "unfilled placeholder");
        assert!(p.source.contains("NXTway-GS servo LQR"));
        assert_eq!(p.constant("K_PSI").unwrap().on_brick, -34.1896f32);
        assert_eq!(
            p.constant("PWM_SCALE_V_PER_MV").unwrap().on_brick,
            0.001089f32
        );
        assert_eq!(p.constant("PWM_OFFSET_V").unwrap().on_brick, 0.625f32);
        assert_eq!(p.constant("BATTERY_FILTER").unwrap().on_brick, 0.8f32);
        assert!(p.source.contains("BatteryLevel()"));
        assert!(!p.source.contains("Precedes(gyro"));
        let e = balance_program(
            TemplateKind::Servo,
            &[0.0, f64::NAN, 0.0, 0.0, 0.0],
            &GainSource::CommandLine,
            &c,
            NOW,
        )
        .unwrap_err();
        assert!(e.to_string().contains("K_PSI"), "{e}");
    }

    #[test]
    fn unrepresentable_gains_are_refused_by_name() {
        let e = balance_program(
            TemplateKind::Seed,
            &[1e39, 1.0],
            &GainSource::CommandLine,
            &spec(&Deploy::default()),
            NOW,
        )
        .unwrap_err();
        assert!(e.to_string().contains("K1"), "{e}");
    }

    #[test]
    fn logging_programs_fill_every_placeholder() {
        let g = gyro_idle_program(&GyroIdleSpec::default(), NOW).unwrap();
        assert!(g.source.contains("\"gyro_idle.csv\""));
        assert!(g.source.contains("#define SAMPLES   513"));
        let m = motor_test_program(&MotorTestSpec::default(), NOW).unwrap();
        assert!(m.source.contains("OUT_A"));
        let bad = GyroIdleSpec {
            csv_name: "a/b.csv".into(),
            ..GyroIdleSpec::default()
        };
        assert!(gyro_idle_program(&bad, NOW).is_err());
    }

    #[test]
    fn an_unfilled_placeholder_is_an_error() {
        let e = fill("t", "x @MISSING@ y", &[]).unwrap_err();
        assert!(e.to_string().contains("@MISSING@"));
        assert_eq!(
            fill("t", "mail a@b.c @X@", &[("X", "1".into())]).unwrap(),
            "mail a@b.c 1"
        );
    }
}
