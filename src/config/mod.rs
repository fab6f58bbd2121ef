//! The TOML configuration: schema, `--set` overrides, validation and derived quantities.
//!
//! One schema serves both models. `model.kind` says which (`"seed"`, the default, so the seed's
//! `data/simplebalance.toml` loads as it is, or `"nxtway"`). A seed file needs `[physical]`,
//! `[actuator]`, `[sim]` and `[tune]`; an `nxtway` file needs `[robot]` ([`Robot`]) and leaves
//! the seed's sections out. A key of the other model is refused, saying which model it belongs
//! to. `[deploy]`, `[run]`, `[virtual]` and `[gyro]` serve both, and have defaults.
//!
//! A config holds what a person measured, in the units they measured it in (the unit is in each key
//! name). Everything derived from it (the state-space matrices, `deg2m`, the limits in SI units)
//! is computed by [`crate::model`], never typed in. Unknown keys are rejected by their dotted name,
//! and every value is checked by [`Config::validate`], whose [`ConfigError`] names the key, the
//! value and the rule it broke.

use serde::{Deserialize, Serialize};
use std::fmt;
use std::path::Path;

mod convert;
pub mod edit;
pub mod result;
mod robot;

pub use crate::control::cost::CostKind;
pub use crate::control::design::{Pole, ZnRule};
pub use crate::control::tune::Method;
pub use crate::model::sim::Integrator;
pub use crate::nxc::deploy::Deploy;
pub use crate::nxc::flight::FLIGHT_FILE;
pub use crate::optim::pedersen::Variant;

pub use robot::{
    Aggregate, Robot, RobustSettings, ServoLqrSettings, Spread, VirtualRobot,
    DEFAULT_FALLEN_PITCH_RAD, NXTWAY_GS_Q, NXTWAY_GS_R, NXTWAY_GS_SPEED_GAIN_SCALE, PWM_OFFSET_V,
    PWM_SCALE_V_PER_MV,
};

/// The seed's SimpleBalance config, embedded so `nxtbal tune` works with no file at all.
pub const SEED_CONFIG_TOML: &str = include_str!("../../data/simplebalance.toml");

/// The NXTway-GS robot file (`model.kind = "nxtway"`), embedded for `nxtbal init --model nxtway`.
pub const NXTWAY_CONFIG_TOML: &str = include_str!("../../data/nxtway-gs.toml");

/// The NXTway-GS robot as the embedded template (`data/nxtway-gs.toml`) gives it in `[robot]`:
/// the built-in value a key of `[virtual.robot]` left out takes. The numbers live in the template
/// only.
pub fn builtin_robot() -> &'static Robot {
    static ROBOT: std::sync::OnceLock<Robot> = std::sync::OnceLock::new();
    ROBOT.get_or_init(|| {
        let table: toml::Table =
            toml::from_str(NXTWAY_CONFIG_TOML).expect("the embedded NXTway-GS template parses");
        table["robot"]
            .clone()
            .try_into()
            .expect("the embedded NXTway-GS template has a valid [robot]")
    })
}

/// Which model a config describes (`[model] kind`).
#[derive(Debug, Clone, Copy, PartialEq, Eq, Serialize, Deserialize, Default)]
#[serde(rename_all = "lowercase")]
pub enum ModelKind {
    /// The seed's pendulum on a moving base (`[physical]`, `[actuator]`, `[sim]`, `[tune]`).
    #[default]
    Seed,
    /// The NXTway-GS robot with DC motors (`[robot]`).
    Nxtway,
}

impl ModelKind {
    /// The name used in the config and on the command line.
    pub fn name(self) -> &'static str {
        match self {
            ModelKind::Seed => "seed",
            ModelKind::Nxtway => "nxtway",
        }
    }

    /// The commented template robot file of this model (the embedded `data/` file).
    pub fn template(self) -> &'static str {
        match self {
            ModelKind::Seed => SEED_CONFIG_TOML,
            ModelKind::Nxtway => NXTWAY_CONFIG_TOML,
        }
    }
}

/// The sections only one model has, and that model.
const MODEL_SECTIONS: [(&str, ModelKind); 5] = [
    ("physical", ModelKind::Seed),
    ("actuator", ModelKind::Seed),
    ("sim", ModelKind::Seed),
    ("tune", ModelKind::Seed),
    ("robot", ModelKind::Nxtway),
];

/// The `[model]` table.
#[derive(Debug, Clone, PartialEq, Eq, Default, Serialize, Deserialize)]
#[serde(deny_unknown_fields, default)]
pub struct Model {
    /// `"seed"` (the default) or `"nxtway"`.
    pub kind: ModelKind,
}

impl Model {
    /// Whether this is the default (seed) model, left out of the TOML.
    pub fn is_default(&self) -> bool {
        self.kind == ModelKind::Seed
    }
}

/// A whole nxtbal configuration.
///
/// On an `nxtway` config the seed's sections (`physical`, `actuator`, `sim`, `tune`) hold the
/// seed's values, are never written out and cannot be set; `robot` is `Some` exactly when
/// `model.kind` is `"nxtway"`.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct Config {
    /// Which model the file describes.
    #[serde(default, skip_serializing_if = "Model::is_default")]
    pub model: Model,
    /// Physical constants of the robot.
    pub physical: Physical,
    /// Actuator saturations (from `motor-test`).
    pub actuator: Actuator,
    /// Fixed-step simulation settings.
    pub sim: Sim,
    /// Gain tuning settings.
    pub tune: Tune,
    /// The virtual brick (`--brick sim`).
    #[serde(rename = "virtual", default)]
    pub virtual_brick: VirtualBrick,
    /// The balancing program `deploy` generates, compiles and uploads. Left out of the TOML
    /// (and so of the config hash) while it holds the defaults, so older results still load.
    #[serde(default, skip_serializing_if = "Deploy::is_default")]
    pub deploy: Deploy,
    /// The deployed loop as `run --sim` simulates it.
    #[serde(default)]
    pub run: RunSettings,
    /// Gyro figures measured on the robot (`calibrate`, `gyro-idle --write-config`).
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub gyro: Option<MeasuredGyro>,
    /// The NXTway-GS robot (`model.kind = "nxtway"` only).
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub robot: Option<Robot>,
    /// Which brick to talk to when `--brick` and `NXTBAL_BRICK` are not given. Left out of the
    /// TOML (and so of the config hash) while empty.
    #[serde(default, skip_serializing_if = "BrickDefaults::is_default")]
    pub brick: BrickDefaults,
}

/// `[brick]`: the default brick.
#[derive(Debug, Clone, PartialEq, Eq, Default, Serialize, Deserialize)]
#[serde(deny_unknown_fields, default)]
pub struct BrickDefaults {
    /// A `--brick` value (usb, usb:SERIAL, bt:PATH, tcp:HOST:PORT, sim); empty means usb. Checked
    /// where it is used, by the brick selection.
    pub default: String,
}

impl BrickDefaults {
    /// Whether it is empty (then the section is left out of the TOML).
    pub fn is_default(&self) -> bool {
        self.default.is_empty()
    }
}

/// What `run --sim` adds to the deployed program (whose loop period, EMA weight, power gain
/// and motor sign come from `[deploy]`).
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields, default)]
pub struct RunSettings {
    /// Sensor reading and computing per loop, ms (the seed measured about 16); a loop never runs
    /// faster than this, whatever `deploy.loop_period_ms` asks.
    pub overhead_ms: f64,
    /// |pitch| above this is a fall, deg.
    pub fall_angle_deg: f64,
    /// Pitch at the start, deg.
    pub initial_pitch_deg: f64,
    /// Size of `--push`: a sudden change of the pitch rate, deg/s.
    pub push_rate_deg_s: f64,
    /// A shift of the gyro's offset between the program's calibration and its start, counts
    /// (≈ deg/s): the error the calibration leaves (a warming gyro), which the program's EMA
    /// then has to follow. 0 by default.
    pub gyro_offset_error_counts: f64,
}

