//! The config layer's conversions: each section of the robot file becomes the typed parameters
//! of the layer that uses it. The constructors are written here, as associated functions of the
//! types they build (`SimSetup::from_config`, `NxtwayParams::from_robot`), so a caller reads one
//! name and the layers below never see the config.

use super::{Config, ConfigError, Robot, RunSettings, VirtualGyro};
use crate::control::cost::{Cost, CostKind};
use crate::control::deployed::ProgramSettings;
use crate::control::driver::LoopTiming;
use crate::control::robust::{DeployedLoop, RobotConfig};
use crate::control::tune::SeedProblem;
use crate::model::gyro::GyroParams;
use crate::model::motor::{DcMotorParams, MotorModel, MotorParams};
use crate::model::nxtway::NxtwayParams;
use crate::model::{deg2m, ActuatorLimits, SeedPlant, SimSetup};
use crate::nxc::generate::ProgramSpec;
use crate::virtual_brick::{self, BenchSensors, BrickSettings, Firmware};
use crate::vm::io::{HeadlessSettings, SensorConstant, INPUT_PORTS};

impl SeedPlant {
    /// Builds A and B from the physical constants exactly as simplebalance_env.m does.
    pub fn from_config(config: &Config) -> SeedPlant {
        let p = &config.physical;
        let (g, l, m, big_m) = (
            p.gravity_m_s2,
            p.arm_length_m,
            p.point_mass_g,
            p.base_mass_g,
        );
        SeedPlant {
            a21: m * g * l / (2.0 * m * l * l),
            b2: big_m * l / (2.0 * m * l * l),
        }
    }
}

impl ActuatorLimits {
    /// Converts the measured wheel-degree limits with deg2m.
    pub fn from_config(config: &Config) -> ActuatorLimits {
        if !config.actuator.saturation {
            return ActuatorLimits {
                max_accel_m_s2: f64::INFINITY,
                max_velocity_m_s: f64::INFINITY,
            };
        }
        let k = deg2m(config.physical.wheel_diameter_mm);
        ActuatorLimits {
            max_accel_m_s2: config.actuator.max_accel_deg_s2 * k,
            max_velocity_m_s: config.actuator.max_velocity_deg_s * k,
        }
    }
}

impl SimSetup {
    /// Derives the setup from a validated config.
    pub fn from_config(config: &Config) -> SimSetup {
        let s = &config.sim;
        SimSetup {
            plant: SeedPlant::from_config(config),
            limits: ActuatorLimits::from_config(config),
            step_s: s.step_s,
            steps_per_log: (s.log_period_s / s.step_s).round() as usize,
            logs: (s.duration_s / s.log_period_s).round() as usize,
            integrator: s.integrator,
            initial_state: [s.initial_state[0], s.initial_state[1]],
        }
    }
}

impl NxtwayParams {
    /// The parameters of a robot file's `[robot]` section (validated by
    /// [`Robot::validate`]).
    pub fn from_robot(r: &Robot) -> NxtwayParams {
        NxtwayParams {
            wheel_mass_kg: r.wheel_mass_kg,
            wheel_radius_m: r.wheel_radius_m,
            body_mass_kg: r.body_mass_kg,
            body_width_m: r.body_width_m,
            body_depth_m: r.body_depth_m,
            body_height_m: r.body_height_m,
            com_to_axle_m: r.com_to_axle_m,
            motor_inertia_kg_m2: r.motor_inertia_kg_m2,
            motor_resistance_ohm: r.motor_resistance_ohm,
            back_emf_v_s_rad: r.back_emf_v_s_rad,
            torque_constant_n_m_a: r.torque_constant_n_m_a,
            gear_ratio: r.gear_ratio,
            friction_body_motor: r.friction_body_motor,
            friction_wheel_floor: r.friction_wheel_floor,
            gravity_m_s2: r.gravity_m_s2,
            battery_mv: r.battery_mv,
            pwm_scale_v_per_mv: r.pwm_scale_v_per_mv,
            pwm_offset_v: r.pwm_offset_v,
            pitch_inertia_scale: 1.0,
        }
    }
}

impl RobotConfig {
    /// The robot of a config (`[robot]`, in the loop `[deploy]` and `[run]` describe), or an
    /// error saying a seed config has none.
    pub fn from_config(config: &Config) -> Result<RobotConfig, ConfigError> {
        let robot = config.robot()?;
        Ok(RobotConfig {
            params: NxtwayParams::from_robot(robot),
            lqr: robot.lqr,
            tune: robot.tune,
            deployed: DeployedLoop::from_config(config),
        })
    }
}

impl LoopTiming {
    /// The loop timing of a config: `deploy.loop_period_ms`, `run.overhead_ms` (of `run`, the
    /// config's `[run]` or one a command changed), `deploy.fall_time_ms`.
    pub fn from_config(config: &Config, run: &RunSettings) -> LoopTiming {
        LoopTiming {
            period_ms: config.deploy.loop_period_ms,
            overhead_ms: run.overhead_ms,
            fall_time_ms: config.deploy.fall_time_ms,
        }
    }
}

