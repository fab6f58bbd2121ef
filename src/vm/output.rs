//! The output module as LEGO's 1.29 firmware runs it each millisecond (`c_output.c`
//! cOutputCtrl, `d_output.c` dOutputCtrl): the update flags taken in the firmware's order, the
//! run states (RAMPUP, RUNNING, RAMPDOWN, HOLD, IDLE), the tacho limit, the speed regulation
//! (the PID on the counts of each regulation period) and the decay of ActualSpeed once a motor
//! is idle.
//!
//! Constants from `d_output.h` (the `NEW_MOTOR` build): the PID gains are divided by
//! `REG_CONST_DIV` = 32 and default to 96, 32, 32 (P 3, I 1, D 1); `MIN_MOVEMENT_POWER` = 10;
//! `MAX_CAPTURE_COUNT` = 100, so a speed of N asks for N counts per regulation period. The
//! regulation runs when its counter, counted up every millisecond, exceeds `REGULATION_TIME` =
//! 100: every 101 ms.
//!
//! Two motors with REGSTATE_SYNCHRONE are synchronised (`dOutputMotorSyncStatus`,
//! `dOutputSyncMotorPosition`): at each regulation of the first of the pair, a PID on the
//! difference of their block counts, plus the turn ratio's share, corrects both speeds. The
//! pair also ends its movement together (`dOutputSyncTachoLimitControl`: running, the pair goes
//! idle when either motor reaches its counts to run, or with a turn ratio when the motor the
//! ratio names does, and the other takes its counts; ramping down, `dOutputMotorReachedTachoLimit`
//! stops both at once), steps the partner's target speed back towards the ramp's direction
//! (`dOutputRampDownSynch`), and resets both counts when one's is reset
//! (`dOutputResetSyncMotors`).
//!
//! What this does not do: `TACHOCountReset` (the counts not yet read in this millisecond) is
//! not modelled: counts are read every millisecond. The counts a synchronised stop copies from
//! one motor to the other (CurrentCaptureCount) are the output module's own; the IO map's
//! TachoCount is counted from the encoder by `vm::io`, so it does not show the copy.

use super::io::{MOTORON, UPDATE_MODE, UPDATE_SPEED, UPDATE_TACHO_LIMIT};

/// `REGSTATE_REGULATED`: speed regulation.
pub const REGSTATE_REGULATED: u8 = 0x01;
/// `REGSTATE_SYNCHRONE`: synchronisation.
pub const REGSTATE_SYNCHRONE: u8 = 0x02;
/// `MOTOR_RUN_STATE_IDLE`.
pub const RUN_STATE_IDLE: u8 = 0x00;
/// `MOTOR_RUN_STATE_RAMPUP`.
pub const RUN_STATE_RAMPUP: u8 = 0x10;
/// `MOTOR_RUN_STATE_RUNNING`.
pub const RUN_STATE_RUNNING: u8 = 0x20;
/// `MOTOR_RUN_STATE_RAMPDOWN`.
pub const RUN_STATE_RAMPDOWN: u8 = 0x40;
/// `MOTOR_RUN_STATE_HOLD`.
pub const RUN_STATE_HOLD: u8 = 0x60;

/// `REG_CONST_DIV`.
const REG_CONST_DIV: u8 = 32;
/// `MIN_MOVEMENT_POWER`.
const MIN_MOVEMENT_POWER: i8 = 10;
/// `MAX_CAPTURE_COUNT` over `INPUT_SCALE_FACTOR`: counts per period per unit of speed.
const MAX_CAPTURE_COUNT: i32 = 100;
const INPUT_SCALE_FACTOR: i32 = 100;
/// `REGULATION_TIME`, ms.
const REGULATION_TIME: u8 = 100;
/// `MAX_COUNT_TO_RUN`.
const MAX_COUNT_TO_RUN: i32 = 10_000_000;

/// Output mode bit REGULATED (`c_output.iom`).
const REGULATED: u8 = 0x04;
/// Update flags UPDATE_RESET_COUNT, UPDATE_PID_VALUES, UPDATE_RESET_BLOCK_COUNT
/// (`c_output.iom`).
const UPDATE_RESET_COUNT: u8 = 0x08;
const UPDATE_PID_VALUES: u8 = 0x10;
const UPDATE_RESET_BLOCK_COUNT: u8 = 0x20;

