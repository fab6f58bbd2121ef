//! `nxtbal run`: the balancing controller in closed loop, on a simulated robot.

use super::plot::{Chart, Mark, Panel, Series};
use super::simulate::print_files;
use super::{out_dir, ConfigArgs};
use anyhow::{bail, Context};
use clap::Args;
use nxtbal::config::{Config, ModelKind, TemplateKind};
use nxtbal::control::robust::RobotConfig;
use nxtbal::model::Gains;
use nxtbal::nxt::select::BrickSpec;
use nxtbal::workflows::run::robot::{run_robot, RobotRunOptions};
use nxtbal::workflows::run::sim::{run_sim, RunReport, RunSample, RunSimOptions};
use std::path::PathBuf;

use super::{parse_gain_list, parse_seconds, GainList};
use nxtbal::control::program::ProgramGains;

/// Run the controller on a brick, or on a simulated robot (--sim), and record what happens.
#[derive(Debug, Args)]
pub struct RunArgs {
    #[command(flatten)]
    config: ConfigArgs,
    /// Run on the simulated robot (without it: on the brick given by --brick)
    #[arg(long)]
    sim: bool,
    #[command(flatten)]
    brick: super::brick::BrickArgs,
    /// On a brick: compute the control law on the host each period, over direct commands
    #[arg(long)]
    host_loop: bool,
    /// On a brick without --host-loop: the deployed program to start [default: deploy.program]
    #[arg(long, value_name = "NAME")]
    program: Option<String>,
    /// Gains from a tune result
    #[arg(long, value_name = "FILE", conflicts_with = "gains")]
    result: Option<PathBuf>,
    #[arg(long, value_parser = parse_gain_list, allow_hyphen_values = true,
          help = super::gains_help("default for servo: the LQR design of the robot's [robot.lqr]; for htway: deploy.htway_gains"))]
    gains: Option<GainList>,
    /// Simulated time, s
    #[arg(long, default_value_t = 20.0, value_parser = parse_seconds)]
    duration: f64,
    /// Push the robot at this time, s (size: run.push_rate_deg_s)
    #[arg(long, value_name = "T")]
    push: Option<f64>,
    /// Hold the body upright by hand, as the blog did, and watch the wheels
    #[arg(long)]
    hold: bool,
    /// No progress display
    #[arg(long, short)]
    quiet: bool,
    /// The deployed program [default: deploy.template]
    #[arg(long, value_parser = super::template_parser())]
    template: Option<TemplateKind>,
    /// Output folder [default: ./nxtbal-out/run-<timestamp>/]
    #[arg(long, value_name = "DIR")]
    out: Option<PathBuf>,
    /// Print one JSON object on stdout
    #[arg(long)]
    json: bool,
    /// Serve a live scope of the run in the browser on this loopback address and print its URL
    /// (without ADDR: 127.0.0.1:0, a free port). With --sim, the simulated run is replayed at
    /// real time (see --speed)
    #[arg(long, value_name = "ADDR", num_args = 0..=1, default_missing_value = "127.0.0.1:0",
          value_parser = super::live::parse_addr)]
    live: Option<std::net::SocketAddr>,
    /// With --live: start the browser on the page ($BROWSER, else the desktop's opener)
    #[arg(long, requires = "live")]
    open: bool,
    /// With --sim --live: replay the simulated run at N times real time [default: 1]
    #[arg(long, value_name = "N", requires = "live", value_parser = parse_speed)]
    speed: Option<f64>,
}

fn parse_speed(text: &str) -> Result<f64, String> {
    match text.parse::<f64>() {
        Ok(n) if n.is_finite() && n > 0.0 && n <= 1000.0 => Ok(n),
        _ => Err(format!(
            "--speed {text}: give a factor in (0, 1000] (1 is real time, 2 twice as fast)"
        )),
    }
}

/// What a run's live page is told at its end: the outcome in a few words and the report's lines.
#[derive(Debug, Default)]
struct LiveEnd {
    outcome: String,
    lines: Vec<String>,
}

impl LiveEnd {
    /// Prints a line of the report (unless `quiet`: --json) and keeps it for the page.
    fn say(&mut self, line: String, print: bool) {
        if print {
            println!("{line}");
        }
        self.lines.push(line);
    }
}

/// Starts the live scope of a run, prints its URL on stderr and, with --open, opens it.
fn start_live(
    args: &RunArgs,
    addr: std::net::SocketAddr,
    layout: super::live::Layout,
) -> anyhow::Result<super::live::Live> {
    let live = super::live::Live::start(
        addr,
        layout,
        Box::new(|| super::experiments::request_stop("the live page's Stop button")),
    )?;
    eprintln!(
        "live scope: {} (its Stop button stops the run as Ctrl-C does){}",
        live.url(),
        if args.sim {
            "; the replay starts when the page is opened"
        } else {
            ""
        }
    );
    if args.open {
        super::live::open_browser(live.url());
    }
    Ok(live)
}

/// Tells the live page how the run ended (the report, or the error that ended it).
fn finish_live(live: Option<&super::live::Live>, end: &LiveEnd, result: &anyhow::Result<()>) {
    let Some(live) = live else { return };
    if live.dropped() > 0 {
        eprintln!(
            "note: the live page dropped {} slow viewer stream(s) (each reconnects from the history)",
            live.dropped()
        );
    }
    match result {
        Ok(()) => live.finish(&end.outcome, &end.lines),
        Err(e) => {
            let mut lines = end.lines.clone();
            lines.push(format!("error: {e}"));
            let outcome = if end.outcome.is_empty() {
                e.to_string()
            } else {
                end.outcome.clone()
            };
            live.finish(&outcome, &lines)
        }
    }
}

/// Runs the subcommand.
pub fn run(args: &RunArgs) -> anyhow::Result<()> {
    if !args.sim {
        return run_brick(args);
    }
    let mut watch = Watch::default();
    let result = run_sim_watched(args, &mut watch);
    finish_live(watch.live.as_ref(), &watch.end, &result);
    result
}

