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
//! A lane is done when it falls, when its run ends, or when its cost is sure to end above the
//! bound the swarm gave it ([`run_lanes_bounded`]); once at most 24, 16, 12, 8 or 4 lanes are
//! left, they go on in a batch that wide, so a done lane stops costing its share of the step loop
//! (the steps of the default tune's swarm ran 85 % of their lanes live, 78 % without the 24 and
//! 12).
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
use crate::model::nxtway::{FastModel, NxtwayParams, StateLanes};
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
/// far above the few ulps by which the upright cost's rounding can make a larger argument give a
/// smaller cost.
pub const BOUND_MARGIN: f64 = 1e-9;

/// As [`run_lanes`], but lane `i` stops as soon as its cost is sure to end above `beat[i]`: at
/// a loop, when the cost of a run that stayed up with the tallies so far
/// (`upright_cost` of the quadratic cost, the saturated seconds and the reversals over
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
    let pushes = [scenario.push_deg_s; L];
    run_first_lanes(setup, scenario, gains, beat, &pushes, L, duration_s)
}

/// As [`run_lanes_bounded`], with only the first `live` lanes run: the others are padding, done
/// from the start (their outcomes are meaningless), so that a batch of a few runs narrows at
/// once and costs what a batch that narrow does.
fn run_first_lanes<const L: usize>(
    setup: &CostSetup,
    scenario: &Scenario,
    gains: &[[f64; 5]; L],
    beat: &[f64; L],
    pushes: &[f64; L],
    live: usize,
    duration_s: f64,
) -> Option<[ScenarioOutcome; L]> {
    const { assert!(L <= 64, "the owner masks are u64") };
    if !fits_queue(setup, scenario) {
        return None;
    }
    #[cfg(target_arch = "x86_64")]
    if std::arch::is_x86_feature_detected!("avx2") {
        // SAFETY: the CPU has AVX2 (checked just above); the kernel has no other requirement.
        return unsafe { kernel_avx2(setup, scenario, gains, beat, pushes, live, duration_s) };
    }
    drive_lanes(setup, scenario, gains, beat, pushes, live, duration_s)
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
    let pushes = [scenario.push_deg_s; L];
    drive_lanes(
        setup,
        scenario,
        gains,
        &[f64::INFINITY; L],
        &pushes,
        L,
        duration_s,
    )
}

/// Runs `gains` on `scenario` with each lane's push `pushes[i]` (deg/s on the pitch rate, at
/// the scenario's push time; 0: none) in place of the scenario's own, the first `live` lanes
/// (the others are padding, done from the start, their outcomes meaningless): lane `i` is
/// [`super::run_scenario`] on `Scenario { push_deg_s: pushes[i], ..*scenario }` bit for bit. The
/// push bisections of the held-out check and the margins run their candidates side by side in
/// these. `None` when the scenario's delays do not fit the queue. Counts no physics steps.
pub fn run_pushes<const L: usize>(
    setup: &CostSetup,
    scenario: &Scenario,
    gains: &[f64; 5],
    pushes: &[f64; L],
    live: usize,
    duration_s: f64,
) -> Option<[ScenarioOutcome; L]> {
    run_first_lanes(
        setup,
        scenario,
        &[*gains; L],
        &[f64::INFINITY; L],
        pushes,
        live,
        duration_s,
    )
}

#[cfg(target_arch = "x86_64")]
#[target_feature(enable = "avx2")]
unsafe fn kernel_avx2<const L: usize>(
    setup: &CostSetup,
    scenario: &Scenario,
    gains: &[[f64; 5]; L],
    beat: &[f64; L],
    pushes: &[f64; L],
    live: usize,
    duration_s: f64,
) -> Option<[ScenarioOutcome; L]> {
    drive_lanes(setup, scenario, gains, beat, pushes, live, duration_s)
}

