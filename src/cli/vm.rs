//! `nxtbal vm`: the NXT bytecode VM for people: disassemble an .rxe, run it headless, and
//! calibrate its timing estimate on a real brick (timing-program, fit-timing).

use super::{out_dir, ConfigArgs};
use anyhow::Context;
use clap::{Args, Subcommand};
use nxtbal::vm::io::HeadlessSettings;
use nxtbal::vm::opcodes::{self, Symbols};
use nxtbal::vm::rxe::Program;
use nxtbal::vm::timing::{self, CostTable};
use nxtbal::vm::{run_headless_traced, Status, VmSettings};
use std::fmt::Write as _;
use std::path::{Path, PathBuf};
use std::sync::Arc;

/// Disassemble or run an .rxe program on nxtbal's NXT VM; calibrate its timing on a brick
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
        /// The VM's cost table (TOML, as `vm fit-timing --out` writes it) [default: derived
        /// from the published empty-loop figure]
        #[arg(long, value_name = "FILE")]
        costs: Option<PathBuf>,
        /// Print one JSON object on stdout instead of text
        #[arg(long)]
        json: bool,
        /// Save the screen the program left as a PNG (100 × 64, one image pixel per LCD pixel,
        /// set pixels black)
        #[arg(long, value_name = "PATH.png")]
        screen: Option<PathBuf>,
        /// Print every system call on stderr as it is made, one line each: the tick, the
        /// call's name, its arguments by name before the call, and what it wrote (or the
        /// fault it ended the program with)
        #[arg(long)]
        trace_syscalls: bool,
    },
    /// Write the timing calibration program (timing.nxc) and compile it (timing.rxe) to run on
    /// a brick; it writes timing.csv there
    ///
    /// The VM's timing is an estimate: a cost per opcode class, by default derived from the one
    /// published figure (an empty 10 000-iteration NXC loop took about 0.773 s on firmware
    /// 1.29/1.31). To fit it to your brick: `nxtbal vm timing-program --out DIR`, `nxtbal brick
    /// push DIR/timing.rxe`, run "timing" on the brick (about 15 s; the motors do not move),
    /// `nxtbal brick pull timing.csv`, `nxtbal vm fit-timing timing.csv --out costs.toml`, then
    /// `nxtbal vm run PROG.rxe --costs costs.toml`.
    TimingProgram {
        /// Output folder [default: ./nxtbal-out/timing-program-<timestamp>/]
        #[arg(long, value_name = "DIR")]
        out: Option<PathBuf>,
        /// Config (for deploy.nbc_path)
        #[command(flatten)]
        config: ConfigArgs,
    },
    /// Fit the VM's cost table from the timing.csv the calibration program wrote on a brick
    ///
    /// The VM's timing is an estimate: a cost per opcode class, by default derived from the one
    /// published figure (an empty 10 000-iteration NXC loop took about 0.773 s on firmware
    /// 1.29/1.31). To fit it to your brick: `nxtbal vm timing-program --out DIR`, `nxtbal brick
    /// push DIR/timing.rxe`, run "timing" on the brick (about 15 s; the motors do not move),
    /// `nxtbal brick pull timing.csv`, `nxtbal vm fit-timing timing.csv --out costs.toml`, then
    /// `nxtbal vm run PROG.rxe --costs costs.toml`.
    ///
    /// timing.csv: a header `bench,loops,per_loop,elapsed_ms` and one row per benchmark (lines
    /// starting with # are comments). Each class costs (elapsed − loops × empty's ms per loop)
    /// × (1000 − other_modules_us) / (loops × per_loop) µs. The table is TOML: note,
    /// other_modules_us and <class>_us for move, math, float, compare, branch, control, array,
    /// numtostr, io, setout, setout_pair, draw_text, file_write, syscall.
    FitTiming {
        /// The file (nxtbal brick pull timing.csv)
        file: PathBuf,
        /// Write the fitted table here (TOML, for vm run --costs)
        #[arg(long, value_name = "FILE")]
        out: Option<PathBuf>,
        /// The table whose other_modules_us and unmeasured classes the fit keeps [default: the
        /// default table]
        #[arg(long, value_name = "FILE")]
        base: Option<PathBuf>,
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
            costs,
            json,
            screen,
            trace_syscalls,
        } => run_program(
            program,
            config,
            *duration,
            costs.as_deref(),
            &RunOutputs {
                out,
                json: *json,
                screen: screen.as_deref(),
                trace_syscalls: *trace_syscalls,
            },
        ),
        VmSub::TimingProgram { out, config } => timing_program(out, config),
        VmSub::FitTiming {
            file,
            out,
            base,
            json,
        } => fit_timing(file, out.as_deref(), base.as_deref(), *json),
    }
}