/// One motor's `MOTORDATA` (`d_output.c`), the fields the modelled paths use.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub struct Motor {
    /// MotorSetSpeed: the speed asked for.
    pub set_speed: i8,
    /// MotorTargetSpeed: the speed of the movement now (ramps move it).
    pub target_speed: i8,
    /// MotorActualSpeed: what the H-bridge gets, and the IO map's ActualSpeed.
    pub actual_speed: i8,
    /// TurnParameter.
    pub turn: i8,
    /// RegPParameter, RegIParameter, RegDParameter.
    pub pid: [u8; 3],
    /// RegulationTimeCount.
    pub regulation_time: u8,
    /// MotorRunState.
    pub run_state: u8,
    /// RegulationMode.
    pub regulation_mode: u8,
    /// MotorOverloaded.
    pub overloaded: bool,
    /// MotorRunForever.
    pub run_forever: bool,
    /// MotorRampDownCount, MotorRampDownIncrement.
    pub ramp_down_count: u16,
    /// MotorRampDownIncrement.
    pub ramp_down_increment: i16,
    /// MotorRampUpCount.
    pub ramp_up_count: u16,
    /// MotorRampUpIncrement.
    pub ramp_up_increment: i16,
    /// AccError.
    pub acc_error: i16,
    /// OldPositionError.
    pub old_position_error: i16,
    /// DeltaCaptureCount: counts in this regulation period.
    pub delta_count: i32,
    /// CurrentCaptureCount.
    pub current_count: i32,
    /// MotorTachoCountToRun.
    pub count_to_run: i32,
    /// MotorRampTachoCountOld.
    pub ramp_count_old: i32,
    /// MotorRampTachoCountStart.
    pub ramp_count_start: i32,
    /// MotorBlockTachoCount.
    pub block_count: i32,
}

/// `SYNCMOTORDATA`: the synchronisation's state, one for the brick.
#[derive(Debug, Clone, Copy, Default, PartialEq, Eq)]
pub struct Sync {
    /// SyncTachoDif.
    pub tacho_dif: i32,
    /// SyncTurnParameter.
    pub turn: i32,
    /// SyncOldError.
    pub old_error: i16,
    /// SyncAccError.
    pub acc_error: i16,
}

impl Default for Motor {
    /// `dOutputInit`.
    fn default() -> Self {
        Motor {
            set_speed: 0,
            target_speed: 0,
            actual_speed: 0,
            turn: 0,
            pid: [96, 32, 32],
            regulation_time: 0,
            run_state: RUN_STATE_IDLE,
            regulation_mode: 0,
            overloaded: false,
            run_forever: true,
            ramp_down_count: 0,
            ramp_down_increment: 0,
            ramp_up_count: 0,
            ramp_up_increment: 0,
            acc_error: 0,
            old_position_error: 0,
            delta_count: 0,
            current_count: 0,
            count_to_run: 0,
            ramp_count_old: 0,
            ramp_count_start: 0,
            block_count: 0,
        }
    }
}

/// The IO map fields of one port that the output module reads when flags are set.
#[derive(Debug, Clone, Copy, Default, PartialEq, Eq)]
pub struct PortFields {
    /// UpdateFlags.
    pub flags: u8,
    /// OutputMode.
    pub mode: u8,
    /// Power (Speed).
    pub power: i8,
    /// RunState.
    pub run_state: u8,
    /// TurnRatio (SyncTurnParameter).
    pub turn: i8,
    /// RegMode.
    pub regulation_mode: u8,
    /// TachoLimit.
    pub tacho_limit: u32,
    /// RegPValue, RegIValue, RegDValue.
    pub pid: [u8; 3],
}

impl Motor {
    /// Whether the firmware, not the program's power, decides what the H-bridge gets: speed
    /// regulation, or a ramp.
    pub fn engaged(&self) -> bool {
        self.regulation_mode & (REGSTATE_REGULATED | REGSTATE_SYNCHRONE) != 0
            || matches!(self.run_state, RUN_STATE_RAMPUP | RUN_STATE_RAMPDOWN)
    }

    /// `cOutputCtrl`'s pass over one port's update flags after UPDATE_RESET_COUNT (see
    /// [`take`]), in the firmware's order.
    fn take_after_reset(&mut self, f: &PortFields, sync: &mut Sync) {
        let flags = f.flags;
        if flags & UPDATE_RESET_BLOCK_COUNT != 0 {
            self.block_count = 0;
        }
        if flags & UPDATE_SPEED != 0 && f.mode & MOTORON != 0 {
            self.set_speed(f.run_state, f.power, f.turn);
        }
        if flags & UPDATE_TACHO_LIMIT != 0 {
            self.set_tacho_limit(f.tacho_limit);
        }
        if flags & UPDATE_MODE != 0 {
            if f.mode & MOTORON != 0 {
                if f.mode & REGULATED != 0 {
                    self.enable_regulation(f.regulation_mode, sync);
                } else {
                    self.regulation_mode = 0;
                }
            } else {
                self.set_speed(RUN_STATE_IDLE, 0, 0);
                self.regulation_mode = 0;
            }
        }
        if flags & UPDATE_PID_VALUES != 0 {
            self.pid = f.pid;
        }
        // UPDATE_RESET_ROTATION_COUNT resets a count the IO map keeps (`Modules`).
    }