impl Default for RunSettings {
    fn default() -> Self {
        RunSettings {
            overhead_ms: 16.0,
            fall_angle_deg: 30.0,
            initial_pitch_deg: 1.0,
            push_rate_deg_s: 20.0,
            gyro_offset_error_counts: 0.0,
        }
    }
}

/// Gyro figures measured on the real robot.
#[derive(Debug, Clone, PartialEq, Default, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct MeasuredGyro {
    /// Offset found by `calibrate`, counts.
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub offset_counts: Option<f64>,
    /// White noise from `gyro-idle`, counts.
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub noise_std_counts: Option<f64>,
    /// Drift from `gyro-idle`, counts per minute.
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub drift_counts_per_min: Option<f64>,
}

/// Which NXC template `deploy` fills: its one place is [`crate::control::program`], re-exported
/// here so the schema's `deploy.template` and a result's `template` keep their values.
pub use crate::control::program::TemplateKind;

/// The virtual brick: its motors, gyro, battery, flash and timing.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields, default)]
pub struct VirtualBrick {
    /// Seed of the brick's noise streams.
    pub seed: u64,
    /// Brick name (at most 15 characters).
    pub name: String,
    /// Battery voltage, mV.
    pub battery_mv: u32,
    /// Simulated time one command round trip takes in process, ms (USB: a few ms).
    pub command_latency_ms: f64,
    /// An inertia clamped on each DC motor's shaft on the bench, kg m² (0: none): the known
    /// load of `motor-test --added-inertia-kg-m2`. It adds to the motors' own inertia; the
    /// seed's first-order motors and the robot world's wheels ignore it.
    pub bench_load_inertia_kg_m2: f64,
    /// User flash, bytes.
    pub flash_bytes: u32,
    /// Sensor port of the HiTechnic gyro, 1..=4 (S1..S4).
    pub gyro_port: u8,
    /// Sensor port of the HiTechnic accelerometer, 1..=4.
    pub accel_port: u8,
    /// Sensor port of a touch sensor, 1..=4; 0 (the default): none.
    #[serde(skip_serializing_if = "is_no_port")]
    pub touch_port: u8,
    /// When the touch sensor is held down, each `[on_s, off_s]` on the brick's clock (s since
    /// it was switched on). Empty (the default): never.
    #[serde(skip_serializing_if = "Vec::is_empty")]
    pub touch_presses: Vec<[f64; 2]>,
    /// Sensor port of a light sensor over the floor, 1..=4; 0 (the default): none.
    #[serde(skip_serializing_if = "is_no_port")]
    pub light_port: u8,
    /// The floor's reflectance as the light sensor's percent reading (lamp on), 0..=100.
    #[serde(skip_serializing_if = "is_default_floor_pct")]
    pub light_floor_pct: f64,
    /// The seed file's motors (all three alike, first order). On a robot file the motors are
    /// `[virtual.robot]`'s DC motors, and these keys are refused.
    pub motor: VirtualMotor,
    /// The robot the brick's world simulates on a robot file (`model.kind = "nxtway"`): the
    /// truth, apart from the file's `[robot]` belief. See [`Config::virtual_robot`].
    #[serde(skip_serializing_if = "VirtualRobot::is_empty")]
    pub robot: VirtualRobot,
    /// The gyro: the truth, apart from the `[gyro]` a measurement stores.
    pub gyro: VirtualGyro,
    /// How `nxtbal brick serve --sim` treats its clients.
    pub server: VirtualServer,
    /// What the brick sits in: `bench` (motors spin free, the robot is held) or `robot` (the
    /// config's robot stands on the floor and its wheels are motors `deploy.left_motor_port` and
    /// `deploy.right_motor_port`).
    pub world: WorldKind,
    /// The VM's cost table for the programs the brick runs: a file `nxtbal vm fit-timing`
    /// wrote from a real brick's timing.csv; empty: the default, an estimate derived from one
    /// published figure.
    pub vm_costs_file: String,
    /// The pushes the robot world gives the robot, each `[s after the release, pitch-rate
    /// change deg/s]` (`run --brick sim --push T` adds one). Empty (the default): none.
    #[serde(skip_serializing_if = "Vec::is_empty")]
    pub pushes: Vec<[f64; 2]>,
    /// The robot world's actuator delay beyond the firmware's own, whole ms: the wheels feel a
    /// power this long after the output module applies it (a slower H-bridge, a real robot's
    /// unmodelled lag). Part of the truth; 0 (the default): none.
    #[serde(skip_serializing_if = "is_zero_ms")]
    pub output_delay_ms: u32,
}

fn is_zero_ms(n: &u32) -> bool {
    *n == 0
}

fn is_no_port(p: &u8) -> bool {
    *p == 0
}

fn is_default_floor_pct(pct: &f64) -> bool {
    *pct == crate::virtual_brick::BrickSettings::default()
        .sensors
        .light_floor_pct
}

/// What the virtual brick sits in (`virtual.world`).
#[derive(Debug, Clone, Copy, PartialEq, Eq, Serialize, Deserialize, Default)]
#[serde(rename_all = "kebab-case")]
pub enum WorldKind {
    /// Motors spin free and the robot is held still: what `motor-test` and `gyro-idle` need.
    #[default]
    Bench,
    /// The robot of the config stands on the floor: a deployed program balances it (or not).
    Robot,
}

/// The served virtual brick's session rules.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields, default)]
pub struct VirtualServer {
    /// A session that completes no telegram (or takes no reply) for this long is closed, s.
    pub idle_timeout_s: f64,
    /// Most of the brick's 16 file handles one session may hold open at once. Left out of the
    /// TOML (and so of the config hash) at its default, so older results still match.
    #[serde(skip_serializing_if = "is_default_handles_per_session")]
    pub handles_per_session: usize,
}

fn is_default_handles_per_session(n: &usize) -> bool {
    *n == VirtualServer::default().handles_per_session
}

impl Default for VirtualServer {
    fn default() -> Self {
        VirtualServer {
            idle_timeout_s: 30.0,
            handles_per_session: 8,
        }
    }
}

impl Default for VirtualBrick {
    /// The firmware's defaults ([`crate::virtual_brick::BrickSettings`]'s).
    fn default() -> Self {
        let b = crate::virtual_brick::BrickSettings::default();
        VirtualBrick {
            seed: b.seed,
            name: b.name,
            battery_mv: b.battery_mv,
            command_latency_ms: b.command_latency_ms,
            bench_load_inertia_kg_m2: b.bench_load_inertia_kg_m2,
            flash_bytes: b.flash_bytes,
            gyro_port: b.gyro_port,
            accel_port: b.accel_port,
            touch_port: 0,
            touch_presses: Vec::new(),
            light_port: 0,
            light_floor_pct: b.sensors.light_floor_pct,
            motor: VirtualMotor::default(),
            robot: VirtualRobot::default(),
            gyro: VirtualGyro::default(),
            server: VirtualServer::default(),
            world: WorldKind::Bench,
            vm_costs_file: String::new(),
            pushes: Vec::new(),
            output_delay_ms: 0,
        }
    }
}

/// A virtual NXT motor: first order.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields, default)]
pub struct VirtualMotor {
    /// Steady speed at power 100, deg/s (the seed measured 900).
    pub no_load_speed_deg_s: f64,
    /// Time constant when driven or braked, s.
    pub time_constant_s: f64,
    /// Time constant when coasting, s.
    pub coast_time_constant_s: f64,
}

impl Default for VirtualMotor {
    fn default() -> Self {
        let m = crate::virtual_brick::BrickSettings::default().motor;
        VirtualMotor {
            no_load_speed_deg_s: m.no_load_speed_deg_s,
            time_constant_s: m.time_constant_s,
            coast_time_constant_s: m.coast_time_constant_s,
        }
    }
}

/// A virtual HiTechnic gyro.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields, default)]
pub struct VirtualGyro {
    /// Output at rest at power-on, counts.
    pub offset_counts: f64,
    /// White noise, standard deviation in counts.
    pub noise_std_counts: f64,
    /// Drift of the offset, counts per minute.
    pub drift_counts_per_min: f64,
    /// Sensitivity, counts per deg/s.
    pub counts_per_deg_s: f64,
}