/// What a scenario's run fixes before its first step, the same for every lane.
struct Run<'a> {
    setup: &'a CostSetup,
    scenario: &'a Scenario,
    duration_s: f64,
    params: NxtwayParams,
    model: FastModel,
    mount: f64,
    gyro_sign: f64,
    encoder_zero: i64,
    battery_mv: f64,
    t_start: f64,
    calibration_attempts: u32,
    period_ticks: u64,
    overhead_ticks: u64,
    fall_time_ms: u32,
    dt_s: f64,
    total_ticks: u64,
    /// The push's physics step, when any lane is pushed (each lane's size is its own).
    push_at: Option<f64>,
    fall_rad: f64,
    extra_ticks: f64,
    late_from_s: f64,
    /// Whether any lane has a bound to stop at (see [`run_lanes_bounded`]).
    bounded: bool,
    /// The run's length a lane that stays up reaches (its reversals per second are over that).
    full_run_s: f64,
}

/// What changes as the run goes and every lane shares: the gyro's draws, the loop's times.
struct Shared {
    gyro: Gyro,
    timing_rng: Option<rand_xoshiro::Xoshiro256PlusPlus>,
    battery_filtered: Option<f64>,
    next_loop: u64,
    last_at: f64,
    first_loop: bool,
    pushed: bool,
    tick: u64,
}

/// The lanes' own state, `L` of them: each lane's run, where it came from in the batch, and the
/// outputs on their way (one queue: when an output takes effect is the same for every lane).
struct Lanes<const L: usize> {
    /// The lane's index in the caller's batch (`usize::MAX`: padding).
    origin: [usize; L],
    gains: [[f64; 5]; L],
    stop_above: [f64; L],
    /// The lane's push, deg/s on the pitch rate (0: none).
    push_deg_s: [f64; L],
    x: StateLanes<L>,
    voltage: [f64; L],
    offset: [f64; L],
    rate: [f64; L],
    angle: [f64; L],
    last_theta: [f64; L],
    theta_dot: [f64; L],
    int_theta: [f64; L],
    z: [f64; L],
    tally: [LoopTally; L],
    stats: [PowerStats; L],
    sum_sq: [f64; L],
    fell_at: [Option<f64>; L],
    stopped_at: [Option<f64>; L],
    floor_at_stop: [Option<f64>; L],
    first_error: [f64; L],
    error: [f64; L],
    saturated_since: [u64; L],
    ran_ticks: [u64; L],
    alive: u64,
    alive_lane: [bool; L],
    running: u64,
    queue: [Queued<L>; QUEUE],
    head: usize,
    len: usize,
}

impl<const L: usize> Lanes<L> {
    /// Lanes at rest: padding, never alive, until lanes are moved in.
    fn empty() -> Lanes<L> {
        Lanes {
            origin: [usize::MAX; L],
            gains: [[0.0; 5]; L],
            stop_above: [f64::INFINITY; L],
            push_deg_s: [0.0; L],
            x: [[0.0; L]; 4],
            voltage: [0.0; L],
            offset: [0.0; L],
            rate: [0.0; L],
            angle: [0.0; L],
            last_theta: [0.0; L],
            theta_dot: [0.0; L],
            int_theta: [0.0; L],
            z: [0.0; L],
            tally: [LoopTally::default(); L],
            stats: [PowerStats::default(); L],
            sum_sq: [0.0; L],
            fell_at: [None; L],
            stopped_at: [None; L],
            floor_at_stop: [None; L],
            first_error: [0.0; L],
            error: [0.0; L],
            saturated_since: [u64::MAX; L],
            ran_ticks: [0; L],
            alive: 0,
            alive_lane: [false; L],
            running: 0,
            queue: [Queued {
                at: 0.0,
                owners: 0,
                drive: [0.0; L],
            }; QUEUE],
            head: 0,
            len: 0,
        }
    }

    /// Whether the run is over for every lane.
    fn done(&self, run: &Run, shared: &Shared) -> bool {
        shared.tick >= run.total_ticks || self.alive == 0
    }

    /// Lane `i`'s outcome as it stands.
    fn outcome(&self, run: &Run, i: usize) -> ScenarioOutcome {
        let tallies = Tallies {
            sum_sq_pitch_deg2: self.sum_sq[i],
            steps: self.ran_ticks[i],
            ..Tallies::default()
        };
        let x = &self.x;
        let out = DriveOutcome {
            fell_at_s: self.fell_at[i],
            program_stopped_at_s: self.stopped_at[i],
            ran_s: self.ran_ticks[i] as f64 * PHYSICS_DT_S,
            power: self.stats[i],
            rms_pitch_deg: tallies.rms_pitch_deg(),
            estimate_error_deg: self.error[i],
            first_estimate_error_deg: self.first_error[i],
            final_state: [x[0][i], x[1][i], x[2][i], x[3][i]],
            period_ms: run.dt_s * 1000.0,
            calibration_s: run.t_start,
            calibration_attempts: run.calibration_attempts,
        };
        let outcome = scenario_outcome(run.setup, run.duration_s, &out, &self.tally[i]);
        match self.floor_at_stop[i] {
            Some(floor) => ScenarioOutcome {
                cost: floor,
                ..outcome
            },
            None => outcome,
        }
    }