    /// `dOutputEnableRegulation`.
    fn enable_regulation(&mut self, mode: u8, sync: &mut Sync) {
        self.regulation_mode = mode;
        if mode & REGSTATE_REGULATED != 0
            && self.set_speed == 0
            && self.run_state != RUN_STATE_RAMPDOWN
        {
            self.acc_error = 0;
            self.old_position_error = 0;
        }
        // The firmware's condition (ActualSpeed 0, or TurnParameter non-zero, or zero) holds
        // whenever the motor is not ramping down.
        if mode & REGSTATE_SYNCHRONE != 0 && self.run_state != RUN_STATE_RAMPDOWN {
            *sync = Sync::default();
        }
    }

    /// `dOutputSetTachoLimit`: the limit is added to the counts to run, signed by the speed.
    fn set_tacho_limit(&mut self, limit: u32) {
        if limit == 0 {
            self.run_forever = true;
            return;
        }
        self.run_forever = false;
        let forward = if self.set_speed == 0 {
            self.target_speed > 0
        } else {
            self.set_speed > 0
        };
        let limit = limit as i32;
        self.count_to_run = if forward {
            self.count_to_run.wrapping_add(limit)
        } else {
            self.count_to_run.wrapping_sub(limit)
        };
    }

    /// Starts a ramp (`dOutputSetSpeed`'s common lines for RAMPUP and RAMPDOWN).
    fn start_ramp(&mut self, speed: i8, turn: i8, up: bool) {
        self.set_speed = speed;
        self.turn = turn;
        self.ramp_count_start = self.current_count;
        if up {
            self.ramp_up_increment = 0;
            self.ramp_up_count = 0;
        } else {
            self.ramp_down_increment = 0;
            self.ramp_down_count = 0;
        }
    }

    /// `dOutputSetSpeed`.
    fn set_speed(&mut self, run_state: u8, speed: i8, turn: i8) {
        if !(self.set_speed != speed
            || self.run_state != run_state
            || run_state == RUN_STATE_IDLE
            || self.turn != turn)
        {
            return;
        }
        if self.target_speed == 0 {
            self.acc_error = 0;
            self.old_position_error = 0;
            self.regulation_time = 0;
            self.delta_count = 0;
        }
        let mut new_state = run_state;
        match run_state {
            RUN_STATE_IDLE => self.regulation_mode = 0,
            RUN_STATE_RAMPUP => {
                let reached = if speed > 0 {
                    self.set_speed >= speed
                } else {
                    self.set_speed <= speed
                };
                if self.set_speed != 0 && reached {
                    new_state = RUN_STATE_RUNNING;
                } else {
                    self.start_ramp(speed, turn, true);
                }
            }
            RUN_STATE_RUNNING => {
                self.set_speed = speed;
                self.target_speed = speed;
                self.turn = turn;
                if speed == 0 {
                    new_state = RUN_STATE_HOLD;
                }
            }
            RUN_STATE_RAMPDOWN => {
                let reached = if self.target_speed >= 0 {
                    self.set_speed <= speed
                } else {
                    self.set_speed >= speed
                };
                if reached {
                    new_state = RUN_STATE_RUNNING;
                } else {
                    self.start_ramp(speed, turn, false);
                }
            }
            _ => {}
        }
        self.run_state = new_state;
        self.overloaded = false;
    }

    /// The firmware sets ActualSpeed from TargetSpeed where no regulation runs
    /// (`RegulationMode == REGSTATE_IDLE`).
    fn follow_target(&mut self) {
        if self.regulation_mode == 0 {
            self.actual_speed = self.target_speed;
        }
    }

    /// `dOutputRampUpFunction`: one step of speed every `ramp_up_increment` counts, from
    /// MIN_MOVEMENT_POWER; unregulated, one more every 101 ms without that progress.
    fn ramp_up(&mut self) {
        let forward = self.set_speed > 0;
        let dir: i8 = if forward { 1 } else { -1 };
        if self.target_speed == 0 {
            self.target_speed = dir * MIN_MOVEMENT_POWER;
        } else {
            if self.ramp_up_increment == 0 {
                let span = self.count_to_run.wrapping_sub(self.ramp_count_start);
                let steps = i32::from(self.set_speed) - i32::from(self.target_speed);
                let inc = if steps == 0 { 0 } else { span / steps };
                self.ramp_up_increment = if forward { inc as i16 } else { (-inc) as i16 };
                self.ramp_count_old = self.current_count;
            }
            let next = self
                .ramp_count_old
                .wrapping_add(i32::from(self.ramp_up_increment));
            let progressed = if forward {
                self.current_count > next
            } else {
                self.current_count < next
            };
            if progressed {
                self.target_speed = self.target_speed.wrapping_add(dir);
                self.ramp_count_old = self.current_count;
                self.ramp_up_count = 0;
            } else if self.regulation_mode & REGSTATE_REGULATED == 0 {
                self.ramp_up_count = self.ramp_up_count.wrapping_add(1);
                if self.ramp_up_count > 100 {
                    self.ramp_up_count = 0;
                    self.target_speed = self.target_speed.wrapping_add(dir);
                }
            }
        }
        let done = if forward {
            self.current_count.wrapping_sub(self.ramp_count_start)
                >= self.count_to_run.wrapping_sub(self.ramp_count_start)
        } else {
            self.current_count.wrapping_add(self.ramp_count_start)
                <= self.count_to_run.wrapping_add(self.ramp_count_start)
        };
        if done {
            self.target_speed = self.set_speed;
            self.run_state = RUN_STATE_IDLE;
        }
        if (forward && self.target_speed > self.set_speed)
            || (!forward && self.target_speed < self.set_speed)
        {
            self.target_speed = self.set_speed;
        }
        self.follow_target();
    }

