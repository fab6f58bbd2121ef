//! The virtual brick's world: the motors and the sensors the brick's modules
//! ([`crate::vm::io::Modules`]) sit in, on the bench or in the robot standing on the floor. The
//! modules (the IO map, the AVR exchange, the flash, the speaker and the screen) are the VM's;
//! this is what they drive and read: [`BrickWorld`] implements [`World`].

use super::Body;
use crate::control::driver::{RobotBody, Tallies};
use crate::model::gyro::Gyro;
use crate::model::motor::{Drive, MotorModel, MotorParams, MotorState};
pub use crate::vm::io::{Kept, UPDATE_MODE, UPDATE_SPEED, UPDATE_TACHO_LIMIT};
use crate::vm::io::{Modules, World, LOWSPEED, LOWSPEED_9V, OUTPUT_PORTS};

/// The virtual brick's hardware: the modules over its world.
pub type Hardware = Modules<BrickWorld>;

/// Tones kept (a program that beeps in a loop must not grow the brick for ever).
pub const TONES_KEPT: usize = Kept::BRICK.sounds;

/// The robot of a config standing on the floor: its wheels are two of the brick's motors, its
/// pitch rate is what the gyro senses.
pub struct RobotWorld {
    body: RobotBody,
    /// The robot as it stands before a program starts (a new program finds it there again).
    standing: RobotBody,
    /// No program runs: the world's tallies stop (the robot is picked up).
    idle: bool,
    /// The wheel ports (0..3).
    wheel_ports: [usize; 2],
    /// The motor mount: shaft angle = mount × (wheel − pitch).
    mount: f64,
    /// The gyro reads `gyro_sign` × pitch rate.
    gyro_sign: f64,
    fall_rad: f64,
    /// The pushes, `(s after the release, pitch-rate change deg/s)`, in time order.
    pushes: Vec<(f64, f64)>,
    /// The actuator delay, s: the wheels feel the mean power of this long ago.
    output_delay_s: f64,
    /// The mean powers of the last `output_delay_s` (and the one in force before them), each
    /// with the time it was applied from, oldest first.
    delayed: std::collections::VecDeque<(f64, f64)>,
    /// What happened since the robot was last stood up.
    run: RunTallies,
}

/// A run's tallies in the robot world, from the moment the robot is stood up: the driver's
/// (pushes, pitch, fall, counted from the release), and what only a program on the brick shows.
#[derive(Debug, Clone, Copy, Default)]
struct RunTallies {
    released_at_s: Option<f64>,
    loop_tallies: Tallies,
    max_power: i32,
    /// The program's writes to the left wheel's output (count, first and last time, s) since
    /// the release: one a loop.
    writes: (u64, f64, f64),
}

/// What the robot world saw, for a report.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct RobotWorldState {
    /// When the program first drove a wheel (the user let go), s of brick time.
    pub released_at_s: Option<f64>,
    /// When |pitch| passed the fall angle, s of brick time.
    pub fell_at_s: Option<f64>,
    /// The true state `[theta, psi, theta_dot, psi_dot]` (the robot's convention).
    pub state: [f64; 4],
    /// RMS of the true pitch since the release, deg.
    pub rms_pitch_deg: f64,
    /// The largest |power| the wheels were driven at, %.
    pub max_power: i32,
    /// The mean interval between the program's writes to the left wheel's output since the
    /// release (the loop period the program achieves), ms; None before two writes.
    pub loop_period_ms: Option<f64>,
}

impl RobotWorld {
    /// `body` with its wheels on `wheel_ports`, the motor mount sign, the sign the gyro reads
    /// the pitch rate with, the fall angle (deg), the pushes (`(s after the release, pitch-rate
    /// change deg/s)`) and the actuator delay beyond the firmware's, ms. The robot is held still
    /// where it stands until the program first drives a wheel.
    pub fn new(
        body: RobotBody,
        wheel_ports: [usize; 2],
        mount: f64,
        gyro_sign: f64,
        fall_angle_deg: f64,
        mut pushes: Vec<(f64, f64)>,
        output_delay_ms: u32,
    ) -> RobotWorld {
        pushes.sort_by(|a, b| a.0.total_cmp(&b.0));
        RobotWorld {
            pushes,
            output_delay_s: f64::from(output_delay_ms) / 1000.0,
            delayed: std::collections::VecDeque::new(),
            body,
            standing: body,
            idle: false,
            wheel_ports: wheel_ports.map(|p| p.min(2)),
            mount,
            gyro_sign,
            fall_rad: fall_angle_deg.to_radians(),
            run: RunTallies::default(),
        }
    }

    /// A program starts: the robot stands where it stood at first, held, and the tallies
    /// start again (as a user stands the robot up before starting a program).
    pub fn restart(&mut self) {
        self.body = self.standing;
        self.idle = false;
        self.run = RunTallies::default();
        self.delayed.clear();
    }