impl DeployedLoop {
    /// The deployed loop of a config, as the tuners take it: the timing of `[deploy]`/`[run]`,
    /// the program's EMA weight and motor sign, and the gyro `run --sim` uses.
    pub fn from_config(config: &Config) -> DeployedLoop {
        DeployedLoop {
            timing: LoopTiming::from_config(config, &config.run),
            program: ProgramSettings::from_deploy(&config.deploy, config.wheel_diameter_mm()),
            gyro: GyroParams::for_run(config).0,
        }
    }
}

impl GyroParams {
    /// The virtual gyro of a config's `[virtual.gyro]`.
    pub fn from_virtual(g: &VirtualGyro) -> GyroParams {
        GyroParams {
            offset_counts: g.offset_counts,
            noise_std_counts: g.noise_std_counts,
            drift_counts_per_min: g.drift_counts_per_min,
            counts_per_deg_s: g.counts_per_deg_s,
        }
    }

    /// The gyro `run --sim` and the tuners believe in: what `calibrate` and `gyro-idle
    /// --write-config` measured on the real gyro (`[gyro]`), and for what was not measured a
    /// typical HiTechnic gyro (the defaults of [`VirtualGyro`]); never the
    /// virtual brick's own `[virtual.gyro]` (its truth). Also says which.
    pub fn for_run(config: &Config) -> (GyroParams, &'static str) {
        let mut p = GyroParams::from_virtual(&VirtualGyro::default());
        let Some(m) = &config.gyro else {
            return (p, "a typical HiTechnic gyro (nothing measured in [gyro])");
        };
        let mut used = false;
        for (slot, value) in [
            (&mut p.offset_counts, m.offset_counts),
            (&mut p.noise_std_counts, m.noise_std_counts),
            (&mut p.drift_counts_per_min, m.drift_counts_per_min),
        ] {
            if let Some(v) = value {
                *slot = v;
                used = true;
            }
        }
        (
            p,
            if used {
                "[gyro] as measured, else a typical HiTechnic gyro"
            } else {
                "a typical HiTechnic gyro (nothing measured in [gyro])"
            },
        )
    }
}

impl SeedProblem {
    /// The problem a config describes.
    pub fn from_config(config: &Config) -> SeedProblem {
        SeedProblem::new(SimSetup::from_config(config), Cost::from_config(config))
    }
}

impl Cost {
    /// The cost named in `[tune]`, with `[tune.lqr]`'s weights.
    pub fn from_config(config: &Config) -> Cost {
        Cost::with_kind(config, config.tune.cost)
    }

    /// Another cost kind with the config's weights.
    pub fn with_kind(config: &Config, kind: CostKind) -> Cost {
        Cost {
            kind,
            q: [config.tune.lqr.q[0], config.tune.lqr.q[1]],
            r: config.tune.lqr.r,
        }
    }
}

