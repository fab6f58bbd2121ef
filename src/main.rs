//! The `nxtbal` binary: parse, dispatch, print the error chain once, set the exit code.

mod cli;

use clap::Parser;
use cli::{Cli, Command};

fn main() {
    let cli = Cli::parse();
    // A closed pipe (`nxtbal tune | head -1`) ends the program quietly. println! panics on EPIPE;
    // that panic prints nothing, unwinds (so every motor guard stops its motors, which killing
    // the process by SIGPIPE would not) and ends here with the shell's code for SIGPIPE.
    let default_hook = std::panic::take_hook();
    std::panic::set_hook(Box::new(move |info| {
        if !is_broken_pipe(info.payload()) {
            default_hook(info);
        }
    }));
    let result = match std::panic::catch_unwind(|| dispatch(&cli)) {
        Ok(result) => result,
        Err(payload) if is_broken_pipe(payload.as_ref()) => std::process::exit(141),
        Err(payload) => std::panic::resume_unwind(payload),
    };
    // A signal caught after the motors were done (while plotting, say) still ends the process
    // as the signal would have: 128 + its number.
    if let (Ok(()), Some(code)) = (&result, cli::experiments::signal_received()) {
        eprintln!(
            "error: stopped by {}; what was written before it is kept",
            cli::experiments::stopped_by()
        );
        std::process::exit(code);
    }
    if let Err(err) = result {
        // A closed stdout seen as an error (rather than a panic) ends as quietly.
        if err.chain().any(|c| {
            c.downcast_ref::<std::io::Error>()
                .is_some_and(|e| e.kind() == std::io::ErrorKind::BrokenPipe)
        }) {
            std::process::exit(141);
        }
        eprintln!("error: {err}");
        let remedy = cli::hints::remedy(&err);
        if let Some(exit) = err.downcast_ref::<cli::Exit>() {
            if let Some(r) = remedy {
                eprintln!("  to fix: {r}");
            }
            std::process::exit(exit.code);
        }
        for cause in err.chain().skip(1) {
            eprintln!("  caused by: {cause}");
        }
        if let Some(r) = remedy {
            eprintln!("  to fix: {r}");
        }
        std::process::exit(1);
    }
}

/// Whether a panic is println!'s on a closed pipe.
fn is_broken_pipe(payload: &(dyn std::any::Any + Send)) -> bool {
    let text = payload
        .downcast_ref::<String>()
        .map(String::as_str)
        .or_else(|| payload.downcast_ref::<&str>().copied())
        .unwrap_or_default();
    text.starts_with("failed printing to std") && text.contains("Broken pipe")
}

fn dispatch(cli: &Cli) -> anyhow::Result<()> {
    match &cli.command {
        Command::Init(args) => cli::init::run(args),
        Command::Tune(args) => cli::tune::run(args),
        Command::Simulate(args) => cli::simulate::run(args),
        Command::Brick(args) => cli::brick::run(args),
        Command::MotorTest(args) => cli::motor_test::motor_test(args),
        Command::Identify(args) => cli::identify::run(args),
        Command::GyroIdle(args) => cli::gyro_idle::gyro_idle(args),
        Command::Calibrate(args) => cli::calibrate::calibrate_cmd(args),
        Command::Deploy(args) => cli::deploy::run(args),
        Command::Run(args) => cli::run::run(args),
        Command::Vm(args) => cli::vm::run(args),
        Command::Completions { shell } => cli::completions(*shell),
        Command::Man => cli::man(),
    }
}