impl Default for VirtualGyro {
    fn default() -> Self {
        let g = crate::virtual_brick::BrickSettings::default().gyro;
        VirtualGyro {
            offset_counts: g.offset_counts,
            noise_std_counts: g.noise_std_counts,
            drift_counts_per_min: g.drift_counts_per_min,
            counts_per_deg_s: g.counts_per_deg_s,
        }
    }
}

/// Physical constants, as in the seed's simplebalance_env.m.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct Physical {
    /// Acceleration due to gravity, m/s².
    pub gravity_m_s2: f64,
    /// Length of the moment arm from the axle to the point mass, m.
    pub arm_length_m: f64,
    /// Mass of the point (the body), g.
    pub point_mass_g: f64,
    /// Mass of the base, g.
    pub base_mass_g: f64,
    /// Wheel diameter, mm.
    pub wheel_diameter_mm: f64,
}

/// Actuator limits in wheel degrees, as the motor test measures them.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct Actuator {
    /// Largest wheel speed, deg/s.
    pub max_velocity_deg_s: f64,
    /// Largest wheel acceleration, deg/s².
    pub max_accel_deg_s2: f64,
    /// Apply the saturations (`false` gives the ideal actuator).
    #[serde(default = "yes")]
    pub saturation: bool,
}

fn yes() -> bool {
    true
}

/// Simulation settings.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct Sim {
    /// Simulated time, s.
    pub duration_s: f64,
    /// Time between logged samples, s (a whole multiple of `step_s`).
    pub log_period_s: f64,
    /// Integration step, s.
    pub step_s: f64,
    /// Integration method.
    pub integrator: Integrator,
    /// Initial state `[theta_rad, theta_dot_rad_s]`.
    pub initial_state: Vec<f64>,
}

/// Tuning settings.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct Tune {
    /// Tuning method.
    pub method: Method,
    /// Cost to minimise (PSO and MOL; reported for the others).
    pub cost: CostKind,
    /// Seed of the optimiser's random stream.
    pub seed: u64,
    /// Evaluation budget, counting the initial swarm.
    pub evaluations: u64,
    /// Pedersen parameter-set variant.
    #[serde(default = "variant_a")]
    pub variant: Variant,
    /// Swarm size, overriding Pedersen's table.
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub swarm_size: Option<usize>,
    /// Lower corner of the initial swarm.
    pub init_min: Vec<f64>,
    /// Upper corner of the initial swarm.
    pub init_max: Vec<f64>,
    /// Optional lower search bound.
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub bounds_min: Option<Vec<f64>>,
    /// Optional upper search bound.
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub bounds_max: Option<Vec<f64>>,
    /// Stop once the best cost is at or below this.
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub target_cost: Option<f64>,
    /// LQR weights (also the `quadratic` cost's).
    pub lqr: Lqr,
    /// Pole-placement targets.
    pub place: Place,
    /// Ziegler–Nichols settings.
    pub zn: Zn,
}

fn variant_a() -> Variant {
    Variant::A
}

/// LQR weights.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct Lqr {
    /// Diagonal of Q.
    pub q: Vec<f64>,
    /// Weight R on the (single) input.
    pub r: f64,
}

/// Pole-placement targets.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct Place {
    /// Desired closed-loop poles (complex ones in conjugate pairs).
    pub poles: Vec<Pole>,
}

/// Ziegler–Nichols settings.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct Zn {
    /// Ultimate (critical) gain Ku.
    pub ultimate_gain: f64,
    /// Ultimate oscillation period Tu, s.
    pub ultimate_period_s: f64,
    /// Which row of the table.
    pub rule: ZnRule,
}

/// A config that could not be read or broke a rule. Names the key, the value and the rule.
#[derive(Debug, Clone, PartialEq, thiserror::Error)]
pub enum ConfigError {
    /// TOML syntax error.
    #[error("{origin}: not valid TOML: {message}")]
    Syntax {
        /// Where the text came from.
        origin: String,
        /// The parser's message (with line and column).
        message: String,
    },
    /// The file could not be read.
    #[error("{origin}: cannot read it: {message}")]
    Unreadable {
        /// The path.
        origin: String,
        /// Why.
        message: String,
    },
    /// A key the schema does not have, a missing key, or a value of the wrong type.
    #[error("{origin}: key `{key}`: {message}")]
    Schema {
        /// Where the text came from.
        origin: String,
        /// The dotted key.
        key: String,
        /// What is wrong.
        message: String,
    },
    /// A value that breaks a rule.
    #[error("`{key}` = {value} is invalid: {rule}")]
    Invalid {
        /// The dotted key.
        key: String,
        /// The value found.
        value: String,
        /// The rule it broke.
        rule: String,
    },
    /// A malformed `--set` argument.
    #[error("--set {arg}: {message}")]
    Override {
        /// The whole argument.
        arg: String,
        /// What is wrong.
        message: String,
    },
}

/// Most samples a simulation logs (`sim.duration_s / sim.log_period_s`): 1,000 s at 1 ms, about
/// 100 MB of samples in memory and more in the CSV; the steps are bounded separately (1e9).
pub const MAX_SIM_SAMPLES: f64 = 1e6;

/// Most evaluations a tune may ask for: about 7 minutes at the ~12,000 evaluations/s measured
/// for the seed's tune on a shared 2-core machine.
pub const MAX_EVALUATIONS: u64 = 5_000_000;
/// An NXT's whole flash, bytes (256 KiB): the most a virtual brick has, and the most a real one
/// can report (`nxt::brick` checks sizes against it).
pub const NXT_FLASH_BYTES: u32 = crate::nxt::brick::NXT_FLASH_BYTES as u32;
/// Largest swarm (a few MB of particles).
pub const MAX_SWARM_SIZE: usize = 100_000;

fn invalid(key: &str, value: impl fmt::Debug, rule: &str) -> ConfigError {
    ConfigError::Invalid {
        key: key.to_string(),
        value: format!("{value:?}"),
        rule: rule.to_string(),
    }
}

impl VirtualBrick {
    /// `virtual.touch_port`, `virtual.touch_presses`, `virtual.light_port` and
    /// `virtual.light_floor_pct`: the ports 0 (none) or a port no other sensor uses, the
    /// presses finite and each released after it is pressed, the floor a percent.
    fn validate_bench_sensors(&self) -> Result<(), ConfigError> {
        let taken = [self.gyro_port, self.accel_port];
        for (key, port) in [
            ("virtual.touch_port", self.touch_port),
            ("virtual.light_port", self.light_port),
        ] {
            if port > 4 {
                return Err(invalid(
                    key,
                    port,
                    "must be 0 (none) or a sensor port 1..=4",
                ));
            }
            if port != 0 && taken.contains(&port) {
                return Err(invalid(
                    key,
                    port,
                    "must differ from virtual.gyro_port and virtual.accel_port",
                ));
            }
        }
        if self.touch_port != 0 && self.touch_port == self.light_port {
            return Err(invalid(
                "virtual.light_port",
                self.light_port,
                "must differ from virtual.touch_port",
            ));
        }
        for press in &self.touch_presses {
            let [on, off] = *press;
            if !(on.is_finite() && off.is_finite() && on >= 0.0 && off > on) {
                return Err(invalid(
                    "virtual.touch_presses",
                    press,
                    "each [on_s, off_s] must have 0 <= on_s < off_s, both finite",
                ));
            }
        }
        if !(0.0..=100.0).contains(&self.light_floor_pct) {
            return Err(invalid(
                "virtual.light_floor_pct",
                self.light_floor_pct,
                "must be a percent, 0..=100",
            ));
        }
        Ok(())
    }
}

