//! `nxtbal vm`: the NXT bytecode VM for people: disassemble an .rxe, run it headless.

use super::{out_dir, ConfigArgs};
use anyhow::Context;
use clap::{Args, Subcommand};
use nxtbal::vm::io::HeadlessSettings;
use nxtbal::vm::opcodes::{self, Symbols};
use nxtbal::vm::rxe::Program;
use nxtbal::vm::{run_headless, Status, VmSettings};
use std::fmt::Write as _;
use std::path::{Path, PathBuf};
use std::sync::Arc;

/// Disassemble or run an .rxe program on nxtbal's NXT VM
#[derive(Debug, Args)]
pub struct VmCommand {
    #[command(subcommand)]
    command: VmSub,
}

#[derive(Debug, Subcommand)]
enum VmSub {
    /// Print an NBC-style listing of a program
    Disasm {
        /// The program (.rxe)
        program: PathBuf,
        /// nbc's symbol file (nbc -Y=FILE) for the names of variables and clumps
        #[arg(long, value_name = "FILE")]
        symbols: Option<PathBuf>,
    },
    /// Run a program headless: motors as the config's first-order model, sensors constant
    Run {
        /// The program (.rxe)
        program: PathBuf,
        #[command(flatten)]
        config: ConfigArgs,
        /// How long to run, s (simulated time)
        #[arg(long, default_value_t = 10.0, value_name = "S")]
        duration: f64,
        /// Output folder for io.csv and the files the program wrote
        /// [default: ./nxtbal-out/vm-run-<timestamp>/]
        #[arg(long, value_name = "DIR")]
        out: Option<PathBuf>,
        /// Print one JSON object on stdout instead of text
        #[arg(long)]
        json: bool,
    },
}

/// Runs the subcommand.
pub fn run(args: &VmCommand) -> anyhow::Result<()> {
    match &args.command {
        VmSub::Disasm { program, symbols } => disasm(program, symbols.as_deref()),
        VmSub::Run {
            program,
            config,
            duration,
            out,
            json,
        } => run_program(program, config, *duration, out, *json),
    }
}

fn load(path: &Path) -> anyhow::Result<Program> {
    let bytes = std::fs::read(path).with_context(|| format!("reading {}", path.display()))?;
    Program::load(&bytes).with_context(|| format!("loading {}", path.display()))
}

fn disasm(path: &Path, symbols: Option<&Path>) -> anyhow::Result<()> {
    let program = load(path)?;
    let symbols = match symbols {
        Some(p) => Symbols::parse(
            &std::fs::read_to_string(p).with_context(|| format!("reading {}", p.display()))?,
        ),
        None => Symbols::default(),
    };
    let mut text = String::new();
    writeln!(
        text,
        "; {} : file version {}.{}, {} dataspace entries, {} clumps, {} code words",
        path.display(),
        program.version.0,
        program.version.1,
        program.toc.len(),
        program.clumps.len(),
        program.code.len()
    )?;
    writeln!(text, "dseg segment")?;
    for (id, e) in program.toc.iter().enumerate() {
        let name = symbols
            .entries
            .get(id)
            .and_then(|n| n.clone())
            .unwrap_or_else(|| format!("ds{id}"));
        writeln!(
            text,
            "  {name} {} ; id {id}, desc {}",
            e.type_code.nbc_name(),
            e.desc
        )?;
    }
    writeln!(text, "dseg ends")?;
    for (i, c) in program.clumps.iter().enumerate() {
        let name = symbols
            .clumps
            .get(i)
            .and_then(|n| n.clone())
            .unwrap_or_else(|| format!("clump{i}"));
        writeln!(
            text,
            "thread {name} ; clump {i}, fire count {}, dependents {:?}",
            c.fire_count, c.dependents
        )?;
        let mut pc = c.code_start;
        while pc < c.code_end {
            match opcodes::decode(&program.code[..c.code_end], pc) {
                Ok((instr, len)) => {
                    writeln!(
                        text,
                        "lbl{pc:04}:\t{}",
                        opcodes::format_instr(&instr, pc, &symbols)
                    )?;
                    pc += len;
                }
                Err(e) => {
                    writeln!(text, "lbl{pc:04}:\t; {e}")?;
                    pc += 1;
                }
            }
        }
        writeln!(text, "endt")?;
    }
    print!("{text}");
    Ok(())
}