/// A simulated run's live page, if it has one, and what it is told at the end.
#[derive(Default)]
struct Watch {
    live: Option<super::live::Live>,
    end: LiveEnd,
    /// The replay was stopped (the page's Stop button, or Ctrl-C) before the run's end.
    stopped_at_s: Option<f64>,
}

fn run_sim_watched(args: &RunArgs, watch: &mut Watch) -> anyhow::Result<()> {
    if !(args.duration.is_finite() && args.duration > 0.0 && args.duration <= 3600.0) {
        usage_bail!("--duration {} must be in (0, 3600] s", args.duration);
    }
    if args.push.is_some_and(|t| !(t.is_finite() && t >= 0.0)) {
        usage_bail!(
            "--push {} must be a time in seconds >= 0",
            args.push.unwrap_or_default()
        );
    }
    let with_result = match &args.result {
        Some(path) => Some(args.config.load_with_result(path)?),
        None => None,
    };
    let loaded = match &with_result {
        Some(w) => w.config.clone(),
        None => args.config.load()?,
    };
    let chosen = super::chosen_gains(
        args.template,
        args.result.as_deref().zip(with_result.as_ref()),
        args.gains.as_ref(),
        &loaded,
    )?;
    if loaded.kind() == ModelKind::Nxtway {
        return run_on_robot(args, watch, loaded, chosen);
    }
    if chosen.template != TemplateKind::Seed {
        bail!(
            "--template servo and htway run on the NXTway-GS robot: give a robot file \
             (--config data/simplebalance-full.toml, or `nxtbal init --model nxtway`)"
        );
    }
    let config = loaded;
    let gains = seed_gains(chosen.gains)?;
    let origin = gains_origin(args, &chosen.source);
    let options = RunSimOptions {
        gains,
        duration_s: args.duration,
        settings: config.run.clone(),
        push_at_s: args.push,
        held: args.hold,
    };
    let (dir, samples, report) = record(args, watch, "run --sim, the seed's program", |sink| {
        run_sim(&config, &options, sink)
    })?;
    let loop_note = format!(
        "deploy.loop_period_ms {}, overhead {} ms, EMA weight {}",
        config.deploy.loop_period_ms, config.run.overhead_ms, config.deploy.gyro_ema_weight
    );
    show(
        args,
        watch,
        &dir,
        &samples,
        &report,
        &format!("K = [{}, {}]", gains.k1, gains.k2),
        &origin,
        &loop_note,
    )
}

/// Where a run's gains come from, in the report's words.
fn gains_origin(args: &RunArgs, source: &nxtbal::nxc::generate::GainSource) -> String {
    use nxtbal::nxc::generate::GainSource;
    match source {
        GainSource::ResultFile {
            path, config_hash, ..
        } => format!("{path} ({})", &config_hash[..config_hash.len().min(12)]),
        GainSource::CommandLine => "--gains".to_string(),
        GainSource::Config => "deploy.htway_gains".to_string(),
        GainSource::RobotDesign | GainSource::ServoDesign => {
            format!("the LQR design of {}", args.config.origin())
        }
    }
}

/// The seed's program's gains (K1, K2 and a tune's KI) of gains parsed for the seed template.
fn seed_gains(gains: ProgramGains) -> anyhow::Result<Gains> {
    match gains {
        ProgramGains::Seed(g) => Ok(g),
        other => bail!(
            "the seed's program takes {}; these are gains for the {} template",
            super::gains_usage(TemplateKind::Seed),
            other.kind().name()
        ),
    }
}

/// The longest run on a brick, s (a day).
const MAX_BRICK_RUN_S: f64 = 86_400.0;

/// On a brick: the deployed program, or the host loop (with --live, watched in the browser).
fn run_brick(args: &RunArgs) -> anyhow::Result<()> {
    if args.speed.is_some() {
        usage_bail!("--speed is for --sim --live (a brick runs at its own pace)");
    }
    let mut live = None;
    let mut end = LiveEnd::default();
    let result = run_brick_watched(args, &mut live, &mut end);
    finish_live(live.as_ref(), &end, &result);
    result
}

/// The live page's panels for a run on a brick: the telemetry, each motor on its own trace.
fn brick_layout(config: &Config, what: &str, link: &str) -> super::live::Layout {
    use super::live::PanelSpec;
    let (l, r) = (
        &config.deploy.left_motor_port,
        &config.deploy.right_motor_port,
    );
    super::live::Layout {
        title: format!("{what} on {link}"),
        panels: vec![
            PanelSpec {
                label: "raw gyro (counts)".into(),
                traces: vec!["gyro".into()],
            },
            PanelSpec {
                label: "power (%)".into(),
                traces: vec![format!("power {l}"), format!("power {r}")],
            },
            PanelSpec {
                label: "wheel rotation (deg)".into(),
                traces: vec![format!("rotation {l}"), format!("rotation {r}")],
            },
        ],
    }
}

