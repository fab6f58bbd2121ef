//! The robust tuner's hot path in SIMD lanes: `L` particles' gains run one scenario in lock step,
//! struct-of-arrays (`[f64; L]` per state variable), with the same arithmetic as
//! [`super::run_scenario`] (the servo template through [`crate::control::driver::drive_timed`]).
//!
//! Why one scenario per batch: everything the driver does that does not depend on the gains is
//! then the same in every lane and done once — the gyro's calibration and noise draws, the loop
//! times, the jitter and overrun draws, the output queue's times, the push, the filtered battery.
//! What depends on the gains (the state, the estimator, the law, the power, the tallies) is per
//! lane; the branches the driver takes per run (saturation, whole-percent power, the program's
//! stop, which outputs a lane has queued, a fall) are per-lane masks and selects. Nothing
//! allocates in the step loop (the output queue is a fixed ring, [`QUEUE`] long).
//!
//! The pitch's sine and cosine are the scalar driver's own, `model::nxtway::small_angle_sin_cos`
//! (a series that vectorises; the library's past 0.35 rad), so every lane is the scalar driver's
//! run bit for bit, whatever the batch width, the lane a run sits in or its neighbours. A sine in
//! the lanes alone that differed from the driver's by an ulp would not do: the sensors'
//! quantisation (whole gyro counts, whole encoder degrees, whole-percent power) leaves such a
//! difference in the true state uncorrected, so it grows at the upright robot's open-loop rate
//! (about 12/s) until, after about 3 s, it changes one reading; from there the run is another run
//! (its cost about 1e-5 off). See `docs/performance.md`.

use super::{
    drive_inputs, loop_cost, run_scenario, scenario_outcome, upright_cost, CostSetup, LoopTally,
    Scenario, ScenarioOutcome,
};
use crate::control::deployed::{
    whole_power, ProgramSettings, SERVO_BATTERY_FILTER, SERVO_THETA_DOT_FILTER, SERVO_VMAX_FLOOR_V,
};
use crate::control::driver::{
    calibrate, ms_to_ticks, DriveOutcome, Plant, PowerStats, RobotBody, Tallies, PHYSICS_DT_S,
};
use crate::control::program::TemplateKind;
use crate::model::gyro::{raw_counts, Gyro};
use crate::model::nxtway::{FastModel, StateLanes};
use crate::model::nxtway::{PWM_OFFSET_V, PWM_SCALE_V_PER_MV};

/// The batch width, lanes of f64. Measured on the default tune (AVX2, 2026-12-24): 4 lanes took
/// 19.1 s of CPU, 8 lanes 12.4 s, 16 lanes 7.7–8.2 s, 32 lanes 7.8 s (the wider batch shares the
/// per-scenario work — gyro draws, loop times, queue — over more lanes, and the compiler keeps
/// the lanes' state in memory either way). The default swarm (63 particles) pads one lane.
pub const LANES: usize = 32;

/// Outputs a lane can have on their way to the motors at once; a scenario whose delays could
/// queue more runs on the scalar driver.
pub const QUEUE: usize = 16;

/// One output on its way: when (physics steps), which lanes queued it, the drives.
#[derive(Clone, Copy)]
struct Queued<const L: usize> {
    at: f64,
    owners: u64,
    drive: [f64; L],
}

/// Whether `scenario`'s outputs fit the queue (the longest delay over the loop period).
fn fits_queue(setup: &CostSetup, scenario: &Scenario) -> bool {
    let timing = &setup.deployed.timing;
    let t = &scenario.timing;
    let longest_ms = timing.overhead_ms.max(0.0)
        + t.extra_delay_ms.max(0.0)
        + t.jitter_ms.max(0.0)
        + t.overrun_ms.max(0.0);
    let period_ms = timing.period_ticks() as f64 * PHYSICS_DT_S * 1000.0;
    (longest_ms / period_ms).ceil() + 2.0 < QUEUE as f64
}

