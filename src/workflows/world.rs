//! The virtual brick's world (`virtual.world`): on the bench, or standing in the config's robot.
//!
//! With `"robot"`, the brick's robot (the NXTway-GS robot of `[virtual.robot]` on a robot file,
//! the seed's pendulum otherwise) stands on the floor at
//! `run.initial_pitch_deg`, held still until the program first drives a wheel (the user lets
//! go when the balancing loop starts); its wheels are `deploy.left_motor_port` and
//! `deploy.right_motor_port`, its gyro is `[virtual.gyro]`, on `virtual.gyro_port`, and its
//! battery is the robot's. It is pushed as `virtual.pushes` says, and its wheels feel each power
//! `virtual.output_delay_ms` after the firmware applies it. The robot and the gyro are the brick's truth (`[virtual.robot]`,
//! `[virtual.gyro]`), never the file's `[robot]` and `[gyro]` beliefs that `run --sim` uses.

use crate::config::{Config, TemplateKind, WorldKind};
use crate::control::deployed::ProgramSettings;
use crate::control::driver::{Plant, RobotBody};
use crate::model::gyro::GyroParams;
use crate::model::nxtway::NxtwayParams;
use crate::virtual_brick::{Firmware, RobotWorld};

/// A push in the robot world: `(s after the release, pitch-rate change deg/s)`.
pub type WorldPush = (f64, f64);

/// The plant the virtual brick's world stands on the floor for `config`: on a robot file the
/// brick's own robot (`[virtual.robot]` over the built-in one, the truth); the seed's pendulum
/// otherwise.
pub fn true_plant_of(config: &Config) -> Plant {
    match config.virtual_robot() {
        Some(robot) => Plant::Nxtway(NxtwayParams::from_robot(&robot)),
        None => super::run::sim::pendulum(config, false),
    }
}

/// Why the virtual brick's world could not be set up.
#[derive(Debug, Clone, PartialEq, thiserror::Error)]
pub enum WorldError {
    /// `virtual.vm_costs_file` could not be read.
    #[error("virtual.vm_costs_file `{file}` (relative to the current folder): {error}")]
    CostsFile {
        /// The file named.
        file: String,
        /// Why it could not be read.
        error: String,
    },
    /// `virtual.vm_costs_file` is not a cost table.
    #[error("virtual.vm_costs_file `{file}`: {error}")]
    Costs {
        /// The file named.
        file: String,
        /// What is wrong in it.
        error: String,
    },
    /// The robot could not be stood on the floor.
    #[error("virtual.world = \"robot\": {0}")]
    Robot(String),
}

/// Puts `firmware` in the world `config.virtual_brick.world` names, for a program of
/// `template`, with the pushes of `virtual.pushes` and an optional one more, and gives its VM the cost table of
/// `virtual.vm_costs_file` when one is named.
pub fn apply(
    firmware: &mut Firmware,
    config: &Config,
    template: TemplateKind,
    push: Option<WorldPush>,
) -> Result<(), WorldError> {
    let costs_file = &config.virtual_brick.vm_costs_file;
    if !costs_file.is_empty() {
        let bytes = crate::io::read_input_file(
            std::path::Path::new(costs_file),
            crate::io::MAX_INPUT_FILE_BYTES,
        )
        .map_err(|e| WorldError::CostsFile {
            file: costs_file.clone(),
            error: e.to_string(),
        })?;
        let costs = crate::vm::timing::CostTable::from_toml(&String::from_utf8_lossy(&bytes))
            .map_err(|e| WorldError::Costs {
                file: costs_file.clone(),
                error: e.to_string(),
            })?;
        firmware.set_vm_settings(crate::vm::VmSettings {
            seed: config.virtual_brick.seed,
            costs,
            ..crate::vm::VmSettings::default()
        });
    }
    if config.virtual_brick.world == WorldKind::Bench {
        return Ok(());
    }
    stand_robot(firmware, config, template, push).map_err(WorldError::Robot)
}

fn stand_robot(
    firmware: &mut Firmware,
    config: &Config,
    template: TemplateKind,
    push: Option<WorldPush>,
) -> Result<(), String> {
    let port = |name: &str, key: &str| {
        super::parse_motor_port(name)
            .map(usize::from)
            .map_err(|e| format!("deploy.{key}: {e}"))
    };
    let wheels = [
        port(&config.deploy.left_motor_port, "left_motor_port")?,
        port(&config.deploy.right_motor_port, "right_motor_port")?,
    ];
    if wheels[0] == wheels[1] {
        return Err(format!(
            "deploy.right_motor_port: `{}` is the left motor's port too; a robot has two wheels",
            config.deploy.right_motor_port
        ));
    }
    if config.deploy.gyro_port != config.virtual_brick.gyro_port {
        return Err(format!(
            "virtual.gyro_port = {} but the program reads its gyro on deploy.gyro_port = {}: \
             make them the same for virtual.world = \"robot\"",
            config.virtual_brick.gyro_port, config.deploy.gyro_port
        ));
    }
    let plant = true_plant_of(config);
    let settings = ProgramSettings::from_deploy(&config.deploy, config.wheel_diameter_mm());
    let (body, battery_mv, mount) =
        RobotBody::new(&plant, config.run.initial_pitch_deg.to_radians(), &settings);
    let gyro_sign = body.gyro_sign(template.seed_convention());
    // The brick's own gyro (the truth), never the `[gyro]` a measurement stored.
    let gyro = GyroParams::from_virtual(&config.virtual_brick.gyro);
    firmware.set_gyro(gyro, config.virtual_brick.seed ^ 0x776f_726c);
    firmware.set_robot(
        RobotWorld::new(
            body,
            wheels,
            mount,
            gyro_sign,
            config.run.fall_angle_deg,
            config
                .virtual_brick
                .pushes
                .iter()
                .map(|&[at_s, rate]| (at_s, rate))
                .chain(push)
                .collect(),
            config.virtual_brick.output_delay_ms,
        ),
        battery_mv.round().clamp(0.0, f64::from(u16::MAX)) as u16,
    );
    Ok(())
}
