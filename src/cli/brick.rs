//! `nxtbal brick`: find, inspect and manage a brick, and serve the virtual one over TCP.

use super::ConfigArgs;
use anyhow::{bail, Context};
use clap::{Args, Subcommand};
use indicatif::ProgressBar;
use nxtbal::io::log::BoundedLog;
use nxtbal::nxt::brick::{printable, safe_local_name, Brick, NXT_FLASH_BYTES};
use nxtbal::nxt::protocol::{format_bt_address, BrickStatus};
use nxtbal::nxt::select::BrickSpec;
use nxtbal::nxt::trace::Traced;
use nxtbal::nxt::usb;
use nxtbal::virtual_brick::server::{self, Event};
use nxtbal::virtual_brick::Firmware;
use nxtbal::workflows::connect::{self, OpenError};
use std::io::Write;
use std::net::TcpListener;
use std::path::PathBuf;
use std::sync::atomic::AtomicBool;
use std::sync::{Arc, Mutex};
use std::time::Duration;

/// `--brick` and `--trace`, shared by every subcommand that talks to a brick.
#[derive(Debug, Args)]
pub struct BrickArgs {
    /// The brick: usb, usb:SERIAL, bt:AA:BB:CC:DD:EE:FF (RFCOMM, Linux), bt:PATH (serial port), tcp:HOST:PORT or sim (the virtual brick)
    /// [default: $NXTBAL_BRICK, else the config's brick.default, else usb]
    #[arg(long, value_name = "BRICK", env = "NXTBAL_BRICK", hide_env = true)]
    pub brick: Option<BrickSpec>,
    /// Log every telegram sent and received, timestamped, in hex and decoded, to FILE (- for
    /// stderr)
    #[arg(long, value_name = "FILE|-")]
    pub trace: Option<PathBuf>,
}

impl BrickArgs {
    /// The brick asked for: `--brick` (or `NXTBAL_BRICK`), else the config's `brick.default`,
    /// else USB.
    pub fn spec(&self, config: &nxtbal::config::Config) -> anyhow::Result<BrickSpec> {
        if let Some(spec) = &self.brick {
            return Ok(spec.clone());
        }
        let default = &config.brick.default;
        if default.is_empty() {
            return Ok(BrickSpec::Usb(None));
        }
        default
            .parse()
            .with_context(|| format!("config brick.default = {default:?}"))
    }

    /// Opens the brick, turning "no brick" into the diagnosis and what to do; with `--trace`,
    /// every telegram is logged.
    pub fn open(&self, config: &nxtbal::config::Config) -> anyhow::Result<connect::Connection> {
        let spec = self.spec(config)?;
        let mut conn = connect::open(&spec, config).map_err(|e| match e {
            OpenError::NoUsbBrick { diagnosis } => anyhow::anyhow!(
                "{}\n{}\nWithout hardware, use --brick sim (the virtual brick) or --brick tcp:HOST:PORT.",
                diagnosis.summary(),
                super::hints::usb(&diagnosis)
            ),
            other => anyhow::Error::new(other),
        })?;
        if let Some(path) = &self.trace {
            let out: Box<dyn Write + Send> = if path.as_os_str() == "-" {
                Box::new(std::io::stderr())
            } else {
                Box::new(
                    std::fs::File::create(path)
                        .with_context(|| format!("creating the --trace file {}", path.display()))?,
                )
            };
            conn.transport = Box::new(Traced::new(conn.transport, out));
        }
        Ok(conn)
    }

    /// Whether the brick is the in-process virtual one.
    pub fn is_sim(&self, config: &nxtbal::config::Config) -> bool {
        matches!(self.spec(config), Ok(BrickSpec::Sim))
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
        /// Print one JSON object
        #[arg(long)]
        json: bool,
    },
    /// Print the udev rule that lets users of the plugdev group open an NXT on USB (Linux)
    UdevRule,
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
        /// Print one JSON array of {name, size_bytes}
        #[arg(long)]
        json: bool,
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
        /// No progress bar
        #[arg(long, short)]
        quiet: bool,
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
        /// No progress bar
        #[arg(long, short)]
        quiet: bool,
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
    ///
    /// Its stdin works the touch sensor (virtual.touch_port) by hand, one word a line: `press`
    /// holds it down, `release` lets it go (its schedule, virtual.touch_presses, presses it as
    /// well). The log on stderr says what each line did.
    Serve {
        #[command(flatten)]
        config: ConfigArgs,
        /// Serve the virtual brick (the only brick this command serves)
        #[arg(long)]
        sim: bool,
        /// Address to listen on (loopback by default); port 0 takes a free one, printed on the first
        /// line
        #[arg(long, default_value = "127.0.0.1:2727", value_name = "ADDR")]
        listen: String,
        /// With virtual.world = "robot": stand the robot a tune result was made for (its config,
        /// and its template's gyro convention)
        #[arg(long, value_name = "FILE")]
        result: Option<std::path::PathBuf>,
    },
}