/// Runs the servo template with each of `gains` on `scenario` for `duration_s`, as
/// [`super::run_scenario`] does, all lanes in lock step; `None` when the scenario's delays do
/// not fit the queue (run it on the scalar driver). Counts no physics steps (the caller counts
/// the outcomes it keeps).
pub fn run_lanes<const L: usize>(
    setup: &CostSetup,
    scenario: &Scenario,
    gains: &[[f64; 5]; L],
    duration_s: f64,
) -> Option<[ScenarioOutcome; L]> {
    run_lanes_bounded(setup, scenario, gains, &[f64::INFINITY; L], duration_s)
}

/// Relative margin by which a lane's sure cost floor must pass its bound before the lane stops:
/// far above the few ulps by which [`upright_cost`]'s rounding can make a larger argument give a
/// smaller cost.
pub const BOUND_MARGIN: f64 = 1e-9;

/// As [`run_lanes`], but lane `i` stops as soon as its cost is sure to end above `beat[i]`: at
/// a loop, when the cost of a run that stayed up with the tallies so far
/// ([`super::upright_cost`] of the quadratic cost, the saturated seconds and the reversals over
/// the whole run) is above `beat[i] (1 + BOUND_MARGIN)`. The tallies only grow (every weight is
/// at least 0), the upright cost grows with them and stays below the fall penalty, and a fall
/// costs at least the fall penalty, so the run's cost can only end above that floor. A stopped
/// lane's outcome has that floor as its `cost` (above `beat[i]`, and at most the cost the full
/// run would give, to rounding), `physics_steps` the steps it ran, and its other fields as far
/// as it ran. An infinite or NaN bound never stops a lane; nor does any bound when a weight of
/// `setup` is negative. The other lanes' outcomes do not depend on it.
pub fn run_lanes_bounded<const L: usize>(
    setup: &CostSetup,
    scenario: &Scenario,
    gains: &[[f64; 5]; L],
    beat: &[f64; L],
    duration_s: f64,
) -> Option<[ScenarioOutcome; L]> {
    const { assert!(L <= 64, "the owner masks are u64") };
    if !fits_queue(setup, scenario) {
        return None;
    }
    #[cfg(target_arch = "x86_64")]
    if std::arch::is_x86_feature_detected!("avx2") {
        // SAFETY: the CPU has AVX2 (checked just above); the kernel has no other requirement.
        return unsafe { kernel_avx2(setup, scenario, gains, beat, duration_s) };
    }
    drive_lanes(setup, scenario, gains, beat, duration_s)
}

/// [`run_lanes`] without the run-time dispatch: the kernel compiled for the baseline CPU (what
/// runs where AVX2 is missing), which gives the same bits.
pub fn run_lanes_baseline<const L: usize>(
    setup: &CostSetup,
    scenario: &Scenario,
    gains: &[[f64; 5]; L],
    duration_s: f64,
) -> Option<[ScenarioOutcome; L]> {
    if !fits_queue(setup, scenario) {
        return None;
    }
    drive_lanes(setup, scenario, gains, &[f64::INFINITY; L], duration_s)
}

#[cfg(target_arch = "x86_64")]
#[target_feature(enable = "avx2")]
unsafe fn kernel_avx2<const L: usize>(
    setup: &CostSetup,
    scenario: &Scenario,
    gains: &[[f64; 5]; L],
    beat: &[f64; L],
    duration_s: f64,
) -> Option<[ScenarioOutcome; L]> {
    drive_lanes(setup, scenario, gains, beat, duration_s)
}