fn run_brick_watched(
    args: &RunArgs,
    live: &mut Option<super::live::Live>,
    end: &mut LiveEnd,
) -> anyhow::Result<()> {
    use nxtbal::workflows::run::brick::{self as on_brick, BrickRunOptions, BrickRunPlan, Mode};
    if !(args.duration.is_finite() && args.duration > 0.0 && args.duration <= MAX_BRICK_RUN_S) {
        usage_bail!(
            "--duration {} must be in (0, {MAX_BRICK_RUN_S}] s on a brick",
            args.duration
        );
    }
    // A result gives the program's settings (its name, ports, period) as it was tuned for.
    let with_result = match &args.result {
        Some(path) => Some(args.config.load_with_result(path)?),
        None => None,
    };
    let config = match &with_result {
        Some(w) => w.config.clone(),
        None => args.config.load()?,
    };
    let result = args.result.as_deref().zip(with_result.as_ref());
    // The program R builds (--brick sim) or was built from: its template and gains, or a clear no.
    let chosen = match result {
        Some(_) if !args.host_loop => {
            Some(super::chosen_gains(args.template, result, None, &config)?)
        }
        _ => None,
    };
    let mode = if args.host_loop {
        Mode::HostLoop(host_loop_gains(args)?)
    } else {
        if let (Some(t), None) = (args.template, result) {
            usage_bail!(
                "--template {}: the program on the brick runs the template it was built with; \
                 give --result R (the in-process --brick sim deploys R's program first), or \
                 deploy it with nxtbal deploy --template {} first",
                t.name(),
                t.name()
            );
        }
        Mode::Program(
            args.program
                .clone()
                .unwrap_or_else(|| config.deploy.program.clone()),
        )
    };
    if !args.host_loop && args.gains.is_some() {
        eprintln!(
            "note: --gains is ignored: the deployed program runs with the gains it was built with \
             (add --host-loop to compute the law on the host with these gains, or deploy them)"
        );
    }
    let options = BrickRunOptions::from_config(&config, mode.clone(), args.duration)
        .map_err(anyhow::Error::msg)?;
    // The in-process virtual brick is its own truth: the [virtual] of the config in force (see
    // ConfigArgs::world), not R's belief.
    let spec = args.brick.spec(&config)?;
    let truth = match (&with_result, &spec) {
        (Some(w), BrickSpec::Sim) => args.config.world(w, args.json)?,
        _ => config.clone(),
    };
    let conn = args.brick.open(&truth)?;
    let mut brick = nxtbal::nxt::brick::Brick::new(conn.transport);
    let in_process = conn.virtual_brick.clone();
    match (&mode, in_process.as_deref(), &chosen) {
        (Mode::Program(name), Some(fw), Some(chosen)) => {
            // The in-process brick starts empty: deploy R's program to it first, and stand it in
            // the robot of the config in force (with --push, pushed).
            let mut config = config.clone();
            config.deploy.program = name.clone();
            let push = args.push.map(|t| (t, config.run.push_rate_deg_s));
            on_brick::stage_in_process(fw, &mut brick, &truth, &config, chosen, push)?;
            if !args.json {
                eprintln!(
                    "deployed {name} ({} template, from {}) to the in-process virtual brick; world: {}",
                    chosen.template.name(),
                    args.result.as_deref().unwrap_or(std::path::Path::new("")).display(),
                    match truth.virtual_brick.world {
                        nxtbal::config::WorldKind::Bench =>
                            "bench (the robot is held: --set virtual.world='\"robot\"' stands it on the floor)",
                        nxtbal::config::WorldKind::Robot => "the robot on the floor",
                    }
                );
            }
        }
        _ if args.push.is_some() => usage_bail!(
            "--push on a brick: only the in-process virtual brick (--brick sim --result R) can push its robot"
        ),
        _ => {}
    }
    if let Some(t) = args.push {
        if truth.virtual_brick.world != nxtbal::config::WorldKind::Robot {
            usage_bail!(
                "--push {t}: the robot is held on the bench; stand it on the floor with --set \
                 'virtual.world=\"robot\"'"
            );
        }
        if t >= args.duration {
            eprintln!(
                "note: --push {t} s comes after the run's end (--duration {} s): no push",
                args.duration
            );
        }
    }
    if let Mode::Program(name) = &mode {
        check_program_present(args, &mut brick, name, matches!(spec, BrickSpec::Sim))?;
    }
    let what = match &mode {
        Mode::HostLoop(_) => "host loop".to_string(),
        Mode::Program(p) => format!("program {p}"),
    };
    if let Some(addr) = args.live {
        *live = Some(start_live(
            args,
            addr,
            brick_layout(&config, &what, &brick.describe()),
        )?);
    }
    let dir = out_dir(&args.out, "run")?;
    let csv_path = dir.join("run.csv");
    let mut writer = super::experiments::CsvSink::create(csv_path.clone())?;
    let plan = BrickRunPlan {
        options,
        flight_csv: (args.result.is_some() && config.deploy.flight_recorder)
            .then(|| dir.join("flight.csv")),
        counts_per_deg_s: nxtbal::model::gyro::GyroParams::for_run(&config)
            .0
            .counts_per_deg_s,
        fall_time_ms: config.deploy.fall_time_ms,
    };
    let scope = live.as_ref();
    if !args.json {
        eprintln!(
            "running on {}; {}",
            brick.describe(),
            super::brick::stop_hint(&args.brick)
        );
    }
    let status = indicatif::ProgressBar::new_spinner();
    if args.quiet || args.json {
        status.set_draw_target(indicatif::ProgressDrawTarget::hidden());
    }
    let ran = on_brick::run(
        &plan,
        &mut brick,
        conn.clock.as_ref(),
        in_process.as_deref(),
        super::experiments::stop_flag(),
        &mut |s| {
            status.set_message(format!(
                "t {:6.2} s  power {:4}  gyro {:4}  A {:6} C {:6}  battery {} mV  {}{}",
                s.t_s,
                s.power,
                s.gyro_raw,
                s.rotation_a_deg,
                s.rotation_b_deg,
                s.battery_mv,
                s.program_state,
                match (s.phase, s.calibration_attempts) {
                    (Some(p), Some(n)) => format!("  {} ({n})", p.name()),
                    _ => String::new(),
                }
            ));
            status.tick();
            if let Some(scope) = scope {
                scope.sample(
                    s.t_s,
                    &[
                        f64::from(s.gyro_raw),
                        f64::from(s.power),
                        f64::from(s.power_b),
                        f64::from(s.rotation_a_deg),
                        f64::from(s.rotation_b_deg),
                    ],
                    s.phase.map(|p| p.name()),
                );
            }
            writer.push(s)
        },
    );
    status.finish_and_clear();
    let ran = ran.map_err(|e| {
        let motors = super::brick::motors_note(&brick, &args.brick);
        super::experiments::capture_failed(e, &csv_path, &motors)
    })?;
    super::brick::warn_if_unconfirmed(&brick, &args.brick);
    if plan.flight_csv.is_some() {
        tell_no_flight(&ran.flight, args.json);
    }
    let flight = ran.flight.as_ref().ok();
    if ran.gyro_unconnected && !args.json {
        eprintln!(
            "warning: the gyro port (deploy.gyro_port = {}) read 1023 in every record: nothing is \
             connected there, so the program balanced on no signal",
            config.deploy.gyro_port
        );
    }
    if let Some(f) = &ran.fault {
        eprintln!("the program stopped with an error on the virtual brick: {f}");
    }
    let (report, balance, bench, verdict) = (&ran.report, &ran.balance, ran.bench, &ran.verdict);
    end.outcome = verdict.clone();
    let program = matches!(mode, Mode::Program(_));
    let up = match balance.fell_at_s {
        Some(t) => format!("fell at {t:.2} s"),
        None if balance.stayed_up => "stayed up".to_string(),
        None => "never drove the wheels".to_string(),
    };
    let outcome = if program && !bench {
        format!(
            "{up}, rms pitch {:.2} deg ({})",
            balance.rms_pitch_deg, balance.source
        )
    } else {
        verdict
            .split([':', ';'])
            .next()
            .unwrap_or(verdict)
            .to_string()
    };
    let [svg, png] = brick_chart(
        &ran.samples,
        flight.map(|f| f.pitch.as_slice()),
        &format!("run of {what} on {}: {outcome}", brick.describe()),
    )
    .write(&dir, "run")?;
    // A full record stops before the run does: say so, or a short flight.csv looks like the run.
    let capacity = nxtbal::nxc::flight::capacity_loops(config.deploy.flight_recorder_bytes);
    let full = flight.is_some_and(|f| f.summary.loops >= capacity);
    let next = flight
        .filter(|_| config.kind() == ModelKind::Nxtway && !bench)
        .map(|f| super::identify::next_command(&f.path, &args.config));
    if args.json {
        let mut j = serde_json::to_value(report)?;
        j["out_dir"] = serde_json::json!(dir);
        j["verdict"] = serde_json::json!(verdict);
        // The period the program (or the host loop) runs at: as deployed, or as achieved
        // where the brick can tell.
        j["loop_period_ms"] = match balance.achieved_loop_period_ms {
            Some(p) => serde_json::json!(p),
            None => serde_json::json!(config.deploy.loop_period_ms),
        };
        j["deployed_loop_period_ms"] = serde_json::json!(config.deploy.loop_period_ms);
        j["stayed_up"] = serde_json::json!(balance.stayed_up);
        j["fell_at_s"] = serde_json::json!(balance.fell_at_s);
        j["rms_pitch_deg"] = serde_json::json!(balance.rms_pitch_deg);
        j["max_power"] = serde_json::json!(balance.max_power);
        j["report_source"] = serde_json::json!(if bench {
            "telemetry (bench: the robot is held)"
        } else {
            balance.source
        });
        j["fault"] = serde_json::json!(ran.fault);
        if let Some(f) = flight {
            j["flight"] = serde_json::to_value(&f.summary)?;
            j["flight_full"] = serde_json::json!(full);
            j["saturated_share"] = serde_json::json!(f.summary.saturated_share);
        }
        j["flight_csv"] = serde_json::json!(flight.map(|f| f.path.clone()));
        // What learns the robot from this run (docs/flight-recorder.md, README's one round).
        j["next_command"] = serde_json::json!(next);
        // The in-process virtual brick's truth beside the program's belief.
        if let Some(w) = &ran.world {
            j["true_rms_pitch_deg"] = serde_json::json!(w.rms_pitch_deg);
            j["true_loop_period_ms"] = serde_json::json!(w.loop_period_ms);
        }
        println!("{j}");
        end.lines.push(format!("verdict       {verdict}"));
        return never_balanced(report, &ran.samples);
    }
    end.say(
        format!("{what} on {}: {} records", brick.describe(), report.samples),
        true,
    );
    end.say(
        format!(
            "{}{:.2} ms mean (asked {:.1}, tolerance ±{:.1}: {}), jitter {:.2} ms, longest {:.2} ms",
            if program { "telemetry     " } else { "period        " },
            report.period_ms_mean,
            report.period_ms,
            report.period_tolerance_ms,
            if report.within_tolerance { "held" } else { "NOT held" },
            report.period_ms_jitter,
            report.period_ms_max
        ),
        true,
    );
    end.say(format!("verdict       {verdict}"), true);
    if program && bench {
        end.say(
            "balance       none: the robot is held on the bench (--set 'virtual.world=\"robot\"' \
             stands it on the floor)"
                .to_string(),
            true,
        );
    } else if program {
        end.say(
            format!(
                "balance       {up} ({}): rms pitch {:.2} deg, max power {} %{}",
                balance.source,
                balance.rms_pitch_deg,
                balance.max_power,
                balance.achieved_loop_period_ms.map_or(
                    format!(
                        ", loop period {} ms as deployed (this link cannot tell the achieved one)",
                        config.deploy.loop_period_ms
                    ),
                    |p| format!(
                        ", loop period {p:.2} ms (deployed {} ms)",
                        config.deploy.loop_period_ms
                    )
                ) + &args.push.map_or(String::new(), |t| format!(
                    ", pushed at {t} s ({} deg/s)",
                    config.run.push_rate_deg_s
                ))
            ),
            true,
        );
    }
    if let (Some(p), Some(n)) = (report.phase, report.calibration_attempts) {
        end.say(
            format!(
                "phase         {} at the end; {n} calibration attempt{} (at most {})",
                p.name(),
                if n == 1 { "" } else { "s" },
                nxtbal::control::deployed::CALIBRATION_MAX_ATTEMPTS
            ),
            true,
        );
    }
    match flight {
        Some(f) => {
            let s = &f.summary;
            end.say(format!(
                "flight        {} loops, period {:.2} ms (longest {:.2}), {:.0} % at full power, {} at the end",
                s.loops,
                s.loop_period_ms,
                s.loop_period_max_ms,
                100.0 * s.saturated_share,
                s.phase.name()
            ), true);
            if full {
                end.say(
                    format!(
                        "note: the flight record is full: {} loops, the first {:.1} s of the run \
                         (deploy.flight_recorder_bytes = {}); the rest is not in flight.csv. To \
                         record longer, raise deploy.flight_recorder_bytes and deploy again",
                        s.loops,
                        s.loops as f64 * s.loop_period_ms / 1000.0,
                        config.deploy.flight_recorder_bytes
                    ),
                    true,
                );
            }
            print_files(&[csv_path, f.path.clone(), png, svg]);
        }
        None => print_files(&[csv_path, png, svg]),
    }
    if let Some(next) = next {
        end.say(
            format!("next: learn the robot from this run, then tune again:\n  {next}"),
            true,
        );
    }
    never_balanced(report, &ran.samples)
}

