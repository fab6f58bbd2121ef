//! `nxtbal brick`: find, inspect and manage a brick, and serve the virtual one over TCP.

use super::ConfigArgs;
use anyhow::{bail, Context};
use clap::{Args, Subcommand};
use indicatif::{ProgressBar, ProgressDrawTarget, ProgressStyle};
use nxtbal::nxt::brick::{printable, safe_local_name, Brick, NXT_FLASH_BYTES};
use nxtbal::nxt::protocol::{format_bt_address, BrickStatus};
use nxtbal::nxt::select::{self, BrickSpec, OpenError};
use nxtbal::nxt::usb;
use nxtbal::virtual_brick::server::{self, Event};
use nxtbal::virtual_brick::Firmware;
use std::io::Write;
use std::net::TcpListener;
use std::path::PathBuf;
use std::sync::atomic::AtomicBool;
use std::sync::{Arc, Mutex};
use std::time::Duration;

/// `--brick`, shared by every subcommand that talks to a brick.
#[derive(Debug, Args)]
pub struct BrickArgs {
    /// The brick: usb, usb:SERIAL, bt:PATH, tcp:HOST:PORT or sim (the virtual brick)
    #[arg(long, default_value = "usb", value_name = "BRICK")]
    pub brick: BrickSpec,
}

impl BrickArgs {
    /// Opens the brick, turning "no brick" into the diagnosis and what to do.
    pub fn open(&self, config: &nxtbal::io::config::Config) -> anyhow::Result<select::Connection> {
        select::open(&self.brick, config).map_err(|e| match e {
            OpenError::NoUsbBrick { diagnosis } => anyhow::anyhow!(
                "{}\n{}\nWithout hardware, use --brick sim (the virtual brick) or --brick tcp:HOST:PORT.",
                diagnosis.summary(),
                diagnosis.hint()
            ),
            other => anyhow::Error::new(other),
        })
    }
}

/// Find, inspect and manage a brick; serve the virtual brick
#[derive(Debug, Args)]
pub struct BrickCommand {
    #[command(subcommand)]
    command: BrickSub,
}

#[derive(Debug, Subcommand)]
enum BrickSub {
    /// List NXT bricks on USB (and say why none is usable)
    List {
        #[command(flatten)]
        config: ConfigArgs,
    },
    /// Show a brick's name, address, firmware, battery and free flash
    Info {
        #[command(flatten)]
        config: ConfigArgs,
        #[command(flatten)]
        brick: BrickArgs,
        /// Print one JSON object
        #[arg(long)]
        json: bool,
    },
    /// List the files on the brick with their sizes in bytes
    Ls {
        #[command(flatten)]
        config: ConfigArgs,
        #[command(flatten)]
        brick: BrickArgs,
        /// Which files: *.*, name.*, *.ext or a full name
        #[arg(default_value = "*.*")]
        pattern: String,
    },
    /// Upload a file to the brick
    Push {
        #[command(flatten)]
        config: ConfigArgs,
        #[command(flatten)]
        brick: BrickArgs,
        /// The local file
        file: PathBuf,
        /// Name on the brick [default: the file's name]
        #[arg(long = "as", value_name = "NAME")]
        name: Option<String>,
    },
    /// Download a file from the brick
    Pull {
        #[command(flatten)]
        config: ConfigArgs,
        #[command(flatten)]
        brick: BrickArgs,
        /// The name on the brick
        name: String,
        /// Folder to write into
        #[arg(long, default_value = ".", value_name = "DIR")]
        to: PathBuf,
    },
    /// Delete a file on the brick
    Rm {
        #[command(flatten)]
        config: ConfigArgs,
        #[command(flatten)]
        brick: BrickArgs,
        /// The name on the brick
        name: String,
    },
    /// Stop every motor (braked, then coasting) and the running program: the way out when a
    /// command could not stop them itself (kill -9, a crashed host, a dropped link)
    Stop {
        #[command(flatten)]
        config: ConfigArgs,
        #[command(flatten)]
        brick: BrickArgs,
    },
    /// Serve the virtual brick over TCP with nxt-python's nxt-server protocol
    Serve {
        #[command(flatten)]
        config: ConfigArgs,
        /// Serve the virtual brick (the only brick this command serves)
        #[arg(long)]
        sim: bool,
        /// Address to listen on (loopback by default)
        #[arg(long, default_value = "127.0.0.1:2727", value_name = "ADDR")]
        listen: String,
    },
}