impl<'a> ProgramSpec<'a> {
    /// What a config builds its balancing programs with: `[deploy]`, its wheel, its hash.
    pub fn from_config(config: &'a Config) -> ProgramSpec<'a> {
        ProgramSpec {
            deploy: &config.deploy,
            wheel_diameter_mm: config.wheel_diameter_mm(),
            config_hash: config.hash_hex(),
        }
    }
}

impl ProgramSettings {
    /// The settings of a `[deploy]` table and a wheel diameter (mm).
    pub fn from_deploy(d: &super::Deploy, wheel_diameter_mm: f64) -> ProgramSettings {
        ProgramSettings {
            gyro_ema_weight: d.gyro_ema_weight,
            motor_sign: f64::from(d.motor_sign),
            wheel_diameter_mm,
            power_per_deg_s: d.power_per_deg_s,
        }
    }
}

impl HeadlessSettings {
    /// The virtual brick's motors and battery from the config, its gyro at rest (the offset,
    /// rounded) on `virtual.gyro_port`, its light sensor over the floor on `virtual.light_port`
    /// (a touch sensor reads released: the headless world's values are constant); the other
    /// ports read 1023 (nothing attached).
    pub fn from_config(v: &super::VirtualBrick) -> HeadlessSettings {
        let mut sensors = [SensorConstant { raw: 1023 }; INPUT_PORTS];
        let bench = BrickSettings::from(v).sensors;
        for (p, s) in sensors.iter_mut().enumerate() {
            if bench.light_port == Some(p) {
                s.raw = bench.adc(p, 0.0).unwrap_or(1023);
            }
        }
        let port = (v.gyro_port as usize).clamp(1, INPUT_PORTS) - 1;
        sensors[port].raw = v.gyro.offset_counts.round().clamp(0.0, 1023.0) as u16;
        HeadlessSettings {
            motor: MotorParams {
                no_load_speed_deg_s: v.motor.no_load_speed_deg_s,
                time_constant_s: v.motor.time_constant_s,
                coast_time_constant_s: v.motor.coast_time_constant_s,
            },
            sensors,
            battery_mv: v.battery_mv.min(u16::MAX as u32) as u16,
        }
    }
}

impl From<&super::VirtualBrick> for BrickSettings {
    fn from(v: &super::VirtualBrick) -> BrickSettings {
        BrickSettings {
            seed: v.seed,
            name: v.name.clone(),
            battery_mv: v.battery_mv,
            command_latency_ms: v.command_latency_ms,
            bench_load_inertia_kg_m2: v.bench_load_inertia_kg_m2,
            flash_bytes: v.flash_bytes,
            gyro_port: v.gyro_port,
            accel_port: v.accel_port,
            sensors: BenchSensors {
                touch_port: (v.touch_port != 0).then(|| usize::from(v.touch_port) - 1),
                touch_presses: v.touch_presses.iter().map(|p| (p[0], p[1])).collect(),
                light_port: (v.light_port != 0).then(|| usize::from(v.light_port) - 1),
                light_floor_pct: v.light_floor_pct,
            },
            gyro: GyroParams::from_virtual(&v.gyro),
            motor: MotorParams {
                no_load_speed_deg_s: v.motor.no_load_speed_deg_s,
                time_constant_s: v.motor.time_constant_s,
                coast_time_constant_s: v.motor.coast_time_constant_s,
            },
        }
    }
}

/// The motors of the brick a config describes: the seed's first-order `[virtual.motor]`, or on a
/// robot file the DC motors of the brick's own robot ([`Config::virtual_robot`], the truth,
/// never the file's `[robot]`), each turning its wheel in the air. Either way they run on the
/// battery the brick reports, `[virtual] battery_mv`.
fn virtual_motors(config: &Config, settings: &BrickSettings) -> MotorModel {
    match config.virtual_robot() {
        Some(robot) => MotorModel::Dc(DcMotorParams::from_nxtway(&NxtwayParams::from_robot(
            &robot,
        ))),
        None => settings.first_order_motors(),
    }
}

impl Firmware {
    /// A brick as `config` describes it, at time 0, holding still, with the first-order motors
    /// of its `[virtual.motor]`.
    pub fn new(config: &super::VirtualBrick) -> Firmware {
        let settings = BrickSettings::from(config);
        Firmware::from_settings(&settings, settings.first_order_motors())
    }

    /// The brick a whole config describes: `[virtual]`, with the robot's DC motors on a robot
    /// file (the truth, `[virtual.robot]`), else `[virtual.motor]`.
    pub fn from_config(config: &Config) -> Firmware {
        let settings = BrickSettings::from(&config.virtual_brick);
        Firmware::from_settings(&settings, virtual_motors(config, &settings))
    }

    /// A brick as `config` describes it whose three motors are `motors`.
    pub fn with_motors(config: &super::VirtualBrick, motors: MotorModel) -> Firmware {
        Firmware::from_settings(&config.into(), motors)
    }
}

impl virtual_brick::VirtualBrick {
    /// A brick as the config's `[virtual]` section describes.
    pub fn new(config: &super::VirtualBrick) -> virtual_brick::VirtualBrick {
        let settings = BrickSettings::from(config);
        virtual_brick::VirtualBrick::from_settings(&settings, settings.first_order_motors())
    }

    /// The brick a whole config describes (see [`Firmware::from_config`]).
    pub fn from_config(config: &Config) -> virtual_brick::VirtualBrick {
        let settings = BrickSettings::from(&config.virtual_brick);
        virtual_brick::VirtualBrick::from_settings(&settings, virtual_motors(config, &settings))
    }

    /// A brick as `[virtual]` describes whose motors are `motors`.
    pub fn with_motors(
        config: &super::VirtualBrick,
        motors: MotorModel,
    ) -> virtual_brick::VirtualBrick {
        virtual_brick::VirtualBrick::from_settings(&config.into(), motors)
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn a_set_robot_key_reaches_the_built_parameters() {
        use crate::config::NXTWAY_CONFIG_TOML;
        let c = Config::from_toml_str(
            NXTWAY_CONFIG_TOML,
            "gs",
            &["robot.body_mass_kg=0.72".into()],
        )
        .unwrap();
        let r = RobotConfig::from_config(&c).unwrap();
        assert_eq!(r.params.body_mass_kg, 0.72);
        // Jpsi = M L^2 / 3 with L = 0.072 m: 0.72 * 0.005184 / 3, by hand.
        assert!((r.params.body_pitch_inertia_kg_m2() - 0.00124416).abs() < 1e-15);
        // Everything else is the published robot (control-reference §3a), but for the
        // template's measured-time-constant Jm (the published 1e-5 is its documented alternative).
        let published = NxtwayParams {
            body_mass_kg: 0.72,
            com_to_axle_m: Some(0.072),
            motor_inertia_kg_m2: 8.8e-4,
            ..NxtwayParams::nxtway_gs()
        };
        assert_eq!(r.params, published);
        assert!(RobotConfig::from_config(&Config::seed()).is_err());
    }
}