/// The host loop's gains: the seed's law, from --gains (a --template other than the seed's is
/// refused: that program is deployed, not computed on the host).
fn host_loop_gains(args: &RunArgs) -> anyhow::Result<Gains> {
    if let Some(t) = args.template.filter(|t| *t != TemplateKind::Seed) {
        usage_bail!(
            "--template {}: --host-loop computes the seed's law on the host; deploy the {} \
             program (nxtbal deploy --template {}) and run it without --host-loop",
            t.name(),
            t.name(),
            t.name()
        );
    }
    let g = args.gains.clone().ok_or_else(|| {
        super::usage_error(format!(
            "--host-loop needs the gains: {}",
            super::gains_usage(TemplateKind::Seed)
        ))
    })?;
    seed_gains(g.program(TemplateKind::Seed)?)
}

/// Starting a missing program fails with an opaque status; says what is wrong instead.
fn check_program_present(
    args: &RunArgs,
    brick: &mut nxtbal::nxt::brick::Brick,
    name: &str,
    in_process: bool,
) -> anyhow::Result<()> {
    let present = brick
        .list_files(name)
        .with_context(|| format!("looking for {name} on {}", brick.describe()))?;
    if present.iter().any(|f| f.name.eq_ignore_ascii_case(name)) {
        return Ok(());
    }
    let result = args
        .result
        .as_ref()
        .map_or("result.toml".into(), |p| p.display().to_string());
    if in_process {
        bail!(
            "program {name} is not on the brick: the in-process virtual brick (--brick \
             sim) starts empty. Give --result {result} to deploy its program first, or \
             serve the brick (nxtbal brick serve --sim), deploy, and run on --brick \
             tcp:127.0.0.1:2727"
        );
    }
    bail!("program {name} is not on the brick (deploy it first: nxtbal deploy --result {result})")
}