impl Deploy {
    fn validate(&self) -> Result<(), ConfigError> {
        if !crate::io::names::valid_program_name(&self.program) {
            return Err(invalid(
                "deploy.program",
                &self.program,
                "must end in .rxe and be at most 19 printable ASCII characters without spaces, \
                 wildcards or path characters (/ \\ : * ? \" < > |)",
            ));
        }
        if !(1..=1000).contains(&self.loop_period_ms) {
            return Err(invalid(
                "deploy.loop_period_ms",
                self.loop_period_ms,
                "must be in 1..=1000",
            ));
        }
        if !(256..=NXT_FLASH_BYTES).contains(&self.flight_recorder_bytes) {
            return Err(invalid(
                "deploy.flight_recorder_bytes",
                self.flight_recorder_bytes,
                &format!(
                    "must be in 256..={NXT_FLASH_BYTES} (at least one 256-byte page, at most an \
                     NXT's whole flash)"
                ),
            ));
        }
        if !(1..=4).contains(&self.gyro_port) {
            return Err(invalid(
                "deploy.gyro_port",
                self.gyro_port,
                "must be 1..=4 (S1..S4)",
            ));
        }
        for (key, port) in [
            ("deploy.left_motor_port", &self.left_motor_port),
            ("deploy.right_motor_port", &self.right_motor_port),
        ] {
            if !["A", "B", "C"].contains(&port.as_str()) {
                return Err(invalid(key, port, "must be \"A\", \"B\" or \"C\""));
            }
        }
        if self.left_motor_port == self.right_motor_port {
            return Err(invalid(
                "deploy.right_motor_port",
                &self.right_motor_port,
                "must differ from deploy.left_motor_port",
            ));
        }
        if !(self.gyro_ema_weight.is_finite() && (0.0..1.0).contains(&self.gyro_ema_weight)) {
            return Err(invalid(
                "deploy.gyro_ema_weight",
                self.gyro_ema_weight,
                "must be in [0, 1) (0 freezes the calibrated offset)",
            ));
        }
        if self.fall_time_ms == 0 || self.fall_time_ms > 60_000 {
            return Err(invalid(
                "deploy.fall_time_ms",
                self.fall_time_ms,
                "must be in 1..=60000",
            ));
        }
        positive("deploy.power_per_deg_s", self.power_per_deg_s)?;
        if self.motor_sign != 1 && self.motor_sign != -1 {
            return Err(invalid(
                "deploy.motor_sign",
                self.motor_sign,
                "must be 1 or -1 (-1 when the motors are mounted backwards)",
            ));
        }
        if let Some(v) = self.htway_gains.iter().find(|v| !v.is_finite()) {
            return Err(invalid(
                "deploy.htway_gains",
                v,
                "entries must be finite numbers",
            ));
        }
        Ok(())
    }
}

impl Config {
    /// The seed's config (embedded copy of `data/simplebalance.toml`).
    pub fn seed() -> Config {
        Config::from_toml_str(SEED_CONFIG_TOML, "embedded simplebalance.toml", &[])
            .expect("the embedded seed config is valid")
    }

    /// The NXTway-GS robot file (embedded copy of `data/nxtway-gs.toml`).
    pub fn nxtway() -> Config {
        Config::from_toml_str(NXTWAY_CONFIG_TOML, "embedded nxtway-gs.toml", &[])
            .expect("the embedded NXTway-GS config is valid")
    }

    /// The model this config describes.
    pub fn kind(&self) -> ModelKind {
        self.model.kind
    }

    /// The robot the virtual brick simulates (its truth) on a robot file: the model's built-in
    /// robot ([`builtin_robot`]) with the keys of `[virtual.robot]` in place; never the file's
    /// `[robot]` (the belief). `None` on a seed file, whose virtual motors are `[virtual.motor]`.
    pub fn virtual_robot(&self) -> Option<Robot> {
        match self.kind() {
            ModelKind::Nxtway => Some(self.virtual_brick.robot.over(builtin_robot())),
            ModelKind::Seed => None,
        }
    }

    /// The `[robot]` section, or an error naming what is missing on a seed config.
    pub fn robot(&self) -> Result<&Robot, ConfigError> {
        self.robot.as_ref().ok_or_else(|| ConfigError::Schema {
            origin: "the config".into(),
            key: "model.kind".into(),
            message:
                "is \"seed\": this needs a robot file (model.kind = \"nxtway\" with a [robot] \
                      table; `nxtbal init --model nxtway` writes one)"
                    .into(),
        })
    }

    /// The wheel diameter, mm: `physical.wheel_diameter_mm` on the seed, `2 robot.wheel_radius_m`
    /// on the NXTway-GS robot.
    pub fn wheel_diameter_mm(&self) -> f64 {
        match &self.robot {
            Some(r) => r.wheel_radius_m * 2000.0,
            None => self.physical.wheel_diameter_mm,
        }
    }

    /// Reads a config file and applies `--set key=value` overrides, then validates it.
    pub fn load(path: &Path, overrides: &[String]) -> Result<Config, ConfigError> {
        let origin = path.display().to_string();
        let cannot = |e: &dyn fmt::Display| ConfigError::Unreadable {
            origin: origin.clone(),
            message: format!(
                "{e} (`nxtbal init FILE` writes a config; the data/ files are in nxtbal's source)"
            ),
        };
        let bytes = crate::io::read_input_file(path, crate::io::MAX_INPUT_FILE_BYTES)
            .map_err(|e| cannot(&e))?;
        let text = String::from_utf8(bytes).map_err(|e| cannot(&e))?;
        Config::from_toml_str(&text, &origin, overrides)
    }

    /// Parses TOML text, applies overrides (`dotted.key=TOML_VALUE`) and validates.
    pub fn from_toml_str(
        text: &str,
        origin: &str,
        overrides: &[String],
    ) -> Result<Config, ConfigError> {
        let mut table: toml::Table =
            text.parse()
                .map_err(|e: toml::de::Error| ConfigError::Syntax {
                    origin: origin.to_string(),
                    message: e.to_string().trim().to_string(),
                })?;
        // The file must be valid by itself, so a bad key is blamed on the file, not on --set.
        let mut config = from_table(&table, origin)?;
        for arg in overrides {
            apply_override(&mut table, arg)?;
            config = from_table(&table, &format!("--set {arg}"))?;
        }
        config.validate()?;
        Ok(config)
    }

    /// The config as TOML text (all keys of its model, resolved).
    pub fn to_toml_string(&self) -> String {
        if self.kind() == ModelKind::Seed {
            return toml::to_string(self).expect("a config always serialises");
        }
        let mut table = toml::Table::try_from(self).expect("a config always serialises");
        for (section, owner) in MODEL_SECTIONS {
            if owner != self.kind() {
                table.remove(section);
            }
        }
        toml::to_string(&table).expect("a config always serialises")
    }

    /// SHA-256 of the resolved config's TOML, in hex: identifies the exact inputs of a run.
    pub fn hash_hex(&self) -> String {
        crate::io::sha256_hex(self.to_toml_string().as_bytes())
    }

