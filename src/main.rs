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
        Command::Deploy(args) => cli::deploy::run(args),
        Command::MotorTest(_) => std::process::exit(cli::not_built("motor-test", 4)),
        Command::GyroIdle(_) => std::process::exit(cli::not_built("gyro-idle", 4)),
        Command::Calibrate(_) => std::process::exit(cli::not_built("calibrate", 4)),
        Command::Run(_) => std::process::exit(cli::not_built("run", 7)),
    };
    if let Err(err) = result {
        eprintln!("error: {err}");
        for cause in err.chain().skip(1) {
            eprintln!("  caused by: {cause}");
        }
        std::process::exit(1);
    }
}