    /// Writes the outcomes of the lanes in `mask` to their places in `out`.
    fn write_outcomes(&self, run: &Run, mask: u64, out: &mut [ScenarioOutcome]) {
        for i in 0..L {
            if mask >> i & 1 == 1
                && let Some(o) = out.get_mut(self.origin[i])
            {
                *o = self.outcome(run, i);
            }
        }
    }

    /// The alive lanes moved to the first of `M` lanes, in order (the rest padding); every
    /// other lane's outcome written to `out` first.
    fn narrow<const M: usize>(&self, run: &Run, out: &mut [ScenarioOutcome]) -> Lanes<M> {
        let all = u64::MAX >> (64 - L);
        self.write_outcomes(run, all & !self.alive, out);
        let mut n = Lanes::<M>::empty();
        let mut j = 0;
        let mut from = [0usize; M];
        for i in 0..L {
            if self.alive >> i & 1 == 1 && j < M {
                from[j] = i;
                j += 1;
            }
        }
        for (k, &i) in from.iter().enumerate().take(j) {
            n.origin[k] = self.origin[i];
            n.gains[k] = self.gains[i];
            n.stop_above[k] = self.stop_above[i];
            n.push_deg_s[k] = self.push_deg_s[i];
            for v in 0..4 {
                n.x[v][k] = self.x[v][i];
            }
            n.voltage[k] = self.voltage[i];
            n.offset[k] = self.offset[i];
            n.rate[k] = self.rate[i];
            n.angle[k] = self.angle[i];
            n.last_theta[k] = self.last_theta[i];
            n.theta_dot[k] = self.theta_dot[i];
            n.int_theta[k] = self.int_theta[i];
            n.z[k] = self.z[i];
            n.tally[k] = self.tally[i];
            n.stats[k] = self.stats[i];
            n.sum_sq[k] = self.sum_sq[i];
            n.fell_at[k] = self.fell_at[i];
            n.stopped_at[k] = self.stopped_at[i];
            n.floor_at_stop[k] = self.floor_at_stop[i];
            n.first_error[k] = self.first_error[i];
            n.error[k] = self.error[i];
            n.saturated_since[k] = self.saturated_since[i];
            n.ran_ticks[k] = self.ran_ticks[i];
            n.alive_lane[k] = true;
            n.alive |= 1 << k;
            n.running |= (self.running >> i & 1) << k;
            for (e, old) in n.queue.iter_mut().zip(&self.queue) {
                e.at = old.at;
                e.owners |= (old.owners >> i & 1) << k;
                e.drive[k] = old.drive[i];
            }
        }
        n.head = self.head;
        n.len = self.len;
        n
    }
}