/// The lanes' driver: [`crate::control::driver::drive_timed`] for the servo template on the
/// NXTway-GS robot, with [`super::run_scenario`]'s loop tally, step for step. (Every loop over
/// the lanes indexes them by number, as the arrays of the state are laid out.)
#[inline(always)]
#[allow(clippy::needless_range_loop)]
fn drive_lanes<const L: usize>(
    setup: &CostSetup,
    scenario: &Scenario,
    gains: &[[f64; 5]; L],
    beat: &[f64; L],
    duration_s: f64,
) -> Option<[ScenarioOutcome; L]> {
    let (disturbances, drive_setup) = drive_inputs(setup, scenario, duration_s);
    let settings: &ProgramSettings = &setup.deployed.program;
    let params = scenario.params;
    // What every lane shares: the calibration, the body's start, the loop's timing.
    let mut gyro = Gyro::new(disturbances.gyro, disturbances.gyro_seed);
    let calibration = calibrate(&mut gyro);
    let t_start = calibration.ended_s;
    gyro.shift_offset(disturbances.offset_shift_counts);
    let tilt = disturbances.initial_pitch_deg.to_radians();
    let plant = Plant::Nxtway(params);
    let (body, battery_mv, mount) = RobotBody::new(&plant, tilt, settings);
    let gyro_sign = body.gyro_sign(TemplateKind::Servo.seed_convention());
    let encoder_zero = body.encoder_deg(mount);
    let model = FastModel::new(&params);
    let timing = &drive_setup.timing;
    let period_ticks = timing.period_ticks();
    let overhead_ticks = timing.overhead_ticks();
    let dt_s = period_ticks as f64 * PHYSICS_DT_S;
    let total_ticks = (drive_setup.duration_s.max(0.0) / PHYSICS_DT_S).round() as u64;
    let push = disturbances
        .push
        .map(|p| ((p.at_s.max(0.0) / PHYSICS_DT_S).round(), p.pitch_rate_deg_s));
    let fall_rad = drive_setup.fall_angle_deg.to_radians();
    let timing_error = &scenario.timing;
    let extra_ticks = ms_to_ticks(timing_error.extra_delay_ms);
    let mut timing_rng = timing_error.stream();
    let (q, r) = (setup.q, setup.r);
    let late_from_s = 0.75 * duration_s;
    let ema = settings.gyro_ema_weight;
    let motor_sign = settings.motor_sign;
    // The early stop (see `run_lanes_bounded`): each lane's bound with the margin, and the run's
    // length a lane that stays up reaches (its reversals per second are over that).
    let monotone = setup.q.iter().chain([&setup.r]).all(|w| *w >= 0.0)
        && setup.saturation_penalty_per_s >= 0.0
        && setup.reversal_penalty_per_reversal_per_s >= 0.0;
    let stop_above: [f64; L] = std::array::from_fn(|i| beat[i] + beat[i].abs() * BOUND_MARGIN);
    let bounded = monotone && stop_above.iter().any(|b| *b < f64::INFINITY);
    let full_run_s = total_ticks as f64 * PHYSICS_DT_S;
    let mut floor_at_stop: [Option<f64>; L] = [None; L];

    // Per lane.
    let mut x: StateLanes<L> = [[0.0; L], [tilt; L], [0.0; L], [0.0; L]];
    let mut voltage = [0.0; L];
    let mut offset = [calibration.offset_counts; L];
    let mut rate = [0.0; L];
    let mut angle = [0.0; L];
    let mut last_theta = [0.0; L];
    let mut theta_dot = [0.0; L];
    let mut int_theta = [0.0; L];
    let mut z = [0.0; L];
    let mut tally = [LoopTally::default(); L];
    let mut stats = [PowerStats::default(); L];
    let mut sum_sq = [0.0; L];
    let mut fell_at: [Option<f64>; L] = [None; L];
    let mut stopped_at: [Option<f64>; L] = [None; L];
    let mut first_error = [0.0; L];
    let mut error = [0.0; L];
    let mut saturated_since = [u64::MAX; L];
    let mut ran_ticks = [0u64; L];
    let mut alive = u64::MAX >> (64 - L);
    let mut alive_lane = [true; L];
    let mut running = alive;
    // Shared.
    let mut battery_filtered: Option<f64> = None;
    let mut queue = [Queued {
        at: 0.0,
        owners: 0,
        drive: [0.0; L],
    }; QUEUE];
    let (mut head, mut len) = (0usize, 0usize);
    let mut next_loop = 0u64;
    let mut last_at = 0.0f64;
    let mut first_loop = true;
    let mut pushed = false;
    let mut tick = 0u64;
    let apply = |voltage: &mut [f64; L], e: &Queued<L>, mask: u64| {
        for (i, v) in voltage.iter_mut().enumerate() {
            if mask >> i & 1 == 1 {
                *v = e.drive[i];
            }
        }
    };
    while tick < total_ticks && alive != 0 {
        while len > 0 && queue[head].at <= tick as f64 {
            apply(&mut voltage, &queue[head], queue[head].owners);
            head = (head + 1) % QUEUE;
            len -= 1;
        }
        let looping = running & alive;
        if looping != 0 && tick == next_loop {
            next_loop += period_ticks;
            let t = tick as f64 * PHYSICS_DT_S;
            let offset_now = gyro.offset_at(t_start + t);
            let noise = gyro.next_noise();
            let vb = match battery_filtered {
                Some(vb) => SERVO_BATTERY_FILTER * vb + (1.0 - SERVO_BATTERY_FILTER) * battery_mv,
                None => battery_mv,
            };
            battery_filtered = Some(vb);
            let vmax = (PWM_SCALE_V_PER_MV * vb - PWM_OFFSET_V).max(SERVO_VMAX_FLOOR_V);
            let mut drive = [0.0; L];
            let mut power = [0i32; L];
            for i in 0..L {
                let state = [x[0][i], x[1][i], x[2][i], x[3][i]];
                let signal = gyro.signal(offset_now, gyro_sign * state[3].to_degrees(), noise);
                let raw = f64::from(raw_counts(signal));
                let encoder =
                    (mount * (state[0] - state[1]).to_degrees()).floor() as i64 - encoder_zero;
                // The servo law (`ServoController::step`).
                offset[i] = ema * raw + (1.0 - ema) * offset[i];
                rate[i] = raw - offset[i];
                angle[i] += rate[i] * dt_s;
                let wheel_rad = (motor_sign * encoder as f64).to_radians();
                let psi = angle[i].to_radians();
                let psi_dot = rate[i].to_radians();
                let theta = wheel_rad + psi;
                let last = if first_loop { wheel_rad } else { last_theta[i] };
                if dt_s > 0.0 {
                    let a = SERVO_THETA_DOT_FILTER;
                    theta_dot[i] = a * theta_dot[i] + (1.0 - a) * (theta - last) / dt_s;
                }
                last_theta[i] = theta;
                let g = &gains[i];
                let u_v = -(g[0] * theta
                    + g[1] * psi
                    + g[2] * theta_dot[i]
                    + g[3] * psi_dot
                    + g[4] * int_theta[i]);
                int_theta[i] += theta * dt_s;
                power[i] = whole_power(motor_sign * 100.0 * u_v / vmax);
                let est = angle[i] * gyro_sign;
                let e = est - state[1].to_degrees();
                if first_loop {
                    first_error[i] = e;
                }
                if looping >> i & 1 == 1 {
                    error[i] = e;
                }
                drive[i] = mount * params.pwm_to_voltage(f64::from(power[i]));
            }
            first_loop = false;
            for i in 0..L {
                if looping >> i & 1 == 0 {
                    continue;
                }
                stats[i].add(power[i]);
                if power[i].abs() >= 100 {
                    if saturated_since[i] == u64::MAX {
                        saturated_since[i] = tick;
                    }
                    let held_ms = (tick - saturated_since[i]) as f64 * PHYSICS_DT_S * 1000.0;
                    if held_ms > f64::from(timing.fall_time_ms) {
                        running &= !(1 << i);
                        stopped_at[i] = Some(t);
                    }
                } else {
                    saturated_since[i] = u64::MAX;
                }
                if running >> i & 1 == 0 {
                    drive[i] = 0.0;
                }
                let state = [x[0][i], x[1][i], x[2][i], x[3][i]];
                let tl = &mut tally[i];
                if t >= late_from_s {
                    tl.late_peak_rad = tl.late_peak_rad.max(state[1].abs());
                    tl.late_power = tl.late_power.max(power[i].abs());
                }
                tl.quad += loop_cost(&q, r, &state, z[i], drive[i], dt_s);
                z[i] += state[0] * dt_s;
            }
            if bounded {
                let mut stop = 0u64;
                for i in 0..L {
                    let floor = upright_cost(
                        setup,
                        tally[i].quad,
                        stats[i].saturated as f64 * dt_s,
                        stats[i].reversals_per_s(full_run_s),
                    );
                    if looping >> i & 1 == 1 && floor > stop_above[i] {
                        stop |= 1 << i;
                        floor_at_stop[i] = Some(floor);
                        alive_lane[i] = false;
                    }
                }
                alive &= !stop;
            }
            let (delay, late) =
                timing_error.loop_delay(overhead_ticks as f64 + extra_ticks, timing_rng.as_mut());
            next_loop += late;
            let at = (tick as f64 + delay).max(last_at);
            last_at = at;
            let e = Queued {
                at,
                owners: looping,
                drive,
            };
            if at <= tick as f64 {
                apply(&mut voltage, &e, looping);
            } else if len < QUEUE {
                queue[(head + len) % QUEUE] = e;
                len += 1;
            } else {
                // Cannot happen for a scenario that fits the queue.
                return None;
            }
        }
        if let Some((at, rate_deg_s)) = push
            && !pushed
            && at <= tick as f64
        {
            pushed = true;
            for i in 0..L {
                let (_, dq) = model.push(x[1][i], rate_deg_s.to_radians());
                x[2][i] += dq[0];
                x[3][i] += dq[1];
            }
        }
        // Outputs due inside this step split it, lane by lane (a lane splits only at its own).
        let mut done = [0.0; L];
        while len > 0 {
            let e = queue[head];
            let frac = e.at - tick as f64;
            if frac >= 1.0 {
                break;
            }
            let mask = e.owners & alive;
            if mask != 0 {
                let mut h = [0.0; L];
                let mut v_sum = [0.0; L];
                for i in 0..L {
                    h[i] = (frac - done[i]) * PHYSICS_DT_S;
                    v_sum[i] = 2.0 * voltage[i];
                }
                let y = model.rk4_lanes(&live_states(&x, &alive_lane), &v_sum, &h);
                for i in 0..L {
                    if mask >> i & 1 == 1 {
                        for j in 0..4 {
                            x[j][i] = y[j][i];
                        }
                        voltage[i] = e.drive[i];
                        done[i] = frac;
                    }
                }
            }
            head = (head + 1) % QUEUE;
            len -= 1;
        }
        let mut h = [0.0; L];
        let mut v_sum = [0.0; L];
        for i in 0..L {
            h[i] = if done[i] == 0.0 {
                PHYSICS_DT_S
            } else {
                (1.0 - done[i]) * PHYSICS_DT_S
            };
            v_sum[i] = 2.0 * voltage[i];
        }
        let y = model.rk4_lanes(&live_states(&x, &alive_lane), &v_sum, &h);
        tick += 1;
        let t_end = tick as f64 * PHYSICS_DT_S;
        // Branch-free, so that it vectorises: a fallen lane keeps its state and tallies.
        let mut fell = [false; L];
        let mut any_fell = false;
        for i in 0..L {
            let live = alive_lane[i];
            for j in 0..4 {
                x[j][i] = if live { y[j][i] } else { x[j][i] };
            }
            let psi = x[1][i];
            let sq = psi.to_degrees().powi(2);
            sum_sq[i] = if live { sum_sq[i] + sq } else { sum_sq[i] };
            ran_ticks[i] = if live { tick } else { ran_ticks[i] };
            fell[i] = live & (!psi.is_finite() | (psi.abs() > fall_rad));
            any_fell |= fell[i];
        }
        if any_fell {
            for i in 0..L {
                if fell[i] {
                    fell_at[i] = Some(t_end);
                    alive_lane[i] = false;
                    alive &= !(1 << i);
                }
            }
        }
    }
    Some(std::array::from_fn(|i| {
        let tallies = Tallies {
            sum_sq_pitch_deg2: sum_sq[i],
            steps: ran_ticks[i],
            ..Tallies::default()
        };
        let out = DriveOutcome {
            fell_at_s: fell_at[i],
            program_stopped_at_s: stopped_at[i],
            ran_s: ran_ticks[i] as f64 * PHYSICS_DT_S,
            power: stats[i],
            rms_pitch_deg: tallies.rms_pitch_deg(),
            estimate_error_deg: error[i],
            first_estimate_error_deg: first_error[i],
            final_state: [x[0][i], x[1][i], x[2][i], x[3][i]],
            period_ms: dt_s * 1000.0,
            calibration_s: t_start,
            calibration_attempts: calibration.attempts,
        };
        let outcome = scenario_outcome(setup, duration_s, &out, &tally[i]);
        match floor_at_stop[i] {
            Some(floor) => ScenarioOutcome {
                cost: floor,
                ..outcome
            },
            None => outcome,
        }
    }))
}

