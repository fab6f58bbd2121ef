//! `nxtbal deploy`: generate the balancing NXC program, compile it with nbc, upload and verify it.

use super::brick::BrickArgs;
use super::ConfigArgs;
use anyhow::Context;
use clap::Args;
use nxtbal::config::TemplateKind;
use nxtbal::nxc::generate::{gain_names, GainSource, ProgramSpec};
use nxtbal::nxc::nbc::NbcError;
use nxtbal::nxc::upload::Phase;
use nxtbal::nxt::brick::Brick;
use nxtbal::workflows::deploy;
use std::path::PathBuf;

/// Generate the balancing NXC program, compile it with nbc, upload and verify it
#[derive(Debug, Args)]
pub struct DeployArgs {
    #[command(flatten)]
    config: ConfigArgs,
    #[command(flatten)]
    brick: BrickArgs,
    /// Gains from a tune result (result.toml)
    #[arg(long, value_name = "FILE", conflicts_with = "gains")]
    result: Option<PathBuf>,
    #[arg(long, value_name = "LIST", allow_hyphen_values = true, value_parser = super::parse_gain_list,
          help = super::gains_help("default for servo: the NXTway-GS servo LQR; for htway: deploy.htway_gains"))]
    gains: Option<super::GainList>,
    /// The template [default: deploy.template, "seed"]
    #[arg(long, value_parser = super::template_parser())]
    template: Option<TemplateKind>,
    /// Name on the brick [default: deploy.program, "nxtbal.rxe"]
    #[arg(long, value_name = "NAME")]
    name: Option<String>,
    /// Start the program once it is verified
    #[arg(long)]
    run: bool,
    /// Only generate and compile; do not touch a brick
    #[arg(long)]
    dry_run: bool,
    /// Keep the .nxc and .rxe in this folder [default with --dry-run: ./nxtbal-out/deploy-<timestamp>/]
    #[arg(long, value_name = "DIR")]
    out: Option<PathBuf>,
    /// Print one JSON object (program, bytes, verified, ...)
    #[arg(long)]
    json: bool,
    /// No progress bar
    #[arg(long, short)]
    quiet: bool,
}