    /// `dOutputRampDownFunction`'s step: one step down every `ramp_down_increment` counts,
    /// never below MIN_MOVEMENT_POWER. True when the speed stepped down with the counts (where
    /// the firmware calls `dOutputRampDownSynch`).
    fn ramp_down_step(&mut self) -> bool {
        let forward = self.target_speed > 0;
        if self.ramp_down_increment == 0 {
            let left = self.count_to_run.wrapping_sub(self.current_count);
            let mut steps = i32::from(self.target_speed) - i32::from(self.set_speed);
            if forward && self.target_speed > MIN_MOVEMENT_POWER && self.set_speed == 0 {
                steps -= i32::from(MIN_MOVEMENT_POWER);
            }
            if !forward && self.target_speed < -MIN_MOVEMENT_POWER && self.set_speed == 0 {
                steps += i32::from(MIN_MOVEMENT_POWER);
            }
            let inc = if steps == 0 { 0 } else { left / steps };
            self.ramp_down_increment = if forward { inc as i16 } else { (-inc) as i16 };
            self.ramp_count_old = self.current_count;
        }
        let inc = i32::from(self.ramp_down_increment);
        let next = self.ramp_count_old.wrapping_add(inc);
        let dir: i8 = if forward { 1 } else { -1 };
        let progressed = if forward {
            self.current_count > next
        } else {
            self.current_count < next
        };
        if progressed {
            self.target_speed = self.target_speed.wrapping_sub(dir);
            if forward && self.target_speed < MIN_MOVEMENT_POWER {
                self.target_speed = MIN_MOVEMENT_POWER;
            }
            if !forward && self.target_speed > -MIN_MOVEMENT_POWER {
                self.target_speed = -MIN_MOVEMENT_POWER;
            }
            self.ramp_count_old = self.current_count;
            self.ramp_down_count = 0;
            return true;
        }
        if self.regulation_mode & REGSTATE_REGULATED == 0 {
            let inc = if forward { inc } else { -inc };
            self.ramp_down_count = self.ramp_down_count.wrapping_add(1);
            if self.ramp_down_count > (30 * inc) as u16 {
                self.ramp_down_count = (20 * inc) as u16;
                self.target_speed = self.target_speed.wrapping_add(dir);
            }
        }
        false
    }

    /// Whether the counts to run are reached in the direction of `speed`.
    fn reached(&self, speed: i8) -> bool {
        if speed > 0 {
            self.current_count >= self.count_to_run
        } else {
            self.current_count <= self.count_to_run
        }
    }

    /// `dOutputMotorReachedTachoLimit`'s stop of a synchronised motor: no speed left, idle,
    /// unregulated.
    fn stop(&mut self) {
        self.set_speed = 0;
        self.target_speed = 0;
        self.actual_speed = 0;
        self.run_state = RUN_STATE_IDLE;
        self.regulation_mode = 0;
    }

    /// Whether the motor has REGSTATE_SYNCHRONE.
    fn synced(&self) -> bool {
        self.regulation_mode & REGSTATE_SYNCHRONE != 0
    }

    /// `dOutputMotorIdleControl`: the motor coasts, and ActualSpeed, TargetSpeed and SetSpeed
    /// each move one step towards 0 per millisecond.
    fn idle_control(&mut self) {
        let toward_zero = |v: i8| v - v.signum();
        self.actual_speed = toward_zero(self.actual_speed);
        self.target_speed = toward_zero(self.target_speed);
        self.set_speed = toward_zero(self.set_speed);
    }