    /// Checks every value against its rule.
    pub fn validate(&self) -> Result<(), ConfigError> {
        match (self.kind(), &self.robot) {
            (ModelKind::Nxtway, Some(robot)) => robot.validate()?,
            (ModelKind::Nxtway, None) => return Err(missing_robot("the config")),
            (ModelKind::Seed, Some(_)) => {
                return Err(ConfigError::Schema {
                    origin: "the config".into(),
                    key: "robot".into(),
                    message: belongs_to(ModelKind::Nxtway, ModelKind::Seed),
                })
            }
            (ModelKind::Seed, None) => {}
        }
        let p = &self.physical;
        positive("physical.gravity_m_s2", p.gravity_m_s2)?;
        positive("physical.arm_length_m", p.arm_length_m)?;
        positive("physical.point_mass_g", p.point_mass_g)?;
        positive("physical.base_mass_g", p.base_mass_g)?;
        positive("physical.wheel_diameter_mm", p.wheel_diameter_mm)?;
        positive(
            "actuator.max_velocity_deg_s",
            self.actuator.max_velocity_deg_s,
        )?;
        positive("actuator.max_accel_deg_s2", self.actuator.max_accel_deg_s2)?;

        let s = &self.sim;
        positive("sim.duration_s", s.duration_s)?;
        positive("sim.log_period_s", s.log_period_s)?;
        positive("sim.step_s", s.step_s)?;
        if s.step_s > s.log_period_s {
            return Err(invalid(
                "sim.step_s",
                s.step_s,
                &format!(
                    "must not be longer than sim.log_period_s ({})",
                    s.log_period_s
                ),
            ));
        }
        if s.log_period_s > s.duration_s {
            return Err(invalid(
                "sim.log_period_s",
                s.log_period_s,
                &format!("must not be longer than sim.duration_s ({})", s.duration_s),
            ));
        }
        whole_multiple("sim.log_period_s", s.log_period_s, "sim.step_s", s.step_s)?;
        whole_multiple(
            "sim.duration_s",
            s.duration_s,
            "sim.log_period_s",
            s.log_period_s,
        )?;
        if s.duration_s / s.step_s > 1e9 {
            return Err(invalid(
                "sim.step_s",
                s.step_s,
                "gives more than 1e9 steps over sim.duration_s; use a longer step",
            ));
        }
        if s.duration_s / s.log_period_s > MAX_SIM_SAMPLES {
            return Err(invalid(
                "sim.log_period_s",
                s.log_period_s,
                &format!(
                    "gives more than {MAX_SIM_SAMPLES:e} logged samples over sim.duration_s ({}); \
                     use a longer log period",
                    s.duration_s
                ),
            ));
        }
        finite_vec("sim.initial_state", &s.initial_state, 2)?;

        let t = &self.tune;
        if !(1..=MAX_EVALUATIONS).contains(&t.evaluations) {
            return Err(invalid(
                "tune.evaluations",
                t.evaluations,
                &format!("must be in 1..={MAX_EVALUATIONS} (the most takes minutes)"),
            ));
        }
        if let Some(n) = t.swarm_size.filter(|n| !(1..=MAX_SWARM_SIZE).contains(n)) {
            return Err(invalid(
                "tune.swarm_size",
                n,
                &format!("must be in 1..={MAX_SWARM_SIZE}"),
            ));
        }
        finite_vec("tune.init_min", &t.init_min, 2)?;
        finite_vec("tune.init_max", &t.init_max, 2)?;
        ordered("tune.init_max", &t.init_min, &t.init_max, "tune.init_min")?;
        match (&t.bounds_min, &t.bounds_max) {
            (None, None) => {}
            (Some(lo), Some(hi)) => {
                finite_vec("tune.bounds_min", lo, 2)?;
                finite_vec("tune.bounds_max", hi, 2)?;
                ordered("tune.bounds_max", lo, hi, "tune.bounds_min")?;
            }
            (Some(lo), None) => {
                return Err(invalid(
                    "tune.bounds_min",
                    lo,
                    "needs tune.bounds_max as well",
                ))
            }
            (None, Some(hi)) => {
                return Err(invalid(
                    "tune.bounds_max",
                    hi,
                    "needs tune.bounds_min as well",
                ))
            }
        }
        if let Some(target) = t.target_cost
            && target.is_nan()
        {
            return Err(invalid("tune.target_cost", target, "must be a number"));
        }
        finite_vec("tune.lqr.q", &t.lqr.q, 2)?;
        if let Some(q) = t.lqr.q.iter().find(|q| **q < 0.0) {
            return Err(invalid("tune.lqr.q", q, "weights must be >= 0"));
        }
        positive("tune.lqr.r", t.lqr.r)?;
        validate_poles(&t.place.poles)?;
        positive("tune.zn.ultimate_gain", t.zn.ultimate_gain)?;
        positive("tune.zn.ultimate_period_s", t.zn.ultimate_period_s)?;

        let v = &self.virtual_brick;
        if v.name.is_empty()
            || v.name.len() > 15
            || !v.name.bytes().all(|b| (0x21..0x7f).contains(&b))
        {
            return Err(invalid(
                "virtual.name",
                &v.name,
                "must be 1 to 15 printable ASCII characters without spaces",
            ));
        }
        if v.battery_mv == 0 || v.battery_mv > 65_535 {
            return Err(invalid(
                "virtual.battery_mv",
                v.battery_mv,
                "must be in 1..=65535",
            ));
        }
        if !(v.command_latency_ms.is_finite() && (0.0..=1000.0).contains(&v.command_latency_ms)) {
            return Err(invalid(
                "virtual.command_latency_ms",
                v.command_latency_ms,
                "must be in 0..=1000 ms",
            ));
        }
        let load = v.bench_load_inertia_kg_m2;
        if !(load.is_finite() && (0.0..=1.0).contains(&load)) {
            return Err(invalid(
                "virtual.bench_load_inertia_kg_m2",
                load,
                "must be in 0..=1 kg m^2",
            ));
        }
        if let Some([at, rate]) = v
            .pushes
            .iter()
            .find(|[at, rate]| !(at.is_finite() && *at >= 0.0 && rate.is_finite()))
        {
            return Err(invalid(
                "virtual.pushes",
                [*at, *rate],
                "each push is [s after the release >= 0, pitch-rate change deg/s], both finite",
            ));
        }
        if v.pushes.len() > 1000 {
            return Err(invalid(
                "virtual.pushes",
                v.pushes.len(),
                "at most 1000 pushes",
            ));
        }
        if v.output_delay_ms > 1000 {
            return Err(invalid(
                "virtual.output_delay_ms",
                v.output_delay_ms,
                "must be in 0..=1000 ms",
            ));
        }
        if v.flash_bytes > NXT_FLASH_BYTES {
            return Err(invalid(
                "virtual.flash_bytes",
                v.flash_bytes,
                &format!("must be at most {NXT_FLASH_BYTES} (an NXT's whole flash)"),
            ));
        }
        if !(v.server.idle_timeout_s.is_finite()
            && v.server.idle_timeout_s > 0.0
            && v.server.idle_timeout_s <= 86_400.0)
        {
            return Err(invalid(
                "virtual.server.idle_timeout_s",
                v.server.idle_timeout_s,
                "must be in (0, 86400] seconds",
            ));
        }
        if !(1..=16).contains(&v.server.handles_per_session) {
            return Err(invalid(
                "virtual.server.handles_per_session",
                v.server.handles_per_session,
                "must be in 1..=16 (the brick has 16 file handles)",
            ));
        }
        for (key, port) in [
            ("virtual.gyro_port", v.gyro_port),
            ("virtual.accel_port", v.accel_port),
        ] {
            if !(1..=4).contains(&port) {
                return Err(invalid(key, port, "must be a sensor port 1..=4 (S1..S4)"));
            }
        }
        if v.gyro_port == v.accel_port {
            return Err(invalid(
                "virtual.accel_port",
                v.accel_port,
                "must differ from virtual.gyro_port",
            ));
        }
        v.validate_bench_sensors()?;
        if self.kind() == ModelKind::Nxtway {
            let d = VirtualMotor::default();
            for (key, got, default) in [
                (
                    "no_load_speed_deg_s",
                    v.motor.no_load_speed_deg_s,
                    d.no_load_speed_deg_s,
                ),
                (
                    "time_constant_s",
                    v.motor.time_constant_s,
                    d.time_constant_s,
                ),
                (
                    "coast_time_constant_s",
                    v.motor.coast_time_constant_s,
                    d.coast_time_constant_s,
                ),
            ] {
                if got != default {
                    return Err(invalid(
                        &format!("virtual.motor.{key}"),
                        got,
                        "is the seed file's first-order motor; on a robot file (model.kind = \
                         \"nxtway\") the virtual motors are the DC motors of [virtual.robot]: set \
                         virtual.robot.motor_inertia_kg_m2, back_emf_v_s_rad, \
                         torque_constant_n_m_a, motor_resistance_ohm or friction_body_motor instead",
                    ));
                }
            }
        }
        if self.kind() == ModelKind::Seed && !v.robot.is_empty() {
            return Err(ConfigError::Schema {
                origin: "the config".into(),
                key: "virtual.robot".into(),
                message:
                    "is the virtual NXTway-GS robot of a robot file (model.kind = \"nxtway\"); \
                          a seed file's virtual brick has the first-order motors of [virtual.motor]"
                        .into(),
            });
        }
        if let Some(truth) = self.virtual_robot() {
            truth.validate().map_err(|e| match e {
                ConfigError::Invalid { key, value, rule } => ConfigError::Invalid {
                    key: format!("virtual.{key}"),
                    value,
                    rule,
                },
                other => other,
            })?;
        }
        positive(
            "virtual.motor.no_load_speed_deg_s",
            v.motor.no_load_speed_deg_s,
        )?;
        positive("virtual.motor.time_constant_s", v.motor.time_constant_s)?;
        positive(
            "virtual.motor.coast_time_constant_s",
            v.motor.coast_time_constant_s,
        )?;
        if !(v.gyro.offset_counts.is_finite() && (0.0..=1023.0).contains(&v.gyro.offset_counts)) {
            return Err(invalid(
                "virtual.gyro.offset_counts",
                v.gyro.offset_counts,
                "must be in 0..=1023 (the 10-bit ADC)",
            ));
        }
        if !(v.gyro.noise_std_counts.is_finite() && v.gyro.noise_std_counts >= 0.0) {
            return Err(invalid(
                "virtual.gyro.noise_std_counts",
                v.gyro.noise_std_counts,
                "must be a finite number >= 0",
            ));
        }
        if !v.gyro.drift_counts_per_min.is_finite() {
            return Err(invalid(
                "virtual.gyro.drift_counts_per_min",
                v.gyro.drift_counts_per_min,
                "must be finite",
            ));
        }
        positive("virtual.gyro.counts_per_deg_s", v.gyro.counts_per_deg_s)?;
        self.deploy.validate()?;
        let r = &self.run;
        if !(r.overhead_ms.is_finite() && (0.0..=1000.0).contains(&r.overhead_ms)) {
            return Err(invalid(
                "run.overhead_ms",
                r.overhead_ms,
                "must be in 0..=1000 ms",
            ));
        }
        if !(r.fall_angle_deg > 0.0 && r.fall_angle_deg < 90.0) {
            return Err(invalid(
                "run.fall_angle_deg",
                r.fall_angle_deg,
                "must be between 0 and 90",
            ));
        }
        if !(r.initial_pitch_deg.is_finite() && r.initial_pitch_deg.abs() < r.fall_angle_deg) {
            return Err(invalid(
                "run.initial_pitch_deg",
                r.initial_pitch_deg,
                "must be finite and within run.fall_angle_deg",
            ));
        }
        if !r.push_rate_deg_s.is_finite() {
            return Err(invalid(
                "run.push_rate_deg_s",
                r.push_rate_deg_s,
                "must be finite",
            ));
        }
        if !(r.gyro_offset_error_counts.is_finite() && r.gyro_offset_error_counts.abs() <= 100.0) {
            return Err(invalid(
                "run.gyro_offset_error_counts",
                r.gyro_offset_error_counts,
                "must be a finite number of counts in -100..=100",
            ));
        }
        if let Some(g) = &self.gyro {
            if let Some(o) = g.offset_counts
                && !(o.is_finite() && (0.0..=1023.0).contains(&o))
            {
                return Err(invalid(
                    "gyro.offset_counts",
                    o,
                    "must be in 0..=1023 (the 10-bit ADC)",
                ));
            }
            if let Some(n) = g.noise_std_counts
                && !(n.is_finite() && n >= 0.0)
            {
                return Err(invalid(
                    "gyro.noise_std_counts",
                    n,
                    "must be a finite number >= 0",
                ));
            }
            if let Some(d) = g.drift_counts_per_min
                && !d.is_finite()
            {
                return Err(invalid("gyro.drift_counts_per_min", d, "must be finite"));
            }
        }
        Ok(())
    }
}