/// Runs `nxtbal deploy`.
pub fn run(args: &DeployArgs) -> anyhow::Result<()> {
    let with_result = match &args.result {
        Some(path) => Some(args.config.load_with_result(path)?),
        None => None,
    };
    let mut config = match &with_result {
        Some(w) => w.config.clone(),
        None => args.config.load()?,
    };
    if let Some(name) = &args.name {
        nxtbal::nxc::check_program_name(name).map_err(anyhow::Error::msg)?;
        config.deploy.program = name.clone();
    }
    let chosen = super::chosen_gains(
        args.template,
        args.result.as_deref().zip(with_result.as_ref()),
        args.gains.as_ref(),
        &config,
    )?;
    let (kind, gains) = (chosen.template, &chosen.gains);
    if let Some((spec, value)) = gains.unused() {
        eprintln!(
            "note: {} {} = {value} is not in the {} program: it runs without it",
            match &chosen.source {
                GainSource::ResultFile { path, .. } => path.as_str(),
                _ => "--gains",
            },
            spec.name,
            kind.name()
        );
    }
    if kind == TemplateKind::Servo && config.deploy.loop_period_ms != 4 && !args.json {
        eprintln!(
            "note: NXTway-GS runs its servo loop every 4 ms; deploy.loop_period_ms is {} \
             (--set deploy.loop_period_ms=4)",
            config.deploy.loop_period_ms
        );
    }
    let name = config.deploy.program.clone();
    let stem = name
        .rsplit_once('.')
        .map_or(name.as_str(), |(s, _)| s)
        .to_string();
    let nxc_name = format!("{stem}.nxc");

    // A dry run keeps what it made: in --out, else in ./nxtbal-out/deploy-<timestamp>/.
    let out = match (&args.out, args.dry_run) {
        (Some(dir), _) => Some(dir.clone()),
        (None, true) => Some(super::out_dir(&None, "deploy")?),
        (None, false) => None,
    };
    let built = deploy::build_balancing(
        &chosen,
        &ProgramSpec::from_config(&config),
        &nxc_name,
        &nxtbal::io::utc_now_iso(),
    );
    // The source is kept even when nbc refuses it, for the user to read.
    let nxc = match &built {
        Ok(b) => Some(b.nxc.as_str()),
        Err(deploy::BuildError::Compile { nxc, .. }) => Some(nxc.as_str()),
        Err(_) => None,
    };
    if let (Some(dir), Some(nxc)) = (&out, nxc) {
        std::fs::create_dir_all(dir)
            .with_context(|| format!("creating the output folder {}", dir.display()))?;
        let path = dir.join(&nxc_name);
        nxtbal::io::write_atomic(&path, nxc.as_bytes())
            .with_context(|| format!("writing {}", path.display()))?;
    }
    let compiled = built.map_err(|e| compile_error(e, out.as_ref(), &nxc_name))?;
    for w in &compiled.warnings {
        eprintln!("nbc warning: {w}");
    }
    if let Some(dir) = &out {
        let path = dir.join(format!("{stem}.rxe"));
        nxtbal::io::write_atomic(&path, &compiled.rxe)
            .with_context(|| format!("writing {}", path.display()))?;
    }
    let inexact: Vec<String> = compiled
        .constants
        .iter()
        .filter(|(n, c)| !c.is_exact() && gain_names(kind).contains(&n.as_str()))
        .map(|(n, c)| {
            format!(
                "{n} = {} becomes {}",
                nxtbal::nxc::literal::float_literal(c.given).unwrap_or_default(),
                nxtbal::nxc::literal::float_literal(f64::from(c.on_brick)).unwrap_or_default()
            )
        })
        .collect();
    if !inexact.is_empty() && !args.json {
        eprintln!(
            "note: the brick computes in 32-bit floats: {}",
            inexact.join(", ")
        );
    }

    let bytes = compiled.rxe.len();
    let mut summary = serde_json::json!({
        "program": name,
        "template": kind.name(),
        "gains": gains.values(),
        "gains_on_brick": compiled.constants.iter()
            .filter(|(n, _)| gain_names(kind).contains(&n.as_str()))
            .map(|(_, c)| f64::from(c.on_brick)).collect::<Vec<_>>(),
        "bytes": bytes,
        "rxe_version": format!("{}.{}", compiled.version.major, compiled.version.minor),
        "loop_period_ms": config.deploy.loop_period_ms,
        "dry_run": args.dry_run,
        "verified": false,
        "started": false,
    });
    if let Some(w) = &with_result {
        summary["differs_from_result"] = serde_json::json!(w.differences);
    }
    if let Some(dir) = &out {
        summary["out"] = serde_json::json!(dir.display().to_string());
    }
    if args.dry_run {
        if args.json {
            println!("{summary}");
        } else {
            println!(
                "compiled {name} ({bytes} bytes, template {}); --dry-run: nothing uploaded",
                kind.name()
            );
            if let Some(dir) = &out {
                println!(
                    "kept {} and {}",
                    dir.join(&nxc_name).display(),
                    dir.join(format!("{stem}.rxe")).display()
                );
            }
        }
        return Ok(());
    }

    let conn = args.brick.open(&config)?;
    let mut brick = Brick::new(conn.transport);
    let bar = super::progress::bar(
        bytes as u64,
        "{msg} [{bar:30}] {bytes}/{total_bytes}",
        args.quiet || args.json,
    );
    let mut phase_shown = None;
    let result = deploy::install(
        &mut brick,
        &name,
        &compiled,
        config.deploy.flight_file(),
        &mut |phase, done, total| {
            if phase_shown != Some(phase) {
                phase_shown = Some(phase);
                bar.set_length(total as u64);
                bar.set_message(match phase {
                    Phase::Upload => format!("uploading {name}"),
                    Phase::Verify => format!("verifying {name}"),
                    Phase::Download => format!("downloading {name}"),
                });
            }
            bar.set_position(done as u64);
        },
        &mut || {
            // A new in-process brick would be another brick, with an empty flash.
            args.brick
                .open(&config)
                .ok()
                .filter(|c| c.virtual_brick.is_none())
                .map(|c| Brick::new(c.transport))
        },
    );
    bar.finish_and_clear();
    let installed = result.with_context(|| format!("deploying {name} to {}", brick.describe()))?;
    summary["verified"] = serde_json::json!(installed.verified);
    summary["free_flash_before_bytes"] = serde_json::json!(installed.free_flash_before_bytes);
    summary["brick"] = serde_json::json!(brick.describe());
    if args.run {
        brick
            .start_program(&name)
            .with_context(|| format!("starting {name}"))?;
        summary["started"] = serde_json::json!(true);
    }
    if args.json {
        println!("{summary}");
    } else {
        println!(
            "deployed {name} ({bytes} bytes, template {}) to {}: verified byte for byte{}",
            kind.name(),
            brick.describe(),
            if args.run { "; started" } else { "" }
        );
    }
    Ok(())
}

fn compile_error(e: deploy::BuildError, out: Option<&PathBuf>, nxc_name: &str) -> anyhow::Error {
    let e = match e {
        deploy::BuildError::Compile { error, .. } => error,
        other => return anyhow::Error::new(other),
    };
    if let NbcError::Compile { errors, .. } = &e {
        let mut text = String::from("nbc could not compile the generated program:");
        for d in errors {
            text.push_str(&format!("\n  {d}"));
        }
        match out {
            Some(dir) => text.push_str(&format!(
                "\nThe source is in {}.",
                dir.join(nxc_name).display()
            )),
            None => text.push_str("\nRun again with --out DIR to keep the source."),
        }
        return anyhow::anyhow!(text);
    }
    anyhow::Error::new(e)
}