/// Runs the subcommand.
pub fn run(cmd: &BrickCommand) -> anyhow::Result<()> {
    match &cmd.command {
        BrickSub::List { config } => {
            // The config is checked like every subcommand's, though listing needs nothing from it.
            config.load()?;
            list()
        }
        BrickSub::Info {
            config,
            brick,
            json,
        } => info(config, brick, *json),
        BrickSub::Ls {
            config,
            brick,
            pattern,
        } => {
            let mut b = connect(config, brick)?;
            let files = b
                .list_files(pattern)
                .with_context(|| format!("listing {pattern}"))?;
            // Names come from the brick: control characters are shown escaped, never sent raw.
            let names: Vec<String> = files.iter().map(|f| printable(&f.name)).collect();
            let width = names.iter().map(|n| n.chars().count()).max().unwrap_or(0);
            for (f, name) in files.iter().zip(&names) {
                println!("{name:<width$}  {}", f.size_bytes);
            }
            if files.is_empty() {
                eprintln!("no files match {}", printable(pattern));
            }
            Ok(())
        }
        BrickSub::Push {
            config,
            brick,
            file,
            name,
        } => {
            let bytes = nxtbal::io::read_input_file(file, NXT_FLASH_BYTES as u64)
                .with_context(|| format!("reading {}", file.display()))?;
            let name = match name {
                Some(n) => n.clone(),
                None => file
                    .file_name()
                    .and_then(|n| n.to_str())
                    .map(str::to_string)
                    .ok_or_else(|| {
                        anyhow::anyhow!(
                            "{} has no usable file name; give one with --as",
                            file.display()
                        )
                    })?,
            };
            let mut b = connect(config, brick)?;
            let bar = transfer_bar(bytes.len() as u64, &format!("uploading {name}"));
            let result = b.upload(&name, &bytes, &mut |done, _| bar.set_position(done as u64));
            bar.finish_and_clear();
            result.with_context(|| format!("uploading {} as {name}", file.display()))?;
            println!("uploaded {name} ({} bytes)", bytes.len());
            Ok(())
        }
        BrickSub::Pull {
            config,
            brick,
            name,
            to,
        } => {
            let local =
                safe_local_name(name).with_context(|| format!("the brick's name {name:?}"))?;
            let mut b = connect(config, brick)?;
            let bar = transfer_bar(0, &format!("downloading {name}"));
            let result = b.download(name, &mut |done, total| {
                bar.set_length(total as u64);
                bar.set_position(done as u64);
            });
            bar.finish_and_clear();
            let bytes = result.with_context(|| format!("downloading {name}"))?;
            let path = to.join(local);
            nxtbal::io::write_atomic(&path, &bytes)
                .with_context(|| format!("writing {}", path.display()))?;
            println!(
                "downloaded {name} to {} ({} bytes)",
                path.display(),
                bytes.len()
            );
            Ok(())
        }
        BrickSub::Rm {
            config,
            brick,
            name,
        } => {
            let mut b = connect(config, brick)?;
            b.delete(name).with_context(|| format!("deleting {name}"))?;
            println!("deleted {name}");
            Ok(())
        }
        BrickSub::Stop { config, brick } => stop(config, brick),
        BrickSub::Serve {
            config,
            sim,
            listen,
        } => serve(config, *sim, listen),
    }
}

/// How a command that moves motors tells the user the way out if it cannot stop them itself.
pub fn stop_hint(brick: &BrickArgs) -> String {
    format!(
        "Ctrl-C stops; if nxtbal is killed, `nxtbal brick stop --brick {}` stops the motors",
        brick.brick
    )
}

/// `brick stop`: the program first (it could drive the motors again), then every motor.
fn stop(config: &ConfigArgs, brick: &BrickArgs) -> anyhow::Result<()> {
    let config = config.load()?;
    let conn = brick.open(&config)?;
    let mut b = Brick::new(conn.transport);
    let program = match b.stop_program() {
        Ok(()) => "the running program was stopped",
        Err(e) if e.status() == Some(BrickStatus::NoActiveProgram) => "no program was running",
        Err(e) => return Err(anyhow::Error::new(e).context("stopping the running program")),
    };
    nxtbal::workflows::stop_motors(&mut b, &[0, 1, 2], Some(conn.clock.as_ref()))
        .context("stopping the motors")?;
    println!("motors A, B and C braked, then left to coast; {program}");
    Ok(())
}

