//! The in-process virtual brick's truth, printed beside what a bench command measured so that the
//! round trip shows. Only the command line reads it, after the measurement: the workflows and the
//! analysis never see it. A brick over TCP (`brick serve --sim`) keeps its truth to itself.

use nxtbal::config::Config;
use nxtbal::model::motor::MotorModel;
use serde_json::{json, Value};

/// The in-process virtual brick (`--brick sim`); `None` for any other brick.
pub type InProcess = Option<std::sync::Arc<std::sync::Mutex<nxtbal::virtual_brick::Firmware>>>;

/// The DC motor the in-process virtual brick simulates (`None` for another brick, or first-order
/// motors), as the `truth` object of `motor-test --json`: the `[robot]` keys motor-test stores,
/// the inertia the shaft turns (a bench load included), and the model's own quantities
/// (alpha = n Kt / Rm, beta = n Kt Kb / Rm + fm, the driven and coast-down time constants).
pub fn dc_motor(in_process: &InProcess, config: &Config) -> Option<Value> {
    let firmware = in_process.as_ref()?.lock().ok()?;
    let MotorModel::Dc(m) = *firmware.motor_model() else {
        return None;
    };
    let n = m.gear_ratio;
    let robot = config.virtual_robot()?;
    Some(json!({
        "back_emf_v_s_rad": m.back_emf_v_s_rad,
        "torque_constant_n_m_a": m.torque_constant_n_m_a,
        "motor_resistance_ohm": m.resistance_ohm,
        "friction_body_motor": m.friction_n_m_s_rad,
        "motor_inertia_kg_m2": robot.motor_inertia_kg_m2,
        "bench_load_inertia_kg_m2": config.virtual_brick.bench_load_inertia_kg_m2,
        "inertia_kg_m2": m.inertia_kg_m2,
        "alpha_n_m_v": m.alpha(),
        "beta_n_m_s_rad": m.beta(),
        "alpha_per_inertia": m.alpha() / m.inertia_kg_m2,
        "beta_per_inertia": m.beta() / m.inertia_kg_m2,
        "friction_per_inertia": m.friction_n_m_s_rad / m.inertia_kg_m2,
        "drive_time_constant_s": m.inertia_kg_m2 / m.beta(),
        "coast_time_constant_s": if m.friction_n_m_s_rad > 0.0 {
            json!(m.inertia_kg_m2 / m.friction_n_m_s_rad)
        } else {
            Value::Null
        },
        "torque_per_back_emf": m.torque_constant_n_m_a / m.back_emf_v_s_rad,
        "gear_ratio": n,
    }))
}

/// One line of text for [`dc_motor`]'s truth.
pub fn dc_motor_line(truth: &Value) -> String {
    let f = |k: &str| truth[k].as_f64().unwrap_or(f64::NAN);
    format!(
        "truth (virtual)   Kb {:.4} V s/rad, Kt {:.4} N m/A, Rm {:.3} ohm, fm {:.3e} N m s/rad, J {:.3e} kg m^2 (driven time constant {:.1} ms): [virtual.robot], which the measurement never reads",
        f("back_emf_v_s_rad"),
        f("torque_constant_n_m_a"),
        f("motor_resistance_ohm"),
        f("friction_body_motor"),
        f("inertia_kg_m2"),
        f("drive_time_constant_s") * 1000.0,
    )
}

/// The seed file's first-order `[virtual.motor]`, as the `truth` object of `motor-test --json`.
pub fn first_order_motor(config: &Config) -> Value {
    let m = &config.virtual_brick.motor;
    json!({
        "no_load_speed_deg_s": m.no_load_speed_deg_s,
        "time_constant_s": m.time_constant_s,
        "coast_time_constant_s": m.coast_time_constant_s,
    })
}

/// The gyro of the in-process virtual brick (`--brick sim`), to print beside what was measured;
/// None for any other brick (a client of `brick serve` cannot know the served gyro). Read only
/// after measuring: nothing measured depends on it.
pub fn virtual_gyro(in_process: &InProcess) -> Option<nxtbal::model::gyro::GyroParams> {
    let firmware = in_process.as_ref()?;
    let firmware = firmware.lock().ok()?;
    Some(firmware.gyro_params())
}

/// What `gyro-idle` should have found on the in-process virtual brick.
#[derive(Debug, serde::Serialize)]
pub struct GyroIdleTruth {
    /// The gyro's offset at the record's start (its offset drifts with the brick's clock); None
    /// for `--on-brick`, whose record the brick timed, counts.
    #[serde(skip_serializing_if = "Option::is_none")]
    pub offset_counts_at_start: Option<f64>,
    /// When the record started on the brick's clock, s.
    #[serde(skip_serializing_if = "Option::is_none")]
    pub start_s: Option<f64>,
    /// The white noise before rounding, counts.
    pub noise_std_counts: f64,
    /// The drift, counts per minute.
    pub drift_counts_per_min: f64,
}

/// What `calibrate` should have found on the in-process virtual brick.
#[derive(Debug, serde::Serialize)]
pub struct CalibrateTruth {
    /// The gyro's offset at the middle of the accepted batch, counts.
    pub offset_counts: f64,
    /// That time on the brick's clock, s.
    pub at_s: f64,
    /// The white noise before rounding, counts.
    pub noise_std_counts: f64,
    /// The drift, counts per minute.
    pub drift_counts_per_min: f64,
}