/// Says why a run that should have a flight record has none (its figures then come from the
/// telemetry).
fn tell_no_flight(
    flight: &Result<nxtbal::workflows::run::brick::Flight, nxtbal::workflows::run::brick::NoFlight>,
    quiet: bool,
) {
    use nxtbal::workflows::run::brick::NoFlight;
    match flight {
        Ok(_) => {}
        Err(e @ NoFlight::Absent) if !quiet => eprintln!(
            "note: {e}: the figures come from the telemetry (was the program deployed with \
             deploy.flight_recorder = false, or by an older nxtbal?)"
        ),
        Err(NoFlight::Absent) => {}
        Err(e) => eprintln!("warning: {e}; the figures come from the telemetry"),
    }
}

/// The exit status of a run whose program never left its calibration.
pub const EXIT_NEVER_BALANCED: i32 = 3;

/// A run whose program never balanced (it still calibrated at the end) is an error with its
/// own exit status, [`EXIT_NEVER_BALANCED`].
fn never_balanced(
    report: &nxtbal::workflows::run::brick::BrickRunReport,
    samples: &[nxtbal::workflows::run::brick::BrickSample],
) -> anyhow::Result<()> {
    if !report.never_balanced() {
        return Ok(());
    }
    let end = samples.last().map_or(0.0, |s| s.t_s);
    Err(anyhow::Error::new(super::Exit {
        code: EXIT_NEVER_BALANCED,
        message: format!(
            "the program never balanced: {} at {end:.1} s (attempt {}). Its gyro calibration \
             retries while {} readings span more than {} count, at most {} times (then it \
             carries on): hold the robot still, or give the run a longer --duration",
            if report.program_ended {
                "it ended while calibrating"
            } else {
                "still calibrating"
            },
            report.calibration_attempts.unwrap_or(0),
            nxtbal::control::deployed::CALIBRATION_SAMPLES,
            nxtbal::control::deployed::CALIBRATION_MAX_RANGE_COUNTS,
            nxtbal::control::deployed::CALIBRATION_MAX_ATTEMPTS
        ),
    }))
}

