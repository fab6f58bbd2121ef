//! The `nxtbal` binary: parse, dispatch, print the error chain once, set the exit code.

mod cli;

use clap::Parser;
use cli::{Cli, Command};

fn main() {
    let cli = Cli::parse();
    let result = match &cli.command {
        Command::Tune(args) => cli::tune::run(args),
        Command::Simulate(args) => cli::simulate::run(args),
        Command::Brick(args) => cli::brick::run(args),
        Command::MotorTest(args) => cli::experiments::motor_test(args),
        Command::GyroIdle(args) => cli::experiments::gyro_idle(args),
        Command::Calibrate(args) => cli::experiments::calibrate_cmd(args),
        Command::Deploy(args) => cli::deploy::run(args),
        Command::Run(args) => cli::run::run(args),
        Command::Vm(args) => cli::vm::run(args),
    };
    if let Err(err) = result {
        eprintln!("error: {err}");
        if let Some(exit) = err.downcast_ref::<cli::Exit>() {
            std::process::exit(exit.code);
        }
        for cause in err.chain().skip(1) {
            eprintln!("  caused by: {cause}");
        }
        std::process::exit(1);
    }
}