/// Runs the lanes on while more than `narrow_at` of them are alive; then, or at the end, the
/// caller takes over. [`crate::control::driver::drive_timed`] for the servo template on the
/// NXTway-GS robot, with [`super::run_scenario`]'s loop tally, step for step. (Every loop over
/// the lanes indexes them by number, as the arrays of the state are laid out.)
#[inline(always)]
#[allow(clippy::needless_range_loop)]
fn drive_segment<const L: usize>(
    run: &Run,
    shared: &mut Shared,
    lanes: &mut Lanes<L>,
    narrow_at: u32,
) -> Option<()> {
    let setup = run.setup;
    let settings: &ProgramSettings = &setup.deployed.program;
    let params = &run.params;
    let model = &run.model;
    let (mount, gyro_sign, encoder_zero) = (run.mount, run.gyro_sign, run.encoder_zero);
    let (period_ticks, dt_s) = (run.period_ticks, run.dt_s);
    let timing_error = &run.scenario.timing;
    let (q, r) = (setup.q, setup.r);
    let ema = settings.gyro_ema_weight;
    let motor_sign = settings.motor_sign;
    let Shared {
        gyro,
        timing_rng,
        battery_filtered,
        next_loop,
        last_at,
        first_loop,
        pushed,
        tick,
    } = shared;
    let Lanes {
        origin: _,
        gains,
        stop_above,
        push_deg_s,
        x,
        voltage,
        offset,
        rate,
        angle,
        last_theta,
        theta_dot,
        int_theta,
        z,
        tally,
        stats,
        sum_sq,
        fell_at,
        stopped_at,
        floor_at_stop,
        first_error,
        error,
        saturated_since,
        ran_ticks,
        alive,
        alive_lane,
        running,
        queue,
        head,
        len,
    } = lanes;
    let apply = |voltage: &mut [f64; L], e: &Queued<L>, mask: u64| {
        for (i, v) in voltage.iter_mut().enumerate() {
            if mask >> i & 1 == 1 {
                *v = e.drive[i];
            }
        }
    };
    while *tick < run.total_ticks && *alive != 0 && alive.count_ones() > narrow_at {
        while *len > 0 && queue[*head].at <= *tick as f64 {
            apply(&mut *voltage, &queue[*head], queue[*head].owners);
            *head = (*head + 1) % QUEUE;
            *len -= 1;
        }
        let looping = *running & *alive;
        if looping != 0 && *tick == *next_loop {
            *next_loop += period_ticks;
            let t = *tick as f64 * PHYSICS_DT_S;
            let offset_now = gyro.offset_at(run.t_start + t);
            let noise = gyro.next_noise();
            let vb = match *battery_filtered {
                Some(vb) => {
                    SERVO_BATTERY_FILTER * vb + (1.0 - SERVO_BATTERY_FILTER) * run.battery_mv
                }
                None => run.battery_mv,
            };
            *battery_filtered = Some(vb);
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
                let last = if *first_loop {
                    wheel_rad
                } else {
                    last_theta[i]
                };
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
                if *first_loop {
                    first_error[i] = e;
                }
                if looping >> i & 1 == 1 {
                    error[i] = e;
                }
                drive[i] = mount * params.pwm_to_voltage(f64::from(power[i]));
            }
            *first_loop = false;
            for i in 0..L {
                if looping >> i & 1 == 0 {
                    continue;
                }
                stats[i].add(power[i]);
                if power[i].abs() >= 100 {
                    if saturated_since[i] == u64::MAX {
                        saturated_since[i] = *tick;
                    }
                    let held_ms = (*tick - saturated_since[i]) as f64 * PHYSICS_DT_S * 1000.0;
                    if held_ms > f64::from(run.fall_time_ms) {
                        *running &= !(1 << i);
                        stopped_at[i] = Some(t);
                    }
                } else {
                    saturated_since[i] = u64::MAX;
                }
                if *running >> i & 1 == 0 {
                    drive[i] = 0.0;
                }
                let state = [x[0][i], x[1][i], x[2][i], x[3][i]];
                let tl = &mut tally[i];
                if t >= run.late_from_s {
                    tl.late_peak_rad = tl.late_peak_rad.max(state[1].abs());
                    tl.late_power = tl.late_power.max(power[i].abs());
                }
                tl.quad += loop_cost(&q, r, &state, z[i], drive[i], dt_s);
                z[i] += state[0] * dt_s;
            }
            if run.bounded {
                let mut stop = 0u64;
                for i in 0..L {
                    let floor = upright_cost(
                        setup,
                        tally[i].quad,
                        stats[i].saturated as f64 * dt_s,
                        stats[i].reversals_per_s(run.full_run_s),
                    );
                    if looping >> i & 1 == 1 && floor > stop_above[i] {
                        stop |= 1 << i;
                        floor_at_stop[i] = Some(floor);
                        alive_lane[i] = false;
                    }
                }
                *alive &= !stop;
            }
            let (delay, late) = timing_error.loop_delay(
                run.overhead_ticks as f64 + run.extra_ticks,
                timing_rng.as_mut(),
            );
            *next_loop += late;
            let at = (*tick as f64 + delay).max(*last_at);
            *last_at = at;
            let e = Queued {
                at,
                owners: looping,
                drive,
            };
            if at <= *tick as f64 {
                apply(&mut *voltage, &e, looping);
            } else if *len < QUEUE {
                queue[(*head + *len) % QUEUE] = e;
                *len += 1;
            } else {
                // Cannot happen for a scenario that fits the queue.
                return None;
            }
        }
        if let Some(at) = run.push_at
            && !*pushed
            && at <= *tick as f64
        {
            *pushed = true;
            for i in 0..L {
                let (_, dq) = model.push(x[1][i], push_deg_s[i].to_radians());
                x[2][i] += dq[0];
                x[3][i] += dq[1];
            }
        }
        // Outputs due inside this step split it, lane by lane (a lane splits only at its own).
        let mut done = [0.0; L];
        while *len > 0 {
            let e = queue[*head];
            let frac = e.at - *tick as f64;
            if frac >= 1.0 {
                break;
            }
            let mask = e.owners & *alive;
            if mask != 0 {
                let mut h = [0.0; L];
                let mut v_sum = [0.0; L];
                for i in 0..L {
                    h[i] = (frac - done[i]) * PHYSICS_DT_S;
                    v_sum[i] = 2.0 * voltage[i];
                }
                let y = model.rk4_lanes(x, alive_lane, &v_sum, &h);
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
            *head = (*head + 1) % QUEUE;
            *len -= 1;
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
        let y = model.rk4_lanes(x, alive_lane, &v_sum, &h);
        *tick += 1;
        let t_end = *tick as f64 * PHYSICS_DT_S;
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
            ran_ticks[i] = if live { *tick } else { ran_ticks[i] };
            fell[i] = live & (!psi.is_finite() | (psi.abs() > run.fall_rad));
            any_fell |= fell[i];
        }
        if any_fell {
            for i in 0..L {
                if fell[i] {
                    fell_at[i] = Some(t_end);
                    alive_lane[i] = false;
                    *alive &= !(1 << i);
                }
            }
        }
    }
    Some(())
}