/// The model a config table says it is (`model.kind`, seed when absent).
fn model_kind(table: &toml::Table, origin: &str) -> Result<ModelKind, ConfigError> {
    let schema = |key: &str, message: &str| ConfigError::Schema {
        origin: origin.to_string(),
        key: key.to_string(),
        message: message.to_string(),
    };
    let kind = match table.get("model") {
        None => return Ok(ModelKind::Seed),
        Some(toml::Value::Table(model)) => match model.get("kind") {
            None => return Ok(ModelKind::Seed),
            Some(kind) => kind,
        },
        Some(_) => {
            return Err(schema(
                "model",
                "must be a table ([model] kind = \"nxtway\")",
            ))
        }
    };
    ModelKind::deserialize(kind.clone()).map_err(|_| {
        schema(
            "model.kind",
            &format!("{kind} is not a model: use \"seed\" or \"nxtway\""),
        )
    })
}

fn belongs_to(owner: ModelKind, kind: ModelKind) -> String {
    let hint = match owner {
        ModelKind::Nxtway => {
            "; put `[model] kind = \"nxtway\"` at the top to describe the NXTway-GS robot \
             (`nxtbal init --model nxtway` writes a whole robot file)"
        }
        ModelKind::Seed => "; the NXTway-GS robot is described by [robot] alone",
    };
    format!(
        "belongs to model.kind = \"{}\", and this config is model.kind = \"{}\"{hint}",
        owner.name(),
        kind.name()
    )
}

fn missing_robot(origin: &str) -> ConfigError {
    ConfigError::Schema {
        origin: origin.to_string(),
        key: "robot".into(),
        message: "missing table [robot]: model.kind = \"nxtway\" needs the robot's parameters \
                  (see data/nxtway-gs.toml, or `nxtbal init --model nxtway`)"
            .into(),
    }
}

/// The first dotted key under `prefix` in `value` (the section itself when it is empty).
fn first_leaf(prefix: &str, value: &toml::Value) -> String {
    match value {
        toml::Value::Table(t) => match t.iter().next() {
            Some((k, v)) => first_leaf(&format!("{prefix}.{k}"), v),
            None => prefix.to_string(),
        },
        _ => prefix.to_string(),
    }
}

fn from_table(table: &toml::Table, origin: &str) -> Result<Config, ConfigError> {
    let kind = model_kind(table, origin)?;
    let mut table = table.clone();
    for (section, owner) in MODEL_SECTIONS {
        if let (true, Some(value)) = (owner != kind, table.get(section)) {
            return Err(ConfigError::Schema {
                origin: origin.to_string(),
                key: first_leaf(section, value),
                message: belongs_to(owner, kind),
            });
        }
    }
    if kind == ModelKind::Nxtway {
        if !table.contains_key("robot") {
            return Err(missing_robot(origin));
        }
        // The seed's sections keep the seed's values (for code that reads them unconditionally);
        // they are never written out.
        let seed: toml::Table = SEED_CONFIG_TOML
            .parse()
            .expect("the embedded seed config is TOML");
        for (section, owner) in MODEL_SECTIONS {
            if owner == ModelKind::Seed {
                table.insert(section.to_string(), seed[section].clone());
            }
        }
    }
    let value = toml::Value::Table(table);
    serde_path_to_error::deserialize(value).map_err(|e| {
        let path = e.path().to_string();
        let inner = e.into_inner().to_string();
        // toml appends "in `path`" on a second line; the key is reported separately.
        let message = inner.lines().next().unwrap_or("").trim().to_string();
        // serde_path_to_error names the unknown field itself; make sure of it for any version.
        let top = path == "." || path.is_empty();
        let key = match unknown_field_name(&message).or_else(|| missing_field_name(&message)) {
            Some(field) if top => field,
            Some(field) if !path.ends_with(&field) => format!("{path}.{field}"),
            _ => path,
        };
        let message = with_suggestion(&key, message);
        ConfigError::Schema {
            origin: origin.to_string(),
            key,
            message,
        }
    })
}

fn unknown_field_name(message: &str) -> Option<String> {
    let rest = message.strip_prefix("unknown field `")?;
    Some(rest.split('`').next()?.to_string())
}

/// serde's "unknown field `x`, expected one of `a`, `b`" with the nearest of its keys
/// suggested, as the dotted key to type (`key` is the unknown one's): "unknown field `x` (did you
/// mean `section.a`?), expected …". Unchanged when no key is close.
fn with_suggestion(key: &str, message: String) -> String {
    let Some(field) = unknown_field_name(&message) else {
        return message;
    };
    let Some((head, expected)) = message.split_once("`, expected") else {
        return message;
    };
    let known = expected.split('`').skip(1).step_by(2);
    let Some(near) = nearest_key(&field, known) else {
        return message;
    };
    let section = key.strip_suffix(&field).unwrap_or("");
    format!("{head}` (did you mean `{section}{near}`?), expected{expected}")
}