/// Reads a cost file, naming it and the line at fault.
fn load_costs(path: &Path) -> anyhow::Result<CostTable> {
    let bytes = nxtbal::io::read_input_file(path, nxtbal::io::MAX_INPUT_FILE_BYTES)
        .with_context(|| format!("reading the cost table {}", path.display()))?;
    let text = String::from_utf8_lossy(&bytes);
    CostTable::from_toml(&text).with_context(|| format!("the cost table {}", path.display()))
}

fn timing_program(out: &Option<PathBuf>, config: &ConfigArgs) -> anyhow::Result<()> {
    let dir = out_dir(out, "timing-program")?;
    let source = nxtbal::nxc::generate::TIMING_PROGRAM;
    let nxc = dir.join("timing.nxc");
    nxtbal::io::write_atomic(&nxc, source.as_bytes())
        .with_context(|| format!("writing {}", nxc.display()))?;
    println!("wrote {}", nxc.display());
    let cfg = config.load()?;
    let compiled =
        nxtbal::workflows::deploy::build_source(source, "timing.nxc", &cfg.deploy.nbc_path)?;
    let rxe = dir.join("timing.rxe");
    nxtbal::io::write_atomic(&rxe, &compiled.rxe)
        .with_context(|| format!("writing {}", rxe.display()))?;
    println!("wrote {} ({} bytes)", rxe.display(), compiled.rxe.len());
    println!(
        "next: nxtbal brick push {}; run \"timing\" on the brick (about 15 s, it shows \"timing \
         done\"); nxtbal brick pull {}; nxtbal vm fit-timing {} --out costs.toml",
        rxe.display(),
        timing::TIMING_CSV_FILE,
        timing::TIMING_CSV_FILE
    );
    Ok(())
}

fn fit_timing(
    file: &Path,
    out: Option<&Path>,
    base: Option<&Path>,
    json: bool,
) -> anyhow::Result<()> {
    let base = match base {
        Some(p) => load_costs(p)?,
        None => CostTable::default(),
    };
    let bytes = nxtbal::io::read_input_file(file, nxtbal::io::MAX_INPUT_FILE_BYTES)
        .with_context(|| format!("reading {}", file.display()))?;
    let text = String::from_utf8_lossy(&bytes);
    let fit = timing::fit(&text, &base).with_context(|| format!("fitting {}", file.display()))?;
    let mut table = fit.table.clone();
    table.note = format!("fitted from {} by nxtbal vm fit-timing", file.display());
    if let Some(out) = out {
        nxtbal::io::write_atomic(out, table.to_toml().as_bytes())
            .with_context(|| format!("writing {}", out.display()))?;
    }
    if json {
        let costs: serde_json::Map<String, serde_json::Value> = timing::CostClass::ALL
            .iter()
            .map(|c| (c.key(), serde_json::json!(table.get(*c))))
            .collect();
        let v = serde_json::json!({
            "file": file.display().to_string(),
            "other_modules_us": table.other_modules_us,
            "costs_us": costs,
            "rows": fit.rows,
            "empty_loop_s": fit.empty_loop_s,
            "empty_loop_fitted_s": fit.empty_loop_fitted_s,
            "published_empty_loop_s": timing::PUBLISHED_EMPTY_LOOP_S,
            "warnings": fit.warnings,
            "out": out.map(|p| p.display().to_string()),
        });
        println!("{v}");
        return Ok(());
    }
    println!(
        "{}: {} benches; VM share {:.0} µs of each 1 ms frame (other_modules_us {:.1}, kept)",
        file.display(),
        fit.rows.len(),
        table.frame_budget_us(),
        table.other_modules_us
    );
    println!(
        "empty loop: {:.3} s per {} iterations measured, {:.3} s from the fitted costs \
         (published: {} s on LEGO 1.31)",
        fit.empty_loop_s,
        timing::PUBLISHED_EMPTY_LOOP_ITERATIONS,
        fit.empty_loop_fitted_s,
        timing::PUBLISHED_EMPTY_LOOP_S
    );
    println!("{:<14} {:>10} {:>10}", "class", "fitted µs", "default µs");
    let default = CostTable::default();
    for c in timing::CostClass::ALL {
        println!(
            "{:<14} {:>10.3} {:>10.3}",
            c.name(),
            table.get(c),
            default.get(c)
        );
    }
    for w in &fit.warnings {
        println!("warning: {w}");
    }
    match out {
        Some(out) => println!(
            "wrote {} (use it: nxtbal vm run PROG.rxe --costs {})",
            out.display(),
            out.display()
        ),
        None => println!("(not written: give --out costs.toml)"),
    }
    Ok(())
}