/// `run.png` for a run on a brick: the raw gyro with the program's phases, the program's pitch
/// (from its flight record, where it keeps one), the power of each motor and the wheels.
fn brick_chart(
    samples: &[nxtbal::workflows::run::brick::BrickSample],
    flight_pitch: Option<&[(f64, f64, nxtbal::control::deployed::Phase)]>,
    title: &str,
) -> Chart {
    use nxtbal::workflows::run::brick::BrickSample;
    let col = |f: fn(&BrickSample) -> f64| -> Vec<(f64, f64)> {
        samples.iter().map(|s| (s.t_s, f(s))).collect()
    };
    // The phases as the telemetry saw them change (the program reports each change).
    let mut marks: Vec<Mark> = Vec::new();
    let mut last = None;
    for s in samples {
        if s.phase.is_some() && s.phase != last {
            if let Some(p) = s.phase {
                marks.push(Mark {
                    x: s.t_s,
                    label: p.name().into(),
                });
            }
            last = s.phase;
        }
    }
    if let Some(i) = samples.iter().position(|s| s.program_state == "stopped") {
        marks.push(Mark {
            x: samples[i].t_s,
            label: "program ended".into(),
        });
    }
    // A brick reads 0 until its sensor is valid (a run's first sample): those leading readings
    // stay off the panel, which they would stretch down to 0, flattening the signal at its top.
    // All 0 is a reading in itself (nothing valid ever came) and is drawn.
    let invalid = match samples.iter().take_while(|s| s.gyro_raw == 0).count() {
        n if n == samples.len() => 0,
        n => n,
    };
    let gyro_name = match invalid {
        0 => "gyro".to_string(),
        1 => "gyro (its first reading, 0 before the sensor was valid, left out)".to_string(),
        n => format!("gyro (its first {n} readings, 0 before the sensor was valid, left out)"),
    };
    let gyro = samples.iter().enumerate().map(|(k, s)| {
        let raw = if k < invalid {
            f64::NAN
        } else {
            f64::from(s.gyro_raw)
        };
        (s.t_s, raw)
    });
    let mut panels = vec![Panel {
        y_label: "raw gyro (counts)".into(),
        series: vec![Series {
            name: gyro_name,
            points: gyro.collect(),
        }],
        marks: marks.clone(),
        ..Default::default()
    }];
    if let Some(pitch) = flight_pitch.filter(|p| !p.is_empty()) {
        // The record's clock starts at its first loop; it is put on the telemetry's by the first
        // loop in balance, which the telemetry saw within one of its periods.
        let balancing = nxtbal::control::deployed::Phase::Balancing;
        let shift = match (
            pitch.iter().find(|p| p.2 == balancing),
            samples.iter().find(|s| s.phase == Some(balancing)),
        ) {
            (Some(f), Some(s)) => s.t_s - f.0,
            _ => 0.0,
        };
        panels.push(Panel {
            y_label: "program's pitch (deg)".into(),
            series: vec![Series {
                name: "pitch (flight record)".into(),
                points: pitch.iter().map(|p| (p.0 + shift, p.1)).collect(),
            }],
            marks,
            ..Default::default()
        });
    }
    panels.push(Panel {
        y_label: "power (%)".into(),
        series: vec![
            Series {
                name: "first motor".into(),
                points: col(|s| f64::from(s.power)),
            },
            Series {
                name: "second motor".into(),
                points: col(|s| f64::from(s.power_b)),
            },
        ],
        ..Default::default()
    });
    panels.push(Panel {
        y_label: "wheel rotation (deg)".into(),
        series: vec![
            Series {
                name: "first motor".into(),
                points: col(|s| f64::from(s.rotation_a_deg)),
            },
            Series {
                name: "second motor".into(),
                points: col(|s| f64::from(s.rotation_b_deg)),
            },
        ],
        ..Default::default()
    });
    Chart {
        title: title.to_string(),
        x_label: "time (s)".into(),
        log_x: false,
        panels,
    }
}

/// The realistic robot: the servo law or the seed's program on an NXTway-GS model, with the
/// loop period and overhead the config says (`deploy.loop_period_ms`, `run.overhead_ms`).
fn run_on_robot(
    args: &RunArgs,
    watch: &mut Watch,
    config: Config,
    chosen: nxtbal::workflows::gains::ChosenGains,
) -> anyhow::Result<()> {
    let robot = RobotConfig::from_config(&config)?;
    let template = chosen.template;
    if args.result.is_some() && template != TemplateKind::Servo {
        bail!("on a robot file, --result is for --template servo (a result of `nxtbal tune --config data/nxtway-gs.toml`)");
    }
    let program = chosen.gains;
    let label = match &program {
        ProgramGains::Servo(v) => format!(
            "K = [{:.4}, {:.4}, {:.4}, {:.4}], ki = {:.4}",
            v[0], v[1], v[2], v[3], v[4]
        ),
        ProgramGains::Htway(k) => format!("HTWay gains {k:?}"),
        ProgramGains::Seed(g) => format!("seed program, K = [{}, {}]", g.k1, g.k2),
    };
    let origin = gains_origin(args, &chosen.source);
    if args.hold {
        bail!("--hold is for the seed's pendulum (a seed config); this is a robot file");
    }
    let options = RobotRunOptions {
        program,
        duration_s: args.duration,
        push_at_s: args.push,
    };
    let title = format!(
        "run --sim, the {} program on the NXTway-GS robot",
        template.name()
    );
    let (dir, samples, report) = record(args, watch, &title, |sink| {
        run_robot(&robot.params, &config, &options, sink)
    })?;
    let loop_note = format!(
        "deploy.loop_period_ms {}, overhead {} ms, EMA weight {}, robot {}",
        config.deploy.loop_period_ms,
        config.run.overhead_ms,
        config.deploy.gyro_ema_weight,
        args.config.origin()
    );
    show(
        args, watch, &dir, &samples, &report, &label, &origin, &loop_note,
    )
}

/// The live page's panels for a simulated run.
fn sim_layout(title: &str) -> super::live::Layout {
    use super::live::PanelSpec;
    super::live::Layout {
        title: title.to_string(),
        panels: vec![
            PanelSpec {
                label: "pitch (deg)".into(),
                traces: vec!["true pitch".into(), "estimated pitch".into()],
            },
            PanelSpec {
                label: "raw gyro (counts)".into(),
                traces: vec!["gyro".into()],
            },
            PanelSpec {
                label: "power (%)".into(),
                traces: vec!["power".into()],
            },
            PanelSpec {
                label: "wheel speed (deg/s)".into(),
                traces: vec!["wheels".into()],
            },
        ],
    }
}

/// How long `run --sim --live` waits for the page to be opened before it replays, s.
const REPLAY_WAIT_S: u64 = 120;