/// The key of `known` nearest `typed` by edit distance (transpositions count one), when it is
/// close: at most one edit for every three characters of the longer name, rounded up from two
/// (`rr` is near `r`, `x` near nothing). The first of equals wins.
fn nearest_key<'a>(typed: &str, known: impl Iterator<Item = &'a str>) -> Option<&'a str> {
    known
        .map(|k| (strsim::damerau_levenshtein(typed, k), k))
        .filter(|&(d, k)| d > 0 && 3 * d <= typed.chars().count().max(k.chars().count()) + 1)
        .min_by_key(|&(d, _)| d)
        .map(|(_, k)| k)
}

fn missing_field_name(message: &str) -> Option<String> {
    let rest = message.strip_prefix("missing field `")?;
    Some(rest.split('`').next()?.to_string())
}

fn apply_override(table: &mut toml::Table, arg: &str) -> Result<(), ConfigError> {
    let fail = |message: String| ConfigError::Override {
        arg: arg.to_string(),
        message,
    };
    let (key, raw) = arg
        .split_once('=')
        .ok_or_else(|| fail("expected dotted.key=TOML_VALUE, e.g. sim.step_s=0.001".into()))?;
    let key = key.trim();
    let parts: Vec<&str> = key.split('.').collect();
    if key.is_empty() || parts.iter().any(|p| p.is_empty()) {
        return Err(fail(format!("`{key}` is not a dotted key")));
    }
    let value: toml::Value = {
        let doc: toml::Table = format!("v = {}", raw.trim()).parse().map_err(|_| {
            fail(format!(
                "`{}` is not a TOML value (quote strings, and quote them again for the shell: --set 'key=\"text\"')",
                raw.trim()
            ))
        })?;
        doc["v"].clone()
    };
    let mut node = table;
    for part in &parts[..parts.len() - 1] {
        let entry = node
            .entry(part.to_string())
            .or_insert_with(|| toml::Value::Table(toml::Table::new()));
        node = entry
            .as_table_mut()
            .ok_or_else(|| fail(format!("`{part}` is a value, not a section")))?;
    }
    node.insert(parts[parts.len() - 1].to_string(), value);
    Ok(())
}

fn positive(key: &str, value: f64) -> Result<(), ConfigError> {
    if value.is_finite() && value > 0.0 {
        Ok(())
    } else {
        Err(invalid(key, value, "must be a finite number > 0"))
    }
}

fn finite_vec(key: &str, values: &[f64], len: usize) -> Result<(), ConfigError> {
    if values.len() != len {
        return Err(invalid(
            key,
            values,
            &format!("must have {len} entries, one per state"),
        ));
    }
    if let Some(v) = values.iter().find(|v| !v.is_finite()) {
        return Err(invalid(key, v, "entries must be finite numbers"));
    }
    Ok(())
}

fn ordered(key: &str, lo: &[f64], hi: &[f64], lo_key: &str) -> Result<(), ConfigError> {
    if lo.iter().zip(hi).any(|(l, h)| h <= l) {
        return Err(invalid(
            key,
            hi,
            &format!("every entry must be greater than {lo_key}'s ({lo:?})"),
        ));
    }
    Ok(())
}

fn whole_multiple(key: &str, value: f64, of_key: &str, of: f64) -> Result<(), ConfigError> {
    let ratio = value / of;
    if (ratio - ratio.round()).abs() > 1e-6 * ratio.max(1.0) {
        return Err(invalid(
            key,
            value,
            &format!("must be a whole multiple of {of_key} ({of})"),
        ));
    }
    Ok(())
}