/// Runs the subcommand.
pub fn run(cmd: &BrickCommand) -> anyhow::Result<()> {
    match &cmd.command {
        BrickSub::List { config, json } => {
            // The config is checked like every subcommand's, though listing needs nothing from it.
            config.load()?;
            list(*json)
        }
        BrickSub::UdevRule => {
            print!("{UDEV_RULE}");
            Ok(())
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
            json,
        } => {
            let mut b = connect(config, brick)?;
            let files = b
                .list_files(pattern)
                .with_context(|| format!("listing {pattern}"))?;
            if *json {
                let list: Vec<_> = files
                    .iter()
                    .map(|f| serde_json::json!({"name": f.name, "size_bytes": f.size_bytes}))
                    .collect();
                println!("{}", serde_json::Value::Array(list));
                return Ok(());
            }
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
            quiet,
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
            let bar = transfer_bar(bytes.len() as u64, &format!("uploading {name}"), *quiet);
            let result = b.upload(&name, &bytes, &mut |done, _| bar.set_position(done as u64));
            bar.finish_and_clear();
            result.with_context(|| format!("uploading {} as {name}", file.display()))?;
            println!("uploaded {name} ({} bytes)", bytes.len());
            if brick.is_sim(&config.load()?) {
                eprintln!(
                    "note: --brick sim is a virtual brick inside this command: its flash, and {name}, \
                     are gone when it ends. To keep files between commands, run `nxtbal brick serve --sim` \
                     and use --brick tcp:127.0.0.1:2727."
                );
            }
            Ok(())
        }
        BrickSub::Pull {
            config,
            brick,
            name,
            to,
            quiet,
        } => {
            let local =
                safe_local_name(name).with_context(|| format!("the brick's name {name:?}"))?;
            let mut b = connect(config, brick)?;
            let bar = transfer_bar(0, &format!("downloading {name}"), *quiet);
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
            result,
        } => serve(config, *sim, listen, result.as_deref()),
    }
}

/// How a command that moves motors tells the user the way out if it cannot stop them itself.
pub fn stop_hint(brick: &BrickArgs) -> String {
    // With no --brick, `brick stop` finds the same default brick (NXTBAL_BRICK, brick.default).
    let flag = brick
        .brick
        .as_ref()
        .map_or(String::new(), |b| format!(" --brick {b}"));
    if matches!(brick.brick, Some(nxtbal::nxt::select::BrickSpec::Sim)) {
        // The in-process brick lives and dies with this command.
        return "Ctrl-C stops".to_string();
    }
    format!("Ctrl-C stops; if nxtbal is killed, `nxtbal brick stop{flag}` stops the motors")
}

/// The command that stops the motors on the brick `brick` names, with its `--brick` argument.
pub fn stop_command(brick: &BrickArgs) -> String {
    let flag = brick
        .brick
        .as_ref()
        .map_or(String::new(), |b| format!(" --brick {b}"));
    format!("nxtbal brick stop{flag}")
}

/// What to say about the motors after a command that moved them ended: stopped only when the
/// last stop on `b` read every port back at power 0.
pub fn motors_note(b: &Brick, brick: &BrickArgs) -> String {
    match b.last_motor_stop() {
        Some(Ok(())) => "The motors were stopped".to_string(),
        Some(Err(why)) => {
            let mut why = why.clone();
            if let Some(first) = why.get_mut(..1) {
                first.make_ascii_uppercase();
            }
            format!(
                "{why}; could not confirm the motors stopped: run `{}`",
                stop_command(brick)
            )
        }
        None => format!(
            "could not confirm the motors stopped: run `{}`",
            stop_command(brick)
        ),
    }
}