/// Runs a simulation, writing `run.csv` as the loops come; with --live, each loop is also sent
/// to the page, paced to the wall clock (`--speed` times real time) until the page's Stop button
/// or Ctrl-C ends the replay.
fn record(
    args: &RunArgs,
    watch: &mut Watch,
    title: &str,
    simulate: impl FnOnce(&mut dyn FnMut(&RunSample)) -> RunReport,
) -> anyhow::Result<(PathBuf, Vec<RunSample>, RunReport)> {
    // The page first: a busy --live port leaves no empty output folder behind.
    let live = match args.live {
        Some(addr) => Some(start_live(args, addr, sim_layout(title))?),
        None => None,
    };
    let dir = out_dir(&args.out, "run")?;
    let csv_path = dir.join("run.csv");
    let mut writer = csv::Writer::from_path(&csv_path)
        .with_context(|| format!("creating {}", csv_path.display()))?;
    if let Some(live) = live {
        // A simulated run is over in a moment: the replay waits for its first viewer (a while).
        if !live.wait_for_viewer(std::time::Duration::from_secs(REPLAY_WAIT_S)) {
            eprintln!("note: no viewer in {REPLAY_WAIT_S} s; replaying anyway");
        }
        watch.live = Some(live);
    }
    let speed = args.speed.unwrap_or(1.0);
    let stop = watch.live.as_ref().map(|_| super::experiments::stop_flag());
    let start = std::time::Instant::now();
    let scope = watch.live.as_ref();
    let mut stopped_at_s = None;
    let mut samples = Vec::new();
    let mut write_error = None;
    let report = simulate(&mut |s: &RunSample| {
        if write_error.is_none()
            && let Err(e) = writer.serialize(s)
        {
            write_error = Some(e);
        }
        samples.push(*s);
        if let (Some(scope), Some(stop), None) = (scope, stop, stopped_at_s) {
            if stop.load(std::sync::atomic::Ordering::Relaxed) {
                stopped_at_s = Some(s.t_s);
                return;
            }
            let due = std::time::Duration::from_secs_f64(s.t_s / speed);
            if let Some(wait) = due.checked_sub(start.elapsed()) {
                std::thread::sleep(wait);
            }
            scope.sample(
                s.t_s,
                &[
                    s.pitch_deg,
                    s.pitch_est_deg,
                    f64::from(s.gyro_raw),
                    f64::from(s.power),
                    s.wheel_speed_deg_s,
                ],
                None,
            );
        }
    });
    watch.stopped_at_s = stopped_at_s;
    writer.flush()?;
    if let Some(e) = write_error {
        return Err(e).with_context(|| format!("writing {}", csv_path.display()));
    }
    Ok((dir, samples, report))
}

/// One column of a run against time.
pub(super) fn run_column(samples: &[RunSample], f: fn(&RunSample) -> f64) -> Vec<(f64, f64)> {
    samples.iter().map(|s| (s.t_s, f(s))).collect()
}

/// The push and the fall of a run, as marks.
pub(super) fn run_marks(push_at_s: Option<f64>, fell_at_s: Option<f64>) -> Vec<Mark> {
    let push = push_at_s.map(|t| Mark {
        x: t,
        label: "push".into(),
    });
    let fall = fell_at_s.map(|t| Mark {
        x: t,
        label: "fell".into(),
    });
    push.into_iter().chain(fall).collect()
}

/// The pitch panel of a run: the true pitch and the program's estimate, deg.
pub(super) fn pitch_panel(samples: &[RunSample], marks: Vec<Mark>) -> Panel {
    Panel {
        y_label: "pitch (deg)".into(),
        series: vec![
            Series {
                name: "true".into(),
                points: run_column(samples, |s| s.pitch_deg),
            },
            Series {
                name: "estimated".into(),
                points: run_column(samples, |s| s.pitch_est_deg),
            },
        ],
        marks,
        ..Default::default()
    }
}

/// The power panel of a run, %.
pub(super) fn power_panel(samples: &[RunSample], marks: Vec<Mark>) -> Panel {
    Panel {
        y_label: "power (%)".into(),
        series: vec![Series {
            name: "power".into(),
            points: run_column(samples, |s| f64::from(s.power)),
        }],
        marks,
        ..Default::default()
    }
}

/// Plots and prints a run.
#[allow(clippy::too_many_arguments)]
fn show(
    args: &RunArgs,
    watch: &mut Watch,
    dir: &std::path::Path,
    samples: &[RunSample],
    report: &RunReport,
    label: &str,
    origin: &str,
    loop_note: &str,
) -> anyhow::Result<()> {
    let csv_path = dir.join("run.csv");
    let col = |f: fn(&RunSample) -> f64| run_column(samples, f);
    let outcome = match (args.hold, report.fell_at_s) {
        (true, _) => "held by hand".to_string(),
        (false, Some(t)) => format!("fell at {t:.2} s"),
        (false, None) => "stayed up".to_string(),
    };
    let marks = || run_marks(args.push, report.fell_at_s);
    let chart = Chart {
        title: format!("run --sim, {label}: {outcome}"),
        x_label: "time (s)".into(),
        log_x: false,
        panels: vec![
            pitch_panel(samples, marks()),
            power_panel(samples, marks()),
            Panel::one(
                "wheel speed (deg/s)",
                "wheels",
                col(|s| s.wheel_speed_deg_s),
            ),
            Panel::one(
                "gyro offset (counts)",
                "EMA estimate",
                col(|s| s.offset_est_counts),
            ),
        ],
    };
    let [svg, png] = chart.write(dir, "run")?;
    let end = &mut watch.end;
    end.outcome = outcome.clone();
    let replay_stopped = watch.stopped_at_s.map(|t| {
        anyhow::Error::new(super::Exit {
            code: super::experiments::signal_exit_code(),
            message: format!(
                "the live replay was stopped at {t:.2} s by {} (the simulated run is complete: \
                 its files are in {})",
                super::experiments::stopped_by(),
                dir.display()
            ),
        })
    });
    if args.json {
        let mut j = serde_json::to_value(report)?;
        j["gains"] = serde_json::json!(label);
        j["out_dir"] = serde_json::json!(dir);
        println!("{j}");
        end.lines.push(format!("verdict       {}", report.verdict));
        return replay_stopped.map_or(Ok(()), Err);
    }
    end.say(format!("gains         {label} from {origin}"), true);
    end.say(
        format!(
            "loop          {:.1} ms ({loop_note})",
            report.loop_period_ms
        ),
        true,
    );
    match report.fell_at_s {
        Some(t) => end.say(format!("result        FELL at {t:.2} s"), true),
        None => end.say(
            format!("result        stayed up for {} s", report.duration_s),
            true,
        ),
    }
    end.say(
        format!(
            "rms pitch     {:.3} deg; max power {} ({:.0} % of loops at ±100, {:.1} reversals/s)",
            report.rms_pitch_deg,
            report.max_power,
            report.saturated_fraction * 100.0,
            report.power_reversals_per_s
        ),
        true,
    );
    end.say(format!(
        "angle drift   {:+.2} deg (the estimate's drift: estimated − true pitch at the last loop, less its error at the first)",
        report.angle_drift_deg
    ), true);
    end.say(format!("verdict       {}", report.verdict), true);
    print_files(&[csv_path, png, svg]);
    replay_stopped.map_or(Ok(()), Err)
}