    /// `dOutputCalculateMotorPosition`: the speed PID on the counts of the last period, in the
    /// firmware's 16-bit arithmetic.
    fn regulate(&mut self) {
        let [p, i, d] = self.pid.map(|g| i32::from(g / REG_CONST_DIV));
        let new_speed_count =
            (i32::from(self.target_speed) * MAX_CAPTURE_COUNT / INPUT_SCALE_FACTOR) as i16;
        let mut error = (i32::from(self.old_position_error).wrapping_sub(self.delta_count) as i16)
            .wrapping_add(new_speed_count);
        let bound = if self.pid[0] != 0 {
            (32_000 / i32::from(self.pid[0])) as i16
        } else {
            32_000
        };
        error = error.clamp(-bound, bound);
        let clamp_reg = |v: i16| v.clamp(-100, 100);
        let p_value = clamp_reg((i32::from(error) * p) as i16);
        let d_value = ((i32::from(error) - i32::from(self.old_position_error)) * d) as i16;
        self.old_position_error = error;
        let acc = (i32::from(self.acc_error) * 3 + i32::from(error)) as i16;
        self.acc_error = acc / 4;
        self.acc_error = self.acc_error.clamp(-800, 800);
        let i_value = clamp_reg((i32::from(self.acc_error) * i) as i16);
        let mut total = ((i32::from(p_value) + i32::from(i_value) + i32::from(d_value)) / 2) as i16;
        if total > 100 {
            total = 100;
            self.overloaded = true;
        }
        if total < -100 {
            total = -100;
            self.overloaded = true;
        }
        self.actual_speed = total as i8;
    }
}

/// `cOutputCtrl`'s pass over port `n`'s update flags, in the firmware's order:
/// UPDATE_RESET_COUNT (`dOutputResetTachoLimit`, with `dOutputResetSyncMotors` for a
/// synchronised motor), then the block count, speed, tacho limit, mode and PID values.
pub fn take(motors: &mut [Motor; 3], n: usize, f: &PortFields, sync: &mut Sync) {
    if f.flags & UPDATE_RESET_COUNT != 0 {
        let m = &mut motors[n];
        m.current_count = 0;
        m.count_to_run = 0;
        if m.synced() {
            reset_sync_motors(motors, n);
        }
        motors[n].run_forever = false;
    }
    motors[n].take_after_reset(f, sync);
}

/// `dOutputCtrl`: each motor in turn takes its new counts and runs its state (ramps, the tacho
/// limit, idle decay, hold), then its regulation when due: the speed PID, or the pair's
/// synchronisation led by the first of the pair. A synchronised motor's state reaches into its
/// partner's, which is why the motors go through together.
pub fn ctrl(motors: &mut [Motor; 3], sync: &mut Sync, new_counts: [i32; 3]) {
    for (n, counts) in new_counts.into_iter().enumerate() {
        let m = &mut motors[n];
        m.block_count = m.block_count.wrapping_add(counts);
        m.delta_count = m.delta_count.wrapping_add(counts);
        m.current_count = m.current_count.wrapping_add(counts);
        m.regulation_time = m.regulation_time.wrapping_add(1);
        if m.run_state == RUN_STATE_RAMPUP {
            m.ramp_up();
        }
        if motors[n].run_state == RUN_STATE_RAMPDOWN {
            ramp_down(motors, n);
        }
        if motors[n].run_state == RUN_STATE_RUNNING {
            tacho_limit_control(motors, n);
        }
        let m = &mut motors[n];
        if m.run_state == RUN_STATE_IDLE {
            m.idle_control();
        }
        if m.run_state == RUN_STATE_HOLD {
            m.set_speed = 0;
            m.actual_speed = 0;
            m.target_speed = 0;
            m.regulation_time = 0;
            m.delta_count = 0;
            m.run_state = RUN_STATE_RUNNING;
        }
        if m.regulation_time > REGULATION_TIME {
            m.regulation_time = 0;
            if m.regulation_mode & REGSTATE_REGULATED != 0 {
                m.regulate();
            } else if m.synced()
                && let Some(two) = sync_partner(motors, n)
            {
                sync_motor_position(motors, sync, n, two);
            }
            motors[n].delta_count = 0;
        }
    }
}

/// `dOutputRampDownFunction`: the step down (and `dOutputRampDownSynch` when it stepped),
/// then the limit: a synchronised pair with a turn ratio by `dOutputSyncTachoLimitControl`,
/// any other motor at its own counts to run; `dOutputMotorReachedTachoLimit` stops it (and a
/// synchronised partner).
fn ramp_down(motors: &mut [Motor; 3], n: usize) {
    if motors[n].ramp_down_step() {
        ramp_down_synch(motors, n);
    }
    let m = motors[n];
    if m.synced() && m.turn != 0 {
        sync_tacho_limit_control(motors, n);
        if motors[n].run_state == RUN_STATE_IDLE {
            reached_tacho_limit(motors, n);
        }
    } else if m.reached(m.target_speed) {
        reached_tacho_limit(motors, n);
    }
    motors[n].follow_target();
}

/// `dOutputTachoLimitControl`: idle once the counts to run are reached (the motor then coasts,
/// see [`Motor::idle_control`]), a synchronised motor with its partner
/// (`dOutputSyncTachoLimitControl`); running forever, the counts to run follow the count.
fn tacho_limit_control(motors: &mut [Motor; 3], n: usize) {
    let m = &mut motors[n];
    if !m.run_forever {
        if m.synced() {
            sync_tacho_limit_control(motors, n);
        } else if m.set_speed != 0 && m.reached(m.set_speed) {
            m.run_state = RUN_STATE_IDLE;
            m.regulation_mode = 0;
        }
    } else {
        if m.current_count > MAX_COUNT_TO_RUN {
            m.current_count = 0;
        }
        if m.target_speed != 0 {
            m.count_to_run = m.current_count;
        }
    }
    motors[n].follow_target();
}