/// After a command that moved motors ended well: warns on stderr when the guard's stop could not
/// be confirmed (the link died as it ended), so the user knows to stop them.
pub fn warn_if_unconfirmed(b: &Brick, brick: &BrickArgs) {
    if let Some(Err(_)) = b.last_motor_stop() {
        eprintln!("warning: {}", motors_note(b, brick));
    }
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

fn transfer_bar(len: u64, what: &str, quiet: bool) -> ProgressBar {
    let bar = super::progress::bar(len, "{msg} [{bar:30}] {bytes}/{total_bytes}", quiet);
    bar.set_message(what.to_string());
    bar
}

/// The udev rule shipped in `data/udev`, built in for a `cargo install` that has no `data/`.
pub const UDEV_RULE: &str = include_str!("../../data/udev/70-nxtbal.rules");

fn list(json: bool) -> anyhow::Result<()> {
    let listing = usb::list();
    let problem = match usb::diagnose_listing(&listing) {
        Some(usb::Diagnosis::Ready { .. }) => None,
        Some(d) => Some((d.summary(), super::hints::usb(&d))),
        None => listing
            .as_ref()
            .err()
            .map(|e| (format!("cannot list USB devices: {e}"), String::new())),
    };
    let found = listing.as_deref().unwrap_or(&[]);
    if json {
        let bricks: Vec<_> = found
            .iter()
            .map(|f| {
                serde_json::json!({
                    "device": f.device_path(),
                    "vid": format!("{:04x}", f.vid),
                    "pid": format!("{:04x}", f.pid),
                    "kind": format!("{:?}", f.kind),
                    "serial": f.serial,
                    "accessible": f.access == usb::Access::Accessible,
                })
            })
            .collect();
        let j = serde_json::json!({
            "usb": bricks,
            "problem": problem.as_ref().map(|p| &p.0),
            "hint": problem.as_ref().map(|p| &p.1),
        });
        println!("{j}");
        return Ok(());
    }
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
    if let Some((summary, hint)) = &problem {
        println!("{summary}");
        if !hint.is_empty() {
            println!("{hint}");
        }
    }
    println!("Other bricks: --brick bt:AA:BB:CC:DD:EE:FF or bt:/dev/rfcomm0 (Bluetooth), --brick tcp:HOST:PORT (nxt-server), --brick sim (virtual)");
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
        println!("name              {}", printable(&dev.name));
        println!("bluetooth address {address}");
        println!("firmware          {firmware} (protocol {protocol})");
        println!("battery           {battery_mv} mV");
        println!("free flash        {} bytes", dev.free_flash_bytes);
        println!("link              {link}");
    }
    Ok(())
}

/// Says on stderr when a program starts on the served brick and how it ends (a fault with
/// the firmware's status), polling the brick every 100 ms.
fn watch_programs(firmware: Arc<Mutex<Firmware>>, log: BoundedLog) {
    std::thread::spawn(move || {
        let (mut running, mut ended, mut fell) = (None::<String>, None, None);
        loop {
            std::thread::sleep(Duration::from_millis(100));
            let (now, last, robot) = {
                let fw = firmware.lock().unwrap_or_else(|e| e.into_inner());
                (
                    fw.program().map(str::to_string),
                    fw.last_outcome().cloned(),
                    fw.robot_state(),
                )
            };
            if let Some(r) = robot
                && let (Some(at), Some(released)) = (r.fell_at_s, r.released_at_s)
                && fell != Some(at)
            {
                log.line(format!(
                            "the robot fell {:.2} s after the program let it go (|pitch| past run.fall_angle_deg)",
                            at - released
                        ));
                fell = Some(at);
            }
            if let Some(o) = &last
                && ended.as_ref() != Some(o)
            {
                let how = match &o.end {
                    nxtbal::virtual_brick::ProgramEnd::Finished => "ended".to_string(),
                    nxtbal::virtual_brick::ProgramEnd::Stopped => "was stopped".to_string(),
                    nxtbal::virtual_brick::ProgramEnd::Faulted(f) => {
                        format!("stopped with an error: {f}")
                    }
                    nxtbal::virtual_brick::ProgramEnd::NotLoaded(e) => {
                        format!("did not run (File error!): {e}")
                    }
                };
                log.line(format!(
                    "program {} {how} after {:.2} s",
                    o.name,
                    o.ended_at_s - o.started_at_s
                ));
                ended = last.clone();
            }
            if now != running {
                if let Some(name) = &now {
                    log.line(format!("program {name} started"));
                }
                running = now;
            }
        }
    });
}

/// What a line of `brick serve`'s stdin asks of the touch sensor: `Some(true)` to hold it down,
/// `Some(false)` to let it go, `None` for a line that is neither `press` nor `release`.
fn touch_command(line: &str) -> Option<bool> {
    match line.trim().to_ascii_lowercase().as_str() {
        "press" => Some(true),
        "release" => Some(false),
        _ => None,
    }
}