fn run_program(
    path: &Path,
    config: &ConfigArgs,
    duration_s: f64,
    out: &Option<PathBuf>,
    json: bool,
) -> anyhow::Result<()> {
    if !(duration_s.is_finite() && duration_s > 0.0 && duration_s <= 86_400.0) {
        anyhow::bail!("--duration {duration_s}: give a time in seconds, 0 < S <= 86400");
    }
    let program = Arc::new(load(path)?);
    let cfg = config.load()?;
    let world = HeadlessSettings::from_config(&cfg.virtual_brick);
    let settings = VmSettings {
        seed: cfg.virtual_brick.seed,
        ..VmSettings::default()
    };
    let result = run_headless(
        program,
        world,
        settings,
        (duration_s * 1000.0).round() as u32,
        10,
    );
    let dir = out_dir(out, "vm-run")?;
    let mut csv = String::from(
        "t_ms,a_power,a_applied,a_tacho,a_rotation,b_power,b_applied,b_tacho,b_rotation,c_power,c_applied,c_tacho,c_rotation,s1_type,s1_raw,s2_type,s2_raw,s3_type,s3_raw,s4_type,s4_raw\n",
    );
    for s in &result.trace {
        write!(csv, "{}", s.t_ms)?;
        for (p, applied, tacho, rot) in s.outputs {
            let applied = applied.map_or(String::new(), |a| a.to_string());
            write!(csv, ",{p},{applied},{tacho},{rot}")?;
        }
        for (t, raw) in s.inputs {
            write!(csv, ",{t},{raw}")?;
        }
        csv.push('\n');
    }
    let csv_path = dir.join("io.csv");
    nxtbal::io::write_atomic(&csv_path, csv.as_bytes())
        .with_context(|| format!("writing {}", csv_path.display()))?;
    let files_dir = dir.join("files");
    let mut written = Vec::new();
    for (name, f) in &result.io.files {
        std::fs::create_dir_all(&files_dir)
            .with_context(|| format!("creating {}", files_dir.display()))?;
        let p = files_dir.join(name);
        nxtbal::io::write_atomic(&p, &f.bytes)
            .with_context(|| format!("writing {}", p.display()))?;
        written.push((name.clone(), f.bytes.len()));
    }
    let (status, fault) = match &result.status {
        Status::Running => ("running", None),
        Status::Finished => ("finished", None),
        Status::Faulted(f) => ("faulted", Some(f.to_string())),
    };
    if json {
        let v = serde_json::json!({
            "program": path.display().to_string(),
            "status": status,
            "fault": fault,
            "elapsed_ms": result.elapsed_ms,
            "instructions": result.instructions,
            "screen": result.io.screen,
            "files": written.iter().map(|(n, b)| serde_json::json!({"name": n, "bytes": b})).collect::<Vec<_>>(),
            "tones": result.io.tones.len(),
            "io_csv": csv_path.display().to_string(),
        });
        println!("{v}");
    } else {
        println!(
            "{}: {status} after {:.3} s, {} instructions",
            path.display(),
            result.elapsed_ms as f64 / 1000.0,
            result.instructions
        );
        if let Some(f) = fault {
            println!("fault: {f}");
        }
        println!("screen:");
        for line in &result.io.screen {
            println!("  |{line:<16}|");
        }
        for (name, bytes) in &written {
            println!(
                "file {name}: {bytes} bytes -> {}",
                files_dir.join(name).display()
            );
        }
        println!("IO map every 10 ms: {}", csv_path.display());
        println!(
            "(timing is an estimate: {} instructions per ms)",
            VmSettings::default().instructions_per_ms
        );
    }
    if let Status::Faulted(f) = &result.status {
        return Err(super::Exit {
            code: 1,
            message: format!("the program faulted: {f}"),
        }
        .into());
    }
    Ok(())
}