fn connect(config: &ConfigArgs, brick: &BrickArgs) -> anyhow::Result<Brick> {
    let config = config.load()?;
    let conn = brick.open(&config)?;
    Ok(Brick::new(conn.transport))
}

fn transfer_bar(len: u64, what: &str) -> ProgressBar {
    let bar = ProgressBar::with_draw_target(Some(len), ProgressDrawTarget::stderr());
    bar.set_style(
        ProgressStyle::with_template("{msg} [{bar:30}] {bytes}/{total_bytes}")
            .expect("a valid template")
            .progress_chars("=> "),
    );
    bar.set_message(what.to_string());
    bar
}

fn list() -> anyhow::Result<()> {
    let listing = usb::list();
    if let Ok(found) = &listing {
        for f in found {
            println!(
                "usb {}  {:04x}:{:04x}  {:?}  serial {}  {}",
                f.device_path(),
                f.vid,
                f.pid,
                f.kind,
                f.serial.as_deref().unwrap_or("?"),
                match f.access {
                    usb::Access::Accessible => "accessible",
                    usb::Access::PermissionDenied => "PERMISSION DENIED",
                }
            );
        }
    }
    if let Some(d) = usb::diagnose_listing(&listing) {
        if !matches!(d, usb::Diagnosis::Ready { .. }) {
            println!("{}", d.summary());
            println!("{}", d.hint());
        }
    } else if let Err(e) = &listing {
        println!("cannot list USB devices: {e}");
    }
    println!("Other bricks: --brick bt:/dev/rfcomm0 (Bluetooth), --brick tcp:HOST:PORT (nxt-server), --brick sim (virtual)");
    Ok(())
}

fn info(config: &ConfigArgs, brick: &BrickArgs, json: bool) -> anyhow::Result<()> {
    let mut b = connect(config, brick)?;
    let link = b.describe();
    let dev = b.device_info().context("reading the device info")?;
    let fw = b
        .firmware_version()
        .context("reading the firmware version")?;
    let battery_mv = b
        .get_battery_level_mv()
        .context("reading the battery level")?;
    let address = format_bt_address(&dev.bluetooth_address);
    let firmware = format!("{}.{}", fw.firmware_major, fw.firmware_minor);
    let protocol = format!("{}.{}", fw.protocol_major, fw.protocol_minor);
    if json {
        let j = serde_json::json!({
            "name": dev.name,
            "bluetooth_address": address,
            "firmware_version": firmware,
            "protocol_version": protocol,
            "battery_mv": battery_mv,
            "free_flash_bytes": dev.free_flash_bytes,
            "signal_strength": dev.signal_strength,
            "link": link,
        });
        println!("{j}");
    } else {
        println!("name              {}", dev.name);
        println!("bluetooth address {address}");
        println!("firmware          {firmware} (protocol {protocol})");
        println!("battery           {battery_mv} mV");
        println!("free flash        {} bytes", dev.free_flash_bytes);
        println!("link              {link}");
    }
    Ok(())
}

fn serve(config: &ConfigArgs, sim: bool, listen: &str) -> anyhow::Result<()> {
    if !sim {
        bail!("brick serve only serves the virtual brick: add --sim (to share a real brick, use nxt-python's nxt-server)");
    }
    let config = config.load()?;
    let listener = TcpListener::bind(listen).with_context(|| format!("listening on {listen}"))?;
    let addr = listener.local_addr()?;
    let firmware = Arc::new(Mutex::new(Firmware::new(&config.virtual_brick)));
    println!("serving the virtual brick on {addr} (nxt-server protocol; Ctrl-C stops)");
    let _ = std::io::stdout().flush();
    let stop = Arc::new(AtomicBool::new(false));
    let options = server::ServeOptions {
        idle_timeout: Duration::from_secs_f64(config.virtual_brick.server.idle_timeout_s),
        ..server::ServeOptions::default()
    };
    server::serve_with(listener, firmware, stop, &options, |event| match event {
        Event::Connected(peer) => eprintln!("client {peer} connected"),
        Event::Ended(peer, end) => eprintln!("client {peer}: session ended ({end:?})"),
        Event::Refused(peer) => eprintln!(
            "client {peer} refused: all {} sessions are in use",
            options.max_sessions
        ),
    })?;
    Ok(())
}