/// Works the served brick's touch sensor from stdin (`press`, `release`), saying in the log what
/// each line did; at the end of stdin (none, or closed) it stops reading and the server carries on.
fn read_touch_commands(firmware: Arc<Mutex<Firmware>>, log: BoundedLog) {
    std::thread::spawn(move || {
        for line in std::io::stdin().lines() {
            let Ok(line) = line else { break };
            if line.trim().is_empty() {
                continue;
            }
            let Some(held) = touch_command(&line) else {
                log.line(format!(
                    "stdin: \"{}\" is not a command: `press` holds the touch sensor down, `release` lets it go",
                    printable(line.trim())
                ));
                continue;
            };
            let port = firmware
                .lock()
                .unwrap_or_else(|e| e.into_inner())
                .set_touch_held(held);
            log.line(match port {
                Some(p) => format!(
                    "stdin: the touch sensor on port {} {}",
                    p + 1,
                    if held { "pressed" } else { "released" }
                ),
                None => format!(
                    "stdin: {:?}: the brick has no touch sensor (set virtual.touch_port, 1..=4)",
                    line.trim()
                ),
            });
        }
    });
}

/// Why `brick serve` cannot listen on `listen`, with the way out when the port is taken.
fn listen_error(listen: &str, e: std::io::Error) -> anyhow::Error {
    if e.kind() == std::io::ErrorKind::AddrInUse {
        let host = listen
            .rsplit_once(':')
            .map_or("127.0.0.1", |(host, _)| host);
        anyhow::anyhow!(
            "listening on {listen}: the port is in use (another `brick serve`, or an \
             nxt-server?). Give another with --listen {host}:PORT, or --listen {host}:0 for a \
             free one (the first line printed names it)"
        )
    } else {
        anyhow::Error::new(e).context(format!("listening on {listen}"))
    }
}

fn serve(
    config: &ConfigArgs,
    sim: bool,
    listen: &str,
    result: Option<&std::path::Path>,
) -> anyhow::Result<()> {
    if !sim {
        bail!("brick serve only serves the virtual brick: add --sim (to share a real brick, use nxt-python's nxt-server)");
    }
    let (config, template) = match result {
        Some(path) => {
            let w = config.load_with_result(path)?;
            (config.world(&w, false)?, w.result.template)
        }
        None => {
            let c = config.load()?;
            let t = c.deploy.template;
            (c, t)
        }
    };
    let listener = TcpListener::bind(listen).map_err(|e| listen_error(listen, e))?;
    let addr = listener.local_addr()?;
    let mut firmware = Firmware::from_config(&config);
    nxtbal::workflows::world::apply(&mut firmware, &config, template, None)?;
    let firmware = Arc::new(Mutex::new(firmware));
    println!(
        "serving the virtual brick on {addr} (nxt-server protocol; world: {}; Ctrl-C stops)",
        match config.virtual_brick.world {
            nxtbal::config::WorldKind::Bench => "bench, the robot held",
            nxtbal::config::WorldKind::Robot => "the robot on the floor",
        }
    );
    let _ = std::io::stdout().flush();
    let stop = Arc::new(AtomicBool::new(false));
    // From here on stderr is written by a bounded, non-blocking log: a reader that stops
    // reading (or goes away) costs log lines, counted, never the server.
    let log = BoundedLog::stderr();
    watch_programs(firmware.clone(), log.clone());
    read_touch_commands(firmware.clone(), log.clone());
    let options = server::ServeOptions {
        idle_timeout: Duration::from_secs_f64(config.virtual_brick.server.idle_timeout_s),
        handles_per_session: config.virtual_brick.server.handles_per_session,
        ..server::ServeOptions::default()
    };
    server::serve_with(listener, firmware, stop, &options, |event| match event {
        Event::Connected(peer) => log.line(format!("client {peer} connected")),
        Event::Ended(peer, end) => log.line(format!("client {peer}: session ended ({end:?})")),
        Event::MotorsStopped(peer, ports) => log.line(format!(
            "client {peer} left without ending its session: braked the motors it drove ({})",
            ports
                .iter()
                .map(|p| char::from(b'A' + p).to_string())
                .collect::<Vec<_>>()
                .join(", ")
        )),
        Event::Refused(peer) => log.line(format!(
            "client {peer} refused: all {} sessions are in use",
            options.max_sessions
        )),
    })?;
    Ok(())
}