/// `x` with the fallen lanes' states replaced by the upright rest state: what the integrator
/// steps (a fallen lane's result is dropped, and past the series' range its sine would be the
/// library's call at every stage).
#[inline(always)]
fn live_states<const L: usize>(x: &StateLanes<L>, alive: &[bool; L]) -> StateLanes<L> {
    let mut out = [[0.0; L]; 4];
    for j in 0..4 {
        for i in 0..L {
            out[j][i] = if alive[i] { x[j][i] } else { 0.0 };
        }
    }
    out
}

/// The outcomes of `gains` on `scenario`, in the lanes of [`LANES`] (the last batch padded
/// with copies of its last gains, whose outcomes are dropped), or on the scalar driver when the
/// scenario's delays do not fit the queue. Counts the physics steps of the outcomes kept.
pub fn outcomes(
    setup: &CostSetup,
    scenario: &Scenario,
    gains: &[[f64; 5]],
    duration_s: f64,
) -> Vec<ScenarioOutcome> {
    outcomes_bounded(
        setup,
        scenario,
        gains,
        &vec![f64::INFINITY; gains.len()],
        duration_s,
    )
}

/// As [`outcomes`], with run `i` stopped early once its cost is sure to end above `beat[i]`
/// ([`run_lanes_bounded`]; a run without a bound, or on the scalar driver, runs in full).
pub fn outcomes_bounded(
    setup: &CostSetup,
    scenario: &Scenario,
    gains: &[[f64; 5]],
    beat: &[f64],
    duration_s: f64,
) -> Vec<ScenarioOutcome> {
    let mut all = Vec::with_capacity(gains.len());
    for (c, chunk) in gains.chunks(LANES).enumerate() {
        let mut batch = [chunk[chunk.len() - 1]; LANES];
        batch[..chunk.len()].copy_from_slice(chunk);
        // The padding copies the last run's bound; a run without one is not bounded.
        let bound = |j: usize| {
            let k = c * LANES + j.min(chunk.len() - 1);
            beat.get(k).copied().unwrap_or(f64::INFINITY)
        };
        let batch_beat: [f64; LANES] = std::array::from_fn(bound);
        match run_lanes_bounded(setup, scenario, &batch, &batch_beat, duration_s) {
            Some(runs) => {
                for run in &runs[..chunk.len()] {
                    super::count_physics_steps(run.physics_steps);
                    all.push(*run);
                }
            }
            None => all.extend(
                chunk
                    .iter()
                    .map(|g| run_scenario(setup, scenario, g, duration_s)),
            ),
        }
    }
    all
}