/// `dOutputMotorReachedTachoLimit`. Unsynchronised, the motor goes idle (its speeds zeroed only
/// when it was ramping to 0). Synchronised, it stops, and so do: for A, B if synchronised, else
/// C if synchronised; for B and C, each other synchronised motor.
fn reached_tacho_limit(motors: &mut [Motor; 3], n: usize) {
    if !motors[n].synced() {
        let m = &mut motors[n];
        if m.set_speed == 0 {
            m.target_speed = 0;
            m.actual_speed = 0;
        }
        m.run_state = RUN_STATE_IDLE;
        m.regulation_mode = 0;
        return;
    }
    let synced = motors.map(|m| m.synced());
    motors[n].stop();
    let partners: &[usize] = match n {
        0 if synced[1] => &[1],
        0 if synced[2] => &[2],
        0 => &[],
        1 => &[0, 2],
        _ => &[0, 1],
    };
    for &p in partners {
        if synced[p] {
            motors[p].stop();
        }
    }
}

/// The partner of motor `n` in `dOutputSyncTachoLimitControl`, `dOutputRampDownSynch` and
/// `dOutputResetSyncMotors`: the first other synchronised motor, A before B before C (so B
/// pairs with A where `dOutputMotorSyncStatus` would not pair them again).
fn pair(motors: &[Motor; 3], n: usize) -> Option<usize> {
    (0..3).filter(|&m| m != n).find(|&m| motors[m].synced())
}

/// `dOutputSyncTachoLimitControl`: both motors of the pair go idle (keeping REGSTATE_SYNCHRONE)
/// when the movement is done. With a turn ratio, the motor that decides is the partner for a
/// positive ratio going forward or a negative one going back, else `n`; the other takes its
/// counts. Without, either motor reaching its counts to run ends it.
fn sync_tacho_limit_control(motors: &mut [Motor; 3], n: usize) {
    let Some(two) = pair(motors, n) else {
        return;
    };
    let one = n;
    let turn = motors[one].turn;
    let (decides, follows, forward) = if turn > 0 {
        let forward = motors[two].target_speed >= 0;
        if forward {
            (two, one, true)
        } else {
            (one, two, false)
        }
    } else if turn < 0 {
        let forward = motors[one].target_speed >= 0;
        if forward {
            (one, two, true)
        } else {
            (two, one, false)
        }
    } else {
        let speed = motors[one].set_speed;
        if speed != 0 && (motors[one].reached(speed) || motors[two].reached(speed)) {
            motors[one].run_state = RUN_STATE_IDLE;
            motors[two].run_state = RUN_STATE_IDLE;
        }
        return;
    };
    if motors[decides].reached(if forward { 1 } else { -1 }) {
        motors[one].run_state = RUN_STATE_IDLE;
        motors[two].run_state = RUN_STATE_IDLE;
        motors[follows].current_count = motors[decides].current_count;
        motors[follows].count_to_run = motors[decides].count_to_run;
    }
}

/// `dOutputRampDownSynch`: with a turn ratio, the partner's target speed steps once towards
/// the direction `n` moves in while the partner's ActualSpeed runs against it (the firmware's
/// two branches on the ratio's sign do the same).
fn ramp_down_synch(motors: &mut [Motor; 3], n: usize) {
    let Some(two) = pair(motors, n) else {
        return;
    };
    if motors[n].turn == 0 {
        return;
    }
    let forward = motors[n].target_speed >= 0;
    let p = &mut motors[two];
    if forward {
        if p.actual_speed < 0 {
            p.target_speed = p.target_speed.wrapping_sub(1);
        }
    } else if p.actual_speed > 0 {
        p.target_speed = p.target_speed.wrapping_add(1);
    }
}

/// `dOutputResetSyncMotors`: both motors' counts and counts to run are reset (only `n`'s when
/// it has no partner).
fn reset_sync_motors(motors: &mut [Motor; 3], n: usize) {
    for m in [Some(n), pair(motors, n)].into_iter().flatten() {
        motors[m].current_count = 0;
        motors[m].count_to_run = 0;
    }
}

/// `dOutputMotorSyncStatus`: the motor synchronised with motor `n` when `n` leads a pair (A
/// with B, else with C; B with C unless A is synchronised too).
pub fn sync_partner(motors: &[Motor; 3], n: usize) -> Option<usize> {
    let synced = |m: usize| motors[m].synced();
    match n {
        0 if synced(1) => Some(1),
        0 if synced(2) => Some(2),
        1 if synced(2) && !synced(0) => Some(2),
        _ => None,
    }
}