    /// The program ended: what happens next is not the program's run.
    pub fn stop(&mut self) {
        self.idle = true;
    }

    fn shaft_deg(&self) -> (f64, f64) {
        let x = self.body.state();
        match self.body {
            RobotBody::Nxtway { .. } => (
                self.mount * (x[0] - x[1]).to_degrees(),
                self.mount * (x[2] - x[3]).to_degrees(),
            ),
            // The pendulum's shaft is its own state.
            RobotBody::Pendulum { shaft, .. } => (shaft.angle_deg, shaft.speed_deg_s),
        }
    }

    fn state_report(&self) -> RobotWorldState {
        let r = &self.run;
        RobotWorldState {
            released_at_s: r.released_at_s,
            fell_at_s: r.loop_tallies.fell_at_s,
            state: self.body.state(),
            rms_pitch_deg: r.loop_tallies.rms_pitch_deg(),
            max_power: r.max_power,
            loop_period_ms: (r.writes.0 >= 2)
                .then(|| 1000.0 * (r.writes.2 - r.writes.1) / (r.writes.0 - 1) as f64),
        }
    }
}

/// What the brick's motors and sensors sit in.
pub enum Scene {
    /// Motors spin free, the robot is held (`virtual.world = "bench"`).
    Bench(Box<dyn Body>),
    /// The robot stands on the floor (`virtual.world = "robot"`).
    Robot(Box<RobotWorld>),
}

/// The brick's world: its three motors, its gyro and accelerometer, its battery, in a
/// [`Scene`].
pub struct BrickWorld {
    /// The battery, mV.
    pub battery_mv: u16,
    /// The motors' model.
    pub motor_model: MotorModel,
    /// `motor_model` at `battery_mv`.
    pub motor_params: MotorParams,
    /// The motors' shafts.
    pub motors: [MotorState; OUTPUT_PORTS],
    /// The HiTechnic gyro.
    pub gyro: Gyro,
    /// The gyro's input port (0..4).
    pub gyro_port: usize,
    /// The accelerometer's input port (0..4).
    pub accel_port: usize,
    /// The touch and light sensors.
    pub sensors: super::BenchSensors,
    /// The touch sensor held down by hand (`brick serve`'s stdin), besides its schedule.
    pub touch_held_by_hand: bool,
    /// Bench or robot.
    pub scene: Scene,
}

impl BrickWorld {
    /// Changes the battery: what the brick reports and, for DC motors, what drives them.
    pub fn set_battery_mv(&mut self, battery_mv: u16) {
        self.battery_mv = battery_mv;
        self.motor_params = self.motor_model.at_battery(f64::from(battery_mv));
    }

    /// The robot world, if the brick stands in one.
    pub fn robot_mut(&mut self) -> Option<&mut RobotWorld> {
        match &mut self.scene {
            Scene::Robot(r) => Some(r),
            Scene::Bench(_) => None,
        }
    }

    /// The robot world's report, if the brick stands in one.
    pub fn robot_state(&self) -> Option<RobotWorldState> {
        match &self.scene {
            Scene::Robot(r) => Some(r.state_report()),
            Scene::Bench(_) => None,
        }
    }

    /// The rate the gyro senses now, deg/s.
    fn gyro_rate_deg_s(&self) -> f64 {
        match &self.scene {
            Scene::Bench(body) => body.gyro_rate_deg_s(),
            Scene::Robot(robot) => {
                if robot.run.released_at_s.is_none() || robot.run.loop_tallies.fell_at_s.is_some() {
                    0.0
                } else {
                    robot.gyro_sign * robot.body.state()[3].to_degrees()
                }
            }
        }
    }

    /// The accelerometer's x, y, z in counts (about 200 per g).
    pub fn accel_counts(&self) -> [i16; 3] {
        match &self.scene {
            Scene::Bench(body) => body.accel_counts(),
            Scene::Robot(robot) => {
                let psi = robot.body.state()[1];
                [(200.0 * psi.cos()) as i16, (200.0 * psi.sin()) as i16, 0]
            }
        }
    }

    /// The HiTechnic accelerometer's register file (I2C address 0x02).
    pub fn accel_registers(&self, start: u8, count: usize) -> Vec<u8> {
        let mut regs = [0u8; 0x50];
        regs[0x00..0x08].copy_from_slice(b"\xfdV1.1   ");
        regs[0x08..0x10].copy_from_slice(b"HITECHNC");
        regs[0x10..0x18].copy_from_slice(b"Accel.  ");
        for (i, v) in self.accel_counts().iter().enumerate() {
            let v = (*v).clamp(-512, 511);
            regs[0x42 + i] = (v >> 2) as u8;
            regs[0x45 + i] = (v & 0x03) as u8;
        }
        (0..count)
            .map(|k| regs.get(start as usize + k).copied().unwrap_or(0))
            .collect()
    }
}