#[cfg(test)]
mod tests {
    use super::*;
    use nxtbal::control::deployed::Phase;
    use nxtbal::workflows::run::brick::BrickSample;

    fn sample(t_s: f64, phase: Option<Phase>) -> BrickSample {
        BrickSample {
            t_s,
            rotation_a_deg: 1,
            rotation_b_deg: 2,
            gyro_raw: 600,
            battery_mv: 8000,
            power: 5,
            program_state: "nxtbal.rxe".into(),
            phase,
            calibration_attempts: Some(1),
            power_b: 7,
        }
    }

    #[test]
    fn the_brick_plot_puts_the_flight_records_pitch_on_the_telemetrys_clock() {
        // Telemetry every 20 ms: calibrating from 0.1 s, balancing seen first at 0.70 s.
        let samples: Vec<BrickSample> = (0..100)
            .map(|k| {
                let t = k as f64 * 0.02;
                let phase = match t {
                    t if t < 0.1 => None,
                    t if t < 0.69 => Some(Phase::Calibrating),
                    _ => Some(Phase::Balancing),
                };
                sample(t, phase)
            })
            .collect();
        // The flight record: its first loop at its own 0 s, in balance from its 0.2 s.
        let pitch: Vec<(f64, f64, Phase)> = (0..300)
            .map(|k| {
                let t = k as f64 * 0.004;
                let phase = if t < 0.2 {
                    Phase::Calibrating
                } else {
                    Phase::Balancing
                };
                (t, t * 2.0, phase)
            })
            .collect();
        let chart = brick_chart(&samples, Some(&pitch), "title");
        let labels: Vec<&str> = chart.panels.iter().map(|p| p.y_label.as_str()).collect();
        assert_eq!(
            labels,
            [
                "raw gyro (counts)",
                "program's pitch (deg)",
                "power (%)",
                "wheel rotation (deg)"
            ]
        );
        // Shifted by 0.70 − 0.20 s: the record's first balancing loop at the telemetry's.
        let p = &chart.panels[1].series[0].points;
        assert!((p[50].0 - 0.70).abs() < 1e-9, "{:?}", p[50]);
        assert!((p[0].0 - 0.50).abs() < 1e-9 && p[0].1 == 0.0, "{:?}", p[0]);
        // The phases as marks where the telemetry saw them change.
        let marks: Vec<(f64, &str)> = chart.panels[0]
            .marks
            .iter()
            .map(|m| (m.x, m.label.as_str()))
            .collect();
        assert_eq!(marks.len(), 2);
        assert_eq!(marks[0].1, "calibrating");
        assert!((marks[0].0 - 0.10).abs() < 1e-9);
        assert_eq!(marks[1].1, "balancing");
        assert!((marks[1].0 - 0.70).abs() < 1e-9);
        // Each motor's power.
        assert_eq!(chart.panels[2].series[1].points[0].1, 7.0);
        // Without a flight record, no pitch panel.
        let chart = brick_chart(&samples, None, "title");
        assert_eq!(chart.panels.len(), 3);
    }

    #[test]
    fn the_raw_gyro_panel_is_scaled_on_the_valid_readings() {
        // The first sample reads 0 (the sensor not yet valid), the rest 600 ± 4 counts.
        let samples: Vec<BrickSample> = (0..50)
            .map(|k| BrickSample {
                gyro_raw: if k == 0 { 0 } else { 596 + (k % 9) as u16 },
                ..sample(k as f64 * 0.02, Some(Phase::Balancing))
            })
            .collect();
        let chart = brick_chart(&samples, None, "title");
        let gyro = &chart.panels[0].series[0];
        let drawn: Vec<f64> = gyro
            .points
            .iter()
            .map(|p| p.1)
            .filter(|y| y.is_finite())
            .collect();
        assert_eq!(drawn.len(), 49);
        let lo = drawn.iter().cloned().fold(f64::INFINITY, f64::min);
        assert_eq!(lo, 596.0);
        assert!(gyro.name.contains("first reading") && gyro.name.contains("left out"));
        // The axis the SVG draws: ticks between 596 and 604, none at 0.
        let svg = chart.to_svg();
        let first = svg.split("raw gyro (counts)").next().unwrap();
        let ticks: Vec<&str> = first
            .split(r#"text-anchor="end">"#)
            .skip(1)
            .map(|t| t.split('<').next().unwrap())
            .collect();
        assert!(!ticks.is_empty() && !ticks.contains(&"0"), "{ticks:?}");
        // Every reading valid: all drawn, the legend as it was.
        let chart = brick_chart(&samples[1..], None, "title");
        assert_eq!(chart.panels[0].series[0].name, "gyro");
        // All 0 (nothing valid came): drawn as read.
        let zeros: Vec<BrickSample> = samples
            .iter()
            .map(|s| BrickSample {
                gyro_raw: 0,
                ..s.clone()
            })
            .collect();
        let chart = brick_chart(&zeros, None, "title");
        assert!(chart.panels[0].series[0].points.iter().all(|p| p.1 == 0.0));
    }
}