fn validate_poles(poles: &[Pole]) -> Result<(), ConfigError> {
    let key = "tune.place.poles";
    if poles.len() != 2 {
        return Err(invalid(key, poles, "must list 2 poles, one per state"));
    }
    for p in poles {
        let (re, im) = p.parts();
        if !re.is_finite() || !im.is_finite() {
            return Err(invalid(key, p, "poles must be finite"));
        }
    }
    // Complex poles must come as conjugate pairs so the gains are real.
    let mut unmatched: Vec<(f64, f64)> = poles
        .iter()
        .map(|p| p.parts())
        .filter(|(_, im)| *im != 0.0)
        .collect();
    while let Some((re, im)) = unmatched.pop() {
        match unmatched.iter().position(|(r, i)| {
            (*r - re).abs() <= 1e-12 * re.abs().max(1.0) && (*i + im).abs() <= 1e-12 * im.abs()
        }) {
            Some(i) => {
                unmatched.swap_remove(i);
            }
            None => {
                return Err(invalid(
                    key,
                    [re, im],
                    "a complex pole needs its conjugate [re, -im] in the list",
                ))
            }
        }
    }
    Ok(())
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn the_bench_sensors_keys_are_validated_naming_the_key() {
        for (arg, key) in [
            ("virtual.touch_port=5", "virtual.touch_port"),
            ("virtual.touch_port=4", "virtual.touch_port"), // the gyro's
            ("virtual.light_port=1", "virtual.light_port"), // the accelerometer's
            ("virtual.light_floor_pct=101.0", "virtual.light_floor_pct"),
            (
                "virtual.touch_presses=[[2.0, 1.0]]",
                "virtual.touch_presses",
            ),
        ] {
            match Config::from_toml_str(SEED_CONFIG_TOML, "seed", &[arg.into()]).unwrap_err() {
                ConfigError::Invalid { key: k, .. } => assert_eq!(k, key, "{arg}"),
                other => panic!("{arg}: unexpected {other:?}"),
            }
        }
        let both = ["virtual.touch_port=2".into(), "virtual.light_port=2".into()];
        match Config::from_toml_str(SEED_CONFIG_TOML, "seed", &both).unwrap_err() {
            ConfigError::Invalid { key, .. } => assert_eq!(key, "virtual.light_port"),
            other => panic!("unexpected {other:?}"),
        }
        // Left out at their defaults, so the seed's TOML (and its hash) does not change.
        let seed = Config::seed().to_toml_string();
        assert!(
            !seed.contains("touch_") && !seed.contains("light_"),
            "{seed}"
        );
    }

    #[test]
    fn seed_config_parses_and_round_trips() {
        let c = Config::seed();
        let again = Config::from_toml_str(&c.to_toml_string(), "round trip", &[]).unwrap();
        assert_eq!(c, again);
        assert_eq!(c.hash_hex(), again.hash_hex());
    }

    #[test]
    fn override_replaces_a_value() {
        let c =
            Config::from_toml_str(SEED_CONFIG_TOML, "seed", &["sim.step_s=0.001".into()]).unwrap();
        assert_eq!(c.sim.step_s, 0.001);
    }

    #[test]
    fn override_of_unknown_key_names_it() {
        let e = Config::from_toml_str(SEED_CONFIG_TOML, "seed", &["sim.stepp_s=0.001".into()])
            .unwrap_err();
        match e {
            ConfigError::Schema { key, .. } => assert_eq!(key, "sim.stepp_s"),
            other => panic!("unexpected {other:?}"),
        }
    }

    #[test]
    fn deploy_section_is_validated_by_key_and_hidden_when_default() {
        let c = Config::seed();
        assert!(!c.to_toml_string().contains("[deploy]"));
        assert!(c.deploy.flight_recorder);
        assert_eq!(
            c.deploy.flight_file(),
            Some((FLIGHT_FILE, c.deploy.flight_recorder_bytes))
        );
        // The recorder's keys set: written; at their defaults: left out (the hash stays).
        let off = Config::from_toml_str(
            SEED_CONFIG_TOML,
            "seed",
            &["deploy.flight_recorder=false".into()],
        )
        .unwrap();
        assert!(off.to_toml_string().contains("flight_recorder = false"));
        assert_eq!(off.deploy.flight_file(), None);
        let mut loop8 = Config::seed();
        loop8.deploy.loop_period_ms = 8;
        assert!(!loop8.to_toml_string().contains("flight_recorder"));
        for (arg, key) in [
            ("deploy.motor_sign=2", "deploy.motor_sign"),
            (
                "deploy.program=\"far_too_long_a_name.rxe\"",
                "deploy.program",
            ),
            ("deploy.right_motor_port=\"B\"", "deploy.right_motor_port"),
            ("deploy.gyro_ema_weight=1.5", "deploy.gyro_ema_weight"),
            (
                "deploy.flight_recorder_bytes=100",
                "deploy.flight_recorder_bytes",
            ),
            (
                "deploy.flight_recorder_bytes=300000",
                "deploy.flight_recorder_bytes",
            ),
        ] {
            match Config::from_toml_str(SEED_CONFIG_TOML, "seed", &[arg.into()]).unwrap_err() {
                ConfigError::Invalid { key: k, .. } => assert_eq!(k, key, "{arg}"),
                other => panic!("{arg}: unexpected {other:?}"),
            }
        }
        let e = Config::from_toml_str(SEED_CONFIG_TOML, "seed", &["deploy.nbcpath=\"x\"".into()])
            .unwrap_err();
        assert!(
            matches!(e, ConfigError::Schema { ref key, .. } if key == "deploy.nbcpath"),
            "{e:?}"
        );
        let set = Config::from_toml_str(
            SEED_CONFIG_TOML,
            "seed",
            &["deploy.loop_period_ms=8".into()],
        )
        .unwrap();
        assert_eq!(set.deploy.loop_period_ms, 8);
        assert!(set.to_toml_string().contains("[deploy]"));
        assert_ne!(set.hash_hex(), c.hash_hex());
    }

    fn schema_key(e: ConfigError) -> (String, String) {
        match e {
            ConfigError::Schema { key, message, .. } => (key, message),
            other => panic!("expected a schema error, got {other:?}"),
        }
    }

    #[test]
    fn the_seed_file_is_a_seed_config_written_as_before() {
        let c = Config::seed();
        assert_eq!(c.kind(), ModelKind::Seed);
        assert!(c.robot.is_none());
        let text = c.to_toml_string();
        assert!(
            !text.contains("[model]") && !text.contains("[robot"),
            "{text}"
        );
        assert!(text.contains("[physical]"));
    }

    #[test]
    fn the_nxtway_file_loads_its_robot_and_writes_only_its_own_sections() {
        let c = Config::nxtway();
        assert_eq!(c.kind(), ModelKind::Nxtway);
        let robot = c.robot().unwrap();
        // The published NXTway-GS numbers (control-reference §3a).
        assert_eq!(robot.body_mass_kg, 0.6);
        assert_eq!(robot.motor_resistance_ohm, 6.69);
        assert_eq!(robot.lqr, ServoLqrSettings::default());
        assert_eq!(c.deploy.template, TemplateKind::Servo);
        assert_eq!(c.wheel_diameter_mm(), 80.0);
        let text = c.to_toml_string();
        for seed_only in ["[physical]", "[actuator]", "[sim]", "[tune"] {
            assert!(!text.contains(seed_only), "{seed_only} in {text}");
        }
        let again = Config::from_toml_str(&text, "round trip", &[]).unwrap();
        assert_eq!(again, c);
        assert!(Config::seed().robot().is_err());
    }

    #[test]
    fn a_key_of_the_other_model_says_which_model_it_belongs_to() {
        let e = Config::from_toml_str(
            SEED_CONFIG_TOML,
            "seed",
            &["robot.battery_mv=7000.0".into()],
        )
        .unwrap_err();
        let (key, message) = schema_key(e);
        assert_eq!(key, "robot.battery_mv");
        assert!(
            message.starts_with("belongs to model.kind = \"nxtway\""),
            "{message}"
        );
        let text = format!("{NXTWAY_CONFIG_TOML}\n[physical]\ngravity_m_s2 = 9.81\n");
        let (key, message) = schema_key(Config::from_toml_str(&text, "gs", &[]).unwrap_err());
        assert_eq!(key, "physical.gravity_m_s2");
        assert!(
            message.starts_with("belongs to model.kind = \"seed\""),
            "{message}"
        );
        let e =
            Config::from_toml_str(NXTWAY_CONFIG_TOML, "gs", &["tune.seed=3".into()]).unwrap_err();
        assert_eq!(schema_key(e).0, "tune.seed");
    }

    #[test]
    fn unknown_and_missing_robot_keys_are_named() {
        let e = Config::from_toml_str(NXTWAY_CONFIG_TOML, "gs", &["robot.body_mas_kg=0.7".into()])
            .unwrap_err();
        assert_eq!(schema_key(e).0, "robot.body_mas_kg");
        let e = Config::from_toml_str(
            NXTWAY_CONFIG_TOML,
            "gs",
            &["robot.tune.spread.mas_rel=0.1".into()],
        )
        .unwrap_err();
        assert_eq!(schema_key(e).0, "robot.tune.spread.mas_rel");
        let without = NXTWAY_CONFIG_TOML.replace("gear_ratio = 1.0 ", "");
        let e = Config::from_toml_str(&without, "gs", &[]).unwrap_err();
        assert_eq!(schema_key(e).0, "robot.gear_ratio");
        let e = Config::from_toml_str("[model]\nkind = \"nxtway\"\n", "empty", &[]).unwrap_err();
        assert_eq!(schema_key(e).0, "robot");
        let e = Config::from_toml_str(SEED_CONFIG_TOML, "seed", &["model.kind=\"segway\"".into()])
            .unwrap_err();
        assert_eq!(schema_key(e).0, "model.kind");
    }

    #[test]
    fn a_mistyped_key_suggests_the_nearest_of_its_table_and_a_far_one_nothing() {
        let said = |set: &str| {
            let e = Config::from_toml_str(NXTWAY_CONFIG_TOML, "gs", &[set.into()]).unwrap_err();
            schema_key(e).1
        };
        // A letter left out, a letter doubled, two swapped, a section misspelt.
        for (set, meant) in [
            ("robot.tune.evaluatons=100", "robot.tune.evaluations"),
            ("robot.body_masss_kg=0.7", "robot.body_mass_kg"),
            ("robot.lqr.rr=1.0", "robot.lqr.r"),
            ("robot.gaer_ratio=1.0", "robot.gear_ratio"),
            ("robto.body_mass_kg=0.7", "robot"),
        ] {
            let m = said(set);
            assert!(
                m.contains(&format!("did you mean `{meant}`?")),
                "{set}: {m}"
            );
            assert!(m.contains("expected one of"), "{set}: {m}");
        }
        // Nothing near: no guess.
        for set in ["robot.tune.colour=1", "robot.lqr.x=1.0"] {
            let m = said(set);
            assert!(!m.contains("did you mean"), "{set}: {m}");
        }
    }

    #[test]
    fn set_reaches_every_robot_key_and_bad_values_name_key_value_and_rule() {
        let c = Config::from_toml_str(
            NXTWAY_CONFIG_TOML,
            "gs",
            &[
                "robot.body_mass_kg=0.72".into(),
                "robot.lqr.r=500.0".into(),
                "robot.tune.scenarios=3".into(),
            ],
        )
        .unwrap();
        let r = c.robot().unwrap();
        assert_eq!(
            (r.body_mass_kg, r.lqr.r, r.tune.scenarios),
            (0.72, 500.0, 3)
        );
        // 500 mV * 0.001089 V/mV is below the 0.625 V offset: no motor voltage at all.
        let e = Config::from_toml_str(NXTWAY_CONFIG_TOML, "gs", &["robot.battery_mv=500.0".into()])
            .unwrap_err();
        match e {
            ConfigError::Invalid { key, value, rule } => {
                assert_eq!(
                    (key.as_str(), value.as_str()),
                    ("robot.battery_mv", "500.0")
                );
                assert!(rule.contains("positive motor voltage"), "{rule}");
            }
            other => panic!("unexpected {other:?}"),
        }
    }
}