/// `dOutputSyncMotorPosition`: the PID on the pair's block-count difference, with the turn
/// ratio's share added each period, in the firmware's 16- and 32-bit arithmetic.
fn sync_motor_position(motors: &mut [Motor; 3], sync: &mut Sync, one: usize, two: usize) {
    let (m1, m2) = (motors[one], motors[two]);
    sync.tacho_dif = m1.block_count.wrapping_sub(m2.block_count);
    let share = |turn: i8, speed: i8| i32::from(turn) * i32::from(speed) / 100;
    let temp_turn = if m1.turn == 0 {
        0
    } else if m1.block_count != 0 || m2.block_count != 0 {
        match (m1.target_speed >= 0, m1.turn > 0) {
            (true, true) => share(m2.turn, m2.target_speed),
            (true, false) => share(m1.turn, m1.target_speed),
            (false, true) => share(m1.turn, m1.target_speed.wrapping_neg()),
            (false, false) => share(m2.turn, m2.target_speed.wrapping_neg()),
        }
    } else {
        i32::from(m1.turn)
    };
    sync.turn = sync
        .turn
        .wrapping_add(temp_turn * MAX_CAPTURE_COUNT / INPUT_SCALE_FACTOR * 2);
    sync.tacho_dif = sync.tacho_dif.wrapping_add(sync.turn).clamp(-500, 500);
    let [p, i, d] = m1.pid.map(|g| i32::from(g / REG_CONST_DIV));
    let dif = sync.tacho_dif as i16;
    let p_value = (i32::from(dif) * p) as i16;
    let d_value = ((i32::from(dif) - i32::from(sync.old_error)) * d) as i16;
    sync.old_error = dif;
    sync.acc_error = sync.acc_error.wrapping_add(dif).clamp(-900, 900);
    let i_value = (i32::from(sync.acc_error) * i) as i16;
    let correction = ((i32::from(p_value) + i32::from(i_value) + i32::from(d_value)) / 4) as i16;
    // Each motor's new speed, within ±100 and, turning, within ± its own target speed.
    let limit = |target: i8, speed: i16| -> i8 {
        let mut s = speed.clamp(-100, 100);
        let t = i16::from(target);
        if m1.turn != 0 {
            if target > 0 {
                if s > t {
                    s = t;
                } else if s < -t {
                    s = -t;
                }
            } else if s < t {
                s = t;
            } else if s > -t {
                s = -t;
            }
        }
        s as i8
    };
    motors[one].actual_speed = limit(m1.target_speed, i16::from(m1.target_speed) - correction);
    motors[two].actual_speed = limit(m2.target_speed, i16::from(m2.target_speed) + correction);
}

#[cfg(test)]
mod tests {
    use super::*;

    fn fields(flags: u8, mode: u8, power: i8, run_state: u8, reg: u8) -> PortFields {
        PortFields {
            flags,
            mode,
            power,
            run_state,
            regulation_mode: reg,
            pid: [96, 32, 32],
            ..PortFields::default()
        }
    }

    #[test]
    fn an_idle_motor_loses_one_unit_of_speed_per_ms() {
        // d_output.c dOutputMotorIdleControl.
        let mut m = [Motor::default(); 3];
        let mut sync = Sync::default();
        take(
            &mut m,
            0,
            &fields(0x03, MOTORON, 40, RUN_STATE_RUNNING, 0),
            &mut sync,
        );
        ctrl(&mut m, &mut sync, [0; 3]);
        assert_eq!(m[0].actual_speed, 40);
        take(&mut m, 0, &fields(0x01, 0, 0, RUN_STATE_IDLE, 0), &mut sync);
        for _ in 0..10 {
            ctrl(&mut m, &mut sync, [0; 3]);
        }
        assert_eq!(m[0].actual_speed, 30);
    }

    /// A synchronised motor running at 50 with `turn`, its counts at `count` of `to_run`.
    fn synced(turn: i8, count: i32, to_run: i32) -> Motor {
        Motor {
            set_speed: 50,
            target_speed: 50,
            actual_speed: 50,
            turn,
            run_state: RUN_STATE_RUNNING,
            regulation_mode: REGSTATE_SYNCHRONE,
            run_forever: false,
            current_count: count,
            count_to_run: to_run,
            ..Motor::default()
        }
    }