fn load(path: &Path) -> anyhow::Result<Program> {
    let bytes = nxtbal::io::read_input_file(path, nxtbal::vm::rxe::MAX_RXE_BYTES as u64)
        .with_context(|| format!("reading {}", path.display()))?;
    Program::load(&bytes).with_context(|| format!("loading {}", path.display()))
}

fn disasm(path: &Path, symbols: Option<&Path>) -> anyhow::Result<()> {
    let program = load(path)?;
    let symbols = match symbols {
        Some(p) => {
            let bytes = nxtbal::io::read_input_file(p, nxtbal::io::MAX_INPUT_FILE_BYTES)
                .with_context(|| format!("reading the symbols {}", p.display()))?;
            Symbols::parse(&String::from_utf8_lossy(&bytes))
        }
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

/// What `vm run` writes and prints.
struct RunOutputs<'a> {
    /// `--out`.
    out: &'a Option<PathBuf>,
    /// `--json`.
    json: bool,
    /// `--screen`.
    screen: Option<&'a Path>,
    /// `--trace-syscalls`.
    trace_syscalls: bool,
}

fn run_program(
    path: &Path,
    config: &ConfigArgs,
    duration_s: f64,
    costs: Option<&Path>,
    outputs: &RunOutputs<'_>,
) -> anyhow::Result<()> {
    let &RunOutputs {
        out,
        json,
        screen,
        trace_syscalls,
    } = outputs;
    if !(duration_s.is_finite() && duration_s > 0.0 && duration_s <= 86_400.0) {
        usage_bail!("--duration {duration_s}: give a time in seconds, 0 < S <= 86400");
    }
    let program = Arc::new(load(path)?);
    let cfg = config.load()?;
    let table = match costs {
        Some(p) => load_costs(p)?,
        None if !cfg.virtual_brick.vm_costs_file.is_empty() => {
            load_costs(Path::new(&cfg.virtual_brick.vm_costs_file))
                .context("virtual.vm_costs_file")?
        }
        None => CostTable::default(),
    };
    let world = HeadlessSettings::from_config(&cfg.virtual_brick);
    let settings = VmSettings {
        seed: cfg.virtual_brick.seed,
        costs: table.clone(),
        trace_syscalls,
        ..VmSettings::default()
    };
    let result = run_headless_traced(
        program,
        world,
        settings,
        (duration_s * 1000.0).round() as u32,
        10,
        &mut |call| eprintln!("syscall {call}"),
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
    if let Some(p) = screen {
        nxtbal::io::write_atomic(p, &screen_png(&result.io.display)?)
            .with_context(|| format!("writing {}", p.display()))?;
    }
    let (status, fault) = match &result.status {
        Status::Running => ("running", None),
        Status::Finished => ("finished", None),
        Status::Aborted => ("aborted", None),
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
            "timing": result.timing,
            "timing_is_estimate": true,
            "costs": costs.map_or("default".to_string(), |p| p.display().to_string()),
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
        let t = &result.timing;
        println!(
            "timing (an estimate, {} cost table): VM busy {:.0} µs per frame on average, at \
             most {:.0} of {:.0}; longest busy spell {:.2} ms, mean {:.2} ms over {} spells",
            costs.map_or("the default".to_string(), |p| p.display().to_string()),
            t.mean_busy_us_per_frame,
            t.max_busy_us_per_frame,
            t.frame_budget_us,
            t.max_busy_spell_ms,
            t.mean_busy_spell_ms,
            t.busy_spells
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

/// The screen as a PNG: one image pixel per LCD pixel, set pixels black on white.
fn screen_png(screen: &nxtbal::vm::display::Screen) -> anyhow::Result<Vec<u8>> {
    use nxtbal::vm::display::{HEIGHT, WIDTH};
    use resvg::tiny_skia::{Pixmap, PremultipliedColorU8};
    let mut pixmap = Pixmap::new(WIDTH as u32, HEIGHT as u32)
        .ok_or_else(|| anyhow::anyhow!("the screen has no area"))?;
    let (on, off) = (
        PremultipliedColorU8::from_rgba(0, 0, 0, 255),
        PremultipliedColorU8::from_rgba(255, 255, 255, 255),
    );
    let (Some(on), Some(off)) = (on, off) else {
        anyhow::bail!("opaque colours are premultiplied");
    };
    for (row, pixels) in screen.rows().iter().enumerate() {
        for (x, &lit) in pixels.iter().enumerate() {
            pixmap.pixels_mut()[row * WIDTH + x] = if lit { on } else { off };
        }
    }
    Ok(pixmap.encode_png()?)
}