impl World for BrickWorld {
    fn advance(&mut self, now_s: f64, dt_s: f64, drives: [Drive; OUTPUT_PORTS]) {
        match &mut self.scene {
            Scene::Bench(body) => {
                for (m, d) in self.motors.iter_mut().zip(drives) {
                    m.step(&self.motor_params, d, dt_s);
                }
                let speeds = self.motors.map(|m| m.speed_deg_s);
                body.advance(dt_s, speeds);
            }
            Scene::Robot(robot) => {
                let [l, r] = robot.wheel_ports;
                for (p, (m, d)) in self.motors.iter_mut().zip(drives).enumerate() {
                    if p != l && p != r {
                        m.step(&self.motor_params, d, dt_s);
                    }
                }
                let power_of = |d: Drive| match d {
                    Drive::Power(p) => p,
                    // A shorted motor and, approximately, a free one: no drive voltage.
                    Drive::Brake | Drive::Coast => 0.0,
                };
                let mean = (power_of(drives[l]) + power_of(drives[r])) / 2.0;
                let driven =
                    matches!(drives[l], Drive::Power(_)) || matches!(drives[r], Drive::Power(_));
                if robot.run.released_at_s.is_none() && driven && !robot.idle {
                    robot.run.released_at_s = Some(now_s);
                }
                let tallies = &mut robot.run.loop_tallies;
                if let (Some(released), None, false) =
                    (robot.run.released_at_s, tallies.fell_at_s, robot.idle)
                {
                    for &(_, rate) in tallies.due_pushes(&robot.pushes, now_s - released) {
                        robot.body.push(rate.to_radians());
                    }
                    robot.run.max_power = robot.run.max_power.max(mean.abs().round() as i32);
                    // The power the wheels feel: the one applied `output_delay_s` ago (none
                    // before the release). The physics steps are at most 1 ms but of any
                    // length, so the delay is kept in time, not in steps.
                    if robot.delayed.back().is_none_or(|&(_, p)| p != mean) {
                        robot.delayed.push_back((now_s, mean));
                    }
                    let felt_at = now_s - robot.output_delay_s + 1e-9;
                    while robot.delayed.len() > 1 && robot.delayed[1].0 <= felt_at {
                        robot.delayed.pop_front();
                    }
                    let felt = match robot.delayed.front() {
                        Some(&(t, p)) if t <= felt_at => p,
                        _ => 0.0,
                    };
                    let drive = robot.body.drive_for(felt.round() as i32, robot.mount);
                    robot.body.apply(drive);
                    robot.body.advance_by(dt_s);
                    let psi = robot.body.state()[1];
                    tallies.pitch_step(psi, now_s + dt_s, robot.fall_rad);
                }
                let (angle, speed) = robot.shaft_deg();
                for p in [l, r] {
                    self.motors[p] = MotorState {
                        angle_deg: angle,
                        speed_deg_s: if robot.run.loop_tallies.fell_at_s.is_some() {
                            0.0
                        } else {
                            speed
                        },
                    };
                }
            }
        }
    }

    fn shaft_deg(&self, port: usize) -> f64 {
        self.motors[port].angle_deg
    }

    fn adc(&mut self, port: usize, sensor_type: u8, now_s: f64) -> u16 {
        if port == self.gyro_port && !matches!(sensor_type, LOWSPEED | LOWSPEED_9V) {
            let rate = self.gyro_rate_deg_s();
            self.gyro.read_raw(now_s, rate)
        } else {
            if self.touch_held_by_hand && self.sensors.touch_port == Some(port) {
                return super::TOUCH_PRESSED_AD;
            }
            // Nothing analog connected: the input is pulled up.
            self.sensors.adc(port, now_s).unwrap_or(1023)
        }
    }

    fn battery_mv(&self) -> u16 {
        self.battery_mv
    }

    /// A HiTechnic accelerometer at I2C address 0x02 on `accel_port` answers register reads.
    fn i2c(&mut self, port: usize, tx: &[u8], rx_len: usize) -> Option<Vec<u8>> {
        if port == self.accel_port && tx.first() == Some(&0x02) {
            tx.get(1).map(|reg| self.accel_registers(*reg, rx_len))
        } else {
            None
        }
    }

    fn output_updated(&mut self, port: usize, running: bool, now_s: f64) {
        let Scene::Robot(robot) = &mut self.scene else {
            return;
        };
        if robot.wheel_ports.contains(&port)
            && robot.run.released_at_s.is_none()
            && !robot.idle
            && running
        {
            // The program drives a wheel for the first time: the user lets go.
            robot.run.released_at_s = Some(now_s);
        }
        if port == robot.wheel_ports[0] && robot.run.released_at_s.is_some() {
            let w = &mut robot.run.writes;
            if w.0 == 0 {
                w.1 = now_s;
            }
            w.0 += 1;
            w.2 = now_s;
        }
    }
}