    #[test]
    fn a_turning_pair_ends_when_the_motor_the_ratio_names_does() {
        // d_output.c dOutputSyncTachoLimitControl, TurnParameter > 0, going forward: the
        // partner's counts decide. dOutputCtrl runs A before B, so B's count arriving in a
        // pass is seen by A's check in the next one.
        let mut m = [synced(50, 60, 100), synced(50, 99, 100), Motor::default()];
        let mut sync = Sync::default();
        ctrl(&mut m, &mut sync, [0, 1, 0]);
        assert_eq!([m[0].run_state, m[1].run_state], [RUN_STATE_RUNNING; 2]);
        assert_eq!(m[1].current_count, 100);
        ctrl(&mut m, &mut sync, [0, 0, 0]);
        assert_eq!([m[0].run_state, m[1].run_state], [RUN_STATE_IDLE; 2]);
        // ... and A takes B's CurrentCaptureCount and MotorTachoCountToRun.
        assert_eq!((m[0].current_count, m[0].count_to_run), (100, 100));
        // REGSTATE_SYNCHRONE stays; the idle pass takes one off each speed (50 -> 49).
        assert_eq!(m[0].regulation_mode, REGSTATE_SYNCHRONE);
        assert_eq!([m[0].actual_speed, m[1].actual_speed], [49, 49]);

        // TurnParameter < 0 going forward: A's own counts decide, in A's pass, and B takes them.
        let mut m = [synced(-50, 99, 100), synced(-50, 40, 200), Motor::default()];
        ctrl(&mut m, &mut sync, [1, 0, 0]);
        assert_eq!([m[0].run_state, m[1].run_state], [RUN_STATE_IDLE; 2]);
        assert_eq!((m[1].current_count, m[1].count_to_run), (100, 100));
    }

    #[test]
    fn a_pair_without_a_turn_ends_when_either_motor_does() {
        // dOutputSyncTachoLimitControl, TurnParameter 0, SetSpeed > 0: either motor's count.
        // B's pass (one = B, two = A) sees its own count reach 200 and sets both IDLE.
        let mut m = [synced(0, 10, 100), synced(0, 199, 200), Motor::default()];
        let mut sync = Sync::default();
        ctrl(&mut m, &mut sync, [0, 1, 0]);
        assert_eq!([m[0].run_state, m[1].run_state], [RUN_STATE_IDLE; 2]);
        // A's pass came first, so only B had its idle pass (dOutputMotorIdleControl, 50 -> 49).
        assert_eq!([m[0].actual_speed, m[1].actual_speed], [50, 49]);
        // No counts are copied without a turn.
        assert_eq!(m[0].current_count, 10);
    }

    #[test]
    fn a_synchronised_ramp_down_stops_the_pair_and_steps_the_partner() {
        // dOutputRampDownFunction on C (paired with B, A unsynchronised), TurnParameter 0: C at
        // its counts to run calls dOutputMotorReachedTachoLimit, which for MOTOR_C stops C and
        // the synchronised B: speeds 0, IDLE, REGSTATE_IDLE.
        let ramping = |m: Motor| Motor {
            run_state: RUN_STATE_RAMPDOWN,
            set_speed: 0,
            ramp_down_increment: 5,
            ..m
        };
        let a = Motor {
            regulation_mode: 0,
            run_forever: true,
            ..synced(0, 0, 0)
        };
        let mut m = [a, synced(0, 20, 500), ramping(synced(0, 99, 100))];
        let mut sync = Sync::default();
        ctrl(&mut m, &mut sync, [0, 0, 1]);
        for p in [1, 2] {
            assert_eq!(m[p].run_state, RUN_STATE_IDLE, "motor {p}");
            assert_eq!(m[p].regulation_mode, 0, "motor {p}");
            assert_eq!(
                (m[p].set_speed, m[p].target_speed, m[p].actual_speed),
                (0, 0, 0)
            );
        }
        assert_eq!(m[0].run_state, RUN_STATE_RUNNING, "A is not in the pair");

        // With a turn, a step down of A (count 6 past the old 0 + increment 5: target 30 ->
        // 29) calls dOutputRampDownSynch: A going forward and B's ActualSpeed negative, B's
        // target speed steps down too.
        let mut a = ramping(synced(50, 5, 1000));
        a.target_speed = 30;
        let mut b = synced(50, 0, 1000);
        b.target_speed = 30;
        b.actual_speed = -20;
        b.run_forever = true;
        let mut m = [a, b, Motor::default()];
        ctrl(&mut m, &mut sync, [1, 0, 0]);
        assert_eq!(m[0].target_speed, 29);
        assert_eq!(m[0].run_state, RUN_STATE_RAMPDOWN);
        assert_eq!(m[1].target_speed, 29);
    }

    #[test]
    fn resetting_a_synchronised_count_resets_the_partners() {
        // c_output.c cOutputCtrl UPDATE_RESET_COUNT -> d_output.c dOutputResetTachoLimit ->
        // dOutputResetSyncMotors: A and B synchronised, both counts and counts to run to 0;
        // C, not synchronised, keeps its own.
        let mut m = [synced(0, 40, 100), synced(0, 50, 100), synced(0, 60, 100)];
        m[2].regulation_mode = 0;
        let mut sync = Sync::default();
        let reset = PortFields {
            flags: UPDATE_RESET_COUNT,
            ..PortFields::default()
        };
        take(&mut m, 0, &reset, &mut sync);
        for p in [0, 1] {
            assert_eq!((m[p].current_count, m[p].count_to_run), (0, 0), "motor {p}");
        }
        assert_eq!((m[2].current_count, m[2].count_to_run), (60, 100));
        assert!(!m[0].run_forever);
    }
}