/// Runs `lanes` to the end if `M` lanes would not be narrower; else until at most `M` are alive,
/// and returns those moved into `M` lanes (`None` when the run is over, every outcome written).
#[inline(always)]
fn stage<const L: usize, const M: usize>(
    run: &Run,
    shared: &mut Shared,
    lanes: &mut Lanes<L>,
    out: &mut [ScenarioOutcome],
) -> Option<Option<Lanes<M>>> {
    let narrow_at = if M < L { M as u32 } else { 0 };
    drive_segment(run, shared, lanes, narrow_at)?;
    if lanes.done(run, shared) {
        lanes.write_outcomes(run, u64::MAX >> (64 - L), out);
        return Some(None);
    }
    Some(Some(lanes.narrow::<M>(run, out)))
}

/// The lanes' driver: the run's start, then [`drive_segment`] on `L` lanes (the first `live` of
/// them alive), and on 24, 16, 12, 8 and 4 as the lanes still alive fit them (a lane's run does
/// not depend on the batch's width, so a fallen or stopped lane is dropped from the step loop at
/// no change to the others).
#[inline(always)]
fn drive_lanes<const L: usize>(
    setup: &CostSetup,
    scenario: &Scenario,
    gains: &[[f64; 5]; L],
    beat: &[f64; L],
    pushes: &[f64; L],
    live: usize,
    duration_s: f64,
) -> Option<[ScenarioOutcome; L]> {
    let (disturbances, drive_setup) = drive_inputs(setup, scenario, duration_s);
    let settings: &ProgramSettings = &setup.deployed.program;
    let params = scenario.params;
    // What every lane shares: the calibration, the body's start, the loop's timing.
    let mut gyro = Gyro::new(disturbances.gyro, disturbances.gyro_seed);
    let calibration = calibrate(&mut gyro);
    gyro.shift_offset(disturbances.offset_shift_counts);
    let tilt = disturbances.initial_pitch_deg.to_radians();
    let plant = Plant::Nxtway(params);
    let (body, battery_mv, mount) = RobotBody::new(&plant, tilt, settings);
    let timing = &drive_setup.timing;
    let total_ticks = (drive_setup.duration_s.max(0.0) / PHYSICS_DT_S).round() as u64;
    // The early stop (see `run_lanes_bounded`): each lane's bound with the margin.
    let monotone = setup.q.iter().chain([&setup.r]).all(|w| *w >= 0.0)
        && setup.saturation_penalty_per_s >= 0.0
        && setup.reversal_penalty_per_reversal_per_s >= 0.0;
    let stop_above: [f64; L] = std::array::from_fn(|i| beat[i] + beat[i].abs() * BOUND_MARGIN);
    let run = Run {
        setup,
        scenario,
        duration_s,
        params,
        model: FastModel::new(&params),
        mount,
        gyro_sign: body.gyro_sign(TemplateKind::Servo.seed_convention()),
        encoder_zero: body.encoder_deg(mount),
        battery_mv,
        t_start: calibration.ended_s,
        calibration_attempts: calibration.attempts,
        period_ticks: timing.period_ticks(),
        overhead_ticks: timing.overhead_ticks(),
        fall_time_ms: timing.fall_time_ms,
        dt_s: timing.period_ticks() as f64 * PHYSICS_DT_S,
        total_ticks,
        push_at: pushes
            .iter()
            .any(|p| *p != 0.0)
            .then(|| (scenario.push_time_s.max(0.0) / PHYSICS_DT_S).round()),
        fall_rad: drive_setup.fall_angle_deg.to_radians(),
        extra_ticks: ms_to_ticks(scenario.timing.extra_delay_ms),
        late_from_s: 0.75 * duration_s,
        bounded: monotone && stop_above.iter().any(|b| *b < f64::INFINITY),
        full_run_s: total_ticks as f64 * PHYSICS_DT_S,
    };
    let mut shared = Shared {
        gyro,
        timing_rng: scenario.timing.stream(),
        battery_filtered: None,
        next_loop: 0,
        last_at: 0.0,
        first_loop: true,
        pushed: false,
        tick: 0,
    };
    let mut lanes = Lanes::<L>::empty();
    lanes.origin = std::array::from_fn(|i| i);
    lanes.gains = *gains;
    lanes.stop_above = stop_above;
    lanes.push_deg_s = *pushes;
    lanes.x = [[0.0; L], [tilt; L], [0.0; L], [0.0; L]];
    lanes.offset = [calibration.offset_counts; L];
    lanes.alive = u64::MAX >> (64 - L.min(live.max(1)));
    lanes.alive_lane = std::array::from_fn(|i| lanes.alive >> i & 1 == 1);
    lanes.running = lanes.alive;
    let mut out = [NOT_RUN; L];
    if L > 8 {
        if let Some(mut l24) = stage::<L, 24>(&run, &mut shared, &mut lanes, &mut out)?
            && let Some(mut l16) = stage::<24, 16>(&run, &mut shared, &mut l24, &mut out)?
            && let Some(mut l12) = stage::<16, 12>(&run, &mut shared, &mut l16, &mut out)?
            && let Some(mut l8) = stage::<12, 8>(&run, &mut shared, &mut l12, &mut out)?
            && let Some(mut l4) = stage::<8, 4>(&run, &mut shared, &mut l8, &mut out)?
        {
            stage::<4, 4>(&run, &mut shared, &mut l4, &mut out)?;
        }
    } else if let Some(mut l4) = stage::<L, 4>(&run, &mut shared, &mut lanes, &mut out)? {
        // A batch of 8 (the push bisections') narrows to 4 as well.
        stage::<4, 4>(&run, &mut shared, &mut l4, &mut out)?;
    }
    Some(out)
}

/// A placeholder outcome, every one overwritten before [`drive_lanes`] returns.
const NOT_RUN: ScenarioOutcome = ScenarioOutcome {
    cost: f64::INFINITY,
    quadratic: f64::INFINITY,
    saturated_s: 0.0,
    fall_s: None,
    estimate_drift_deg: 0.0,
    reversals_per_s: 0.0,
    peak_power_pct: 0.0,
    late_peak_pitch_deg: 0.0,
    late_peak_power_pct: 0.0,
    physics_steps: 0,
};

/// The outcomes of `gains` on `scenario`, in the lanes of [`LANES`] (the last batch padded
/// with copies of its last gains, done from the start and dropped), or on the scalar driver when the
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
        match run_first_lanes(
            setup,
            scenario,
            &batch,
            &batch_beat,
            &[scenario.push_deg_s; LANES],
            chunk.len(),
            duration_s,
        ) {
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
