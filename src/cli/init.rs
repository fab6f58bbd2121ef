//! `nxtbal init [FILE] --model seed|nxtway`: a commented robot file from the embedded templates.

use anyhow::Context;
use clap::{Args, ValueEnum};
use nxtbal::config::ModelKind;
use std::io::Write;
use std::path::PathBuf;

/// The `--model` values.
#[derive(Debug, Clone, Copy, PartialEq, Eq, ValueEnum)]
pub enum ModelArg {
    /// The seed's pendulum on a moving base (data/simplebalance.toml)
    Seed,
    /// The NXTway-GS robot with DC motors (data/nxtway-gs.toml): the one that balances
    Nxtway,
}

/// Write a commented robot file to start from (never over an existing file)
#[derive(Debug, Args)]
pub struct InitArgs {
    /// The file to write
    #[arg(default_value = super::DEFAULT_CONFIG_FILE)]
    file: PathBuf,
    /// Which model the file describes
    #[arg(long, value_enum, default_value = "nxtway")]
    model: ModelArg,
}

/// The text `init` writes for `kind`: the template, with `[model]` said explicitly.
pub fn template_text(kind: ModelKind) -> String {
    match kind {
        ModelKind::Nxtway => kind.template().to_string(),
        // The seed's file leaves [model] out (it is the default); a new file says it.
        ModelKind::Seed => format!(
            "[model]\nkind = \"seed\"                # \"seed\": the seed's pendulum; \"nxtway\": \
             the NXTway-GS robot\n\n{}",
            kind.template()
        ),
    }
}

/// Creates `path` with the template of `kind`; fails if anything is there already.
pub fn create_from_template(path: &std::path::Path, kind: ModelKind) -> anyhow::Result<()> {
    let mut file = std::fs::OpenOptions::new()
        .write(true)
        .create_new(true)
        .open(path)
        .with_context(|| {
            if path.exists() {
                format!(
                    "{} already exists: nxtbal init never overwrites a file (edit it, or give \
                     another FILE)",
                    path.display()
                )
            } else {
                format!("creating {}", path.display())
            }
        })?;
    file.write_all(template_text(kind).as_bytes())
        .and_then(|()| file.sync_all())
        .with_context(|| format!("writing {}", path.display()))
}

/// Before an experiment with `--write-config F`: creates F from the template of `kind` when it
/// does not exist, and checks that F and its folder can be written (the update is atomic: a
/// temporary file beside F, then a rename), so that nothing moves before a write would fail.
pub fn prepare_write_config(path: Option<&std::path::Path>, kind: ModelKind) -> anyhow::Result<()> {
    let Some(path) = path else { return Ok(()) };
    if !path.exists() {
        create_from_template(path, kind)
            .with_context(|| format!("--write-config {}: cannot create it", path.display()))?;
        eprintln!(
            "created {} from the {} template; the measurement will be stored in it",
            path.display(),
            kind.name()
        );
    }
    nxtbal::config::edit::check_can_write_config(path).with_context(|| {
        format!(
            "--write-config {}: cannot write it (checked before the experiment, so nothing ran)",
            path.display()
        )
    })
}

/// Runs `nxtbal init`.
pub fn run(args: &InitArgs) -> anyhow::Result<()> {
    let kind = match args.model {
        ModelArg::Seed => ModelKind::Seed,
        ModelArg::Nxtway => ModelKind::Nxtway,
    };
    create_from_template(&args.file, kind)?;
    println!(
        "wrote {} (model.kind = \"{}\"); every subcommand uses ./{} when --config is not given",
        args.file.display(),
        kind.name(),
        super::DEFAULT_CONFIG_FILE
    );
    Ok(())
}
