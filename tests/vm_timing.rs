//! The VM's timing estimate: the published empty-loop figure, the calibration program run on
//! the VM and fitted back (the VM is the "brick" whose hidden constants are its cost table), a
//! hand-computed fit, and malformed timing files.
//!
//! Fixtures (`tests/vm/fixtures/`, nbc 1.2.1.r4, `tests/vm/make_expected.sh`): `empty_loop.rxe`
//! from `tests/vm/empty_loop.nxc`, `timing.rxe` from `data/nxc/timing.nxc`; the tests marked
//! ignored compile the same sources with the real nbc.

use nxtbal::vm::io::HeadlessSettings;
use nxtbal::vm::rxe::Program;
use nxtbal::vm::timing::{self, CostClass, CostTable, BENCHES};
use nxtbal::vm::{run_headless, HeadlessRun, Status, VmSettings};
use std::path::{Path, PathBuf};
use std::sync::Arc;

fn dir() -> PathBuf {
    Path::new(env!("CARGO_MANIFEST_DIR")).join("tests/vm")
}

fn fixture(name: &str) -> Vec<u8> {
    std::fs::read(dir().join("fixtures").join(format!("{name}.rxe"))).unwrap()
}

fn nbc(source: &Path) -> Vec<u8> {
    let tmp = tempfile::tempdir().unwrap();
    let out = tmp.path().join("out.rxe");
    let status = std::process::Command::new("nbc")
        .arg("-sm-")
        .arg(format!("-O={}", out.display()))
        .arg(source)
        .status()
        .expect("nbc runs");
    assert!(status.success(), "nbc compiles {}", source.display());
    std::fs::read(&out).unwrap()
}

fn run(rxe: &[u8], costs: CostTable, ms: u32) -> HeadlessRun {
    let program = Arc::new(Program::load(rxe).expect("nbc output loads"));
    let settings = VmSettings {
        costs,
        ..VmSettings::default()
    };
    let run = run_headless(program, HeadlessSettings::default(), settings, ms, 0);
    assert_eq!(run.status, Status::Finished, "the program ends normally");
    run
}

/// The published figure (docs/rxe-vm.md §5.5): 0.773 s on LEGO 1.31, 0.774 s on 1.29.
fn check_empty_loop(rxe: &[u8]) {
    let run = run(rxe, CostTable::default(), 5_000);
    let s = f64::from(run.elapsed_ms) / 1000.0;
    assert!((s - 0.773).abs() <= 0.773 * 0.03, "empty loop took {s} s");
    // 10 instructions per iteration, the set-up and the end: about 100 000.
    assert!(
        (100_000..100_100).contains(&run.instructions),
        "{}",
        run.instructions
    );
}

#[test]
fn the_empty_loop_fixture_takes_the_published_time() {
    check_empty_loop(&fixture("empty_loop"));
}

#[test]
#[ignore = "needs nbc (apt-get install nbc)"]
fn the_empty_loop_compiled_by_nbc_takes_the_published_time() {
    check_empty_loop(&nbc(&dir().join("empty_loop.nxc")));
}

/// A made-up brick: every class its own cost, a larger share for the other modules.
fn made_up_brick() -> CostTable {
    let mut t = CostTable {
        other_modules_us: 150.0,
        ..CostTable::default()
    };
    for (i, c) in CostClass::ALL.into_iter().enumerate() {
        t.set(c, 5.0 + 3.0 * i as f64 + t.get(c));
    }
    t
}

/// Runs the calibration program on the VM with `table` and fits its timing.csv.
fn round_trip(rxe: &[u8], table: &CostTable) {
    let run = run(rxe, table.clone(), 60_000);
    let csv = run
        .io
        .files
        .get(timing::TIMING_CSV_FILE)
        .expect("the program wrote timing.csv");
    let text = String::from_utf8(csv.bytes.clone()).unwrap();
    assert_eq!(run.io.screen[0], "timing done", "{:?}", run.io.screen);
    assert!(
        !run.io.files.contains_key("timing.tmp"),
        "the scratch file is deleted"
    );
    // The fit keeps the share of the base table; give it the brick's.
    let base = CostTable {
        other_modules_us: table.other_modules_us,
        ..CostTable::default()
    };
    let fit = timing::fit(&text, &base).unwrap_or_else(|e| panic!("{e}\n{text}"));
    assert_eq!(fit.rows.len(), BENCHES.len(), "{text}");
    assert!(fit.warnings.is_empty(), "{:?}", fit.warnings);
    // Each bench's net time is at least ~290 ms, read with a 1 ms tick at both ends: within 1 %.
    for c in CostClass::ALL {
        let (want, got) = (table.get(c), fit.table.get(c));
        assert!(
            (got - want).abs() <= 0.01 * want,
            "{}: fitted {got} µs, the VM's {want} µs\n{text}",
            c.key()
        );
    }
    assert!((fit.empty_loop_s - fit.empty_loop_fitted_s).abs() < 0.01 * fit.empty_loop_s);
}

#[test]
fn the_calibration_fixture_on_the_vm_fits_back_the_vms_table() {
    let rxe = fixture("timing");
    round_trip(&rxe, &CostTable::default());
    round_trip(&rxe, &made_up_brick());
}

#[test]
#[ignore = "needs nbc (apt-get install nbc)"]
fn the_calibration_program_compiled_by_nbc_fits_back_the_vms_table() {
    let tmp = tempfile::tempdir().unwrap();
    let src = tmp.path().join("timing.nxc");
    std::fs::write(&src, nxtbal::nxc::generate::TIMING_PROGRAM).unwrap();
    let rxe = nbc(&src);
    round_trip(&rxe, &CostTable::default());
    round_trip(&rxe, &made_up_brick());
}

#[test]
fn every_bench_the_fit_knows_is_one_the_program_writes() {
    let src = nxtbal::nxc::generate::TIMING_PROGRAM;
    for (name, _) in BENCHES {
        assert!(src.contains(&format!("row(\"{name}\"")), "{name}");
    }
    assert_eq!(src.matches("row(\"").count(), BENCHES.len());
    assert!(src.contains(timing::TIMING_CSV_HEADER));
}

#[test]
fn a_hand_written_file_fits_to_the_hand_computed_costs() {
    // The VM's share is 1000 - 100 = 900 µs per frame. The loop alone: 800 ms / 10 000 = 0.08 ms
    // per iteration.
    //   move:    (900 - 5000 * 0.08) ms * 900 / (5000 * 10)  = 500 * 900 / 50 000 = 9 µs
    //   float:   (380 - 1000 * 0.08) * 900 / 10 000          = 300 * 0.09         = 27 µs
    //   setout1: (200 - 80) * 0.09 = 10.8 µs = base + 1 pair
    //   setout4: (308 - 80) * 0.09 = 20.52 µs = base + 4 pairs
    //     pair = (20.52 - 10.8) / 3 = 3.24 µs, base = 10.8 - 3.24 = 7.56 µs
    //   draw_text: (308 - 100 * 0.08) * 900 / 1000           = 300 * 0.9          = 270 µs
    let text = "# written by hand\r\n\
                bench,loops,per_loop,elapsed_ms\r\n\
                empty,10000,10,800\r\n\
                move,5000,10,900\r\n\
                float,1000,10,380\r\n\
                setout1,1000,10,200\r\n\
                setout4,1000,10,308\r\n\
                draw_text,100,10,308\r\n\
                \0\0\0\0";
    let fit = timing::fit(text, &CostTable::default()).unwrap();
    let near = |c: CostClass, want: f64| {
        let got = fit.table.get(c);
        assert!((got - want).abs() < 1e-9, "{}: {got}, want {want}", c.key());
    };
    near(CostClass::Move, 9.0);
    near(CostClass::Float, 27.0);
    near(CostClass::SetOutPair, 3.24);
    near(CostClass::SetOut, 7.56);
    near(CostClass::DrawText, 270.0);
    let default = CostTable::default();
    near(CostClass::Math, default.get(CostClass::Math));
    assert!((fit.empty_loop_s - 0.8).abs() < 1e-12);
    assert!(
        fit.warnings
            .iter()
            .any(|w| w.contains("math_us not measured")),
        "{:?}",
        fit.warnings
    );
}

#[test]
fn malformed_timing_files_are_refused_naming_the_line() {
    let header = "bench,loops,per_loop,elapsed_ms\n";
    let cases: [(&str, String, usize, &str); 10] = [
        (
            "wrong header",
            "# c\nname,n,ms\n".into(),
            2,
            "expected the header",
        ),
        ("no header", "".into(), 1, "no header"),
        (
            "loops",
            format!("{header}empty,10000,10,773\nmove,abc,10,5\n"),
            3,
            "loops \"abc\"",
        ),
        (
            "per_loop 0",
            format!("{header}empty,10000,0,773\n"),
            2,
            "per_loop \"0\"",
        ),
        (
            "elapsed",
            format!("#\n{header}empty,10000,10,-4\n"),
            3,
            "elapsed_ms \"-4\"",
        ),
        (
            "elapsed nan",
            format!("{header}empty,10000,10,NaN\n"),
            2,
            "elapsed_ms",
        ),
        (
            "unknown",
            format!("{header}empty,10000,10,773\nfloats,1,10,5\n"),
            3,
            "unknown bench \"floats\"",
        ),
        (
            "twice",
            format!("{header}empty,10000,10,773\n\nempty,1,10,5\n"),
            4,
            "first on line 2",
        ),
        (
            "fields",
            format!("{header}empty,10000,773\n"),
            2,
            "has 3 fields",
        ),
        (
            "no empty",
            format!("{header}move,5000,10,900\n"),
            2,
            "no \"empty\" row",
        ),
    ];
    for (what, text, line, says) in cases {
        let e = timing::fit(&text, &CostTable::default()).expect_err(what);
        assert_eq!(e.line, Some(line), "{what}: {e}");
        let msg = e.to_string();
        assert!(msg.starts_with(&format!("line {line}: ")), "{what}: {msg}");
        assert!(msg.contains(says), "{what}: {msg}");
    }
}

#[test]
fn random_timing_files_never_panic() {
    let mut x: u64 = 0x2545_F491_4F6C_DD1D;
    let mut next = || {
        x ^= x << 13;
        x ^= x >> 7;
        x ^= x << 17;
        x
    };
    let good = "bench,loops,per_loop,elapsed_ms\nempty,10000,10,773\nmove,5000,10,773\n\
                setout1,4000,10,927\nsetout4,3000,10,1044\n";
    let alphabet = b"0123456789,.-e\n#abcdefghijklmnopqrstuvwxyz_ \r\0";
    for _ in 0..20_000 {
        let mut b = good.as_bytes().to_vec();
        for _ in 0..1 + next() % 4 {
            let at = (next() % b.len() as u64) as usize;
            b[at] = alphabet[(next() % alphabet.len() as u64) as usize];
        }
        let text = String::from_utf8_lossy(&b);
        if let Ok(fit) = timing::fit(&text, &CostTable::default()) {
            fit.table.validate().unwrap();
        }
    }
}

fn nxtbal() -> assert_cmd::Command {
    assert_cmd::Command::cargo_bin("nxtbal").unwrap()
}

#[test]
fn fit_timing_writes_a_table_that_vm_run_uses() {
    let tmp = tempfile::tempdir().unwrap();
    // The calibration program on the VM with the made-up brick is the timing file.
    let brick = made_up_brick();
    let run = run(&fixture("timing"), brick.clone(), 60_000);
    let csv = tmp.path().join("timing.csv");
    std::fs::write(&csv, &run.io.files[timing::TIMING_CSV_FILE].bytes).unwrap();
    let base = tmp.path().join("base.toml");
    std::fs::write(&base, "other_modules_us = 150\n").unwrap();
    let costs = tmp.path().join("costs.toml");
    let out = nxtbal()
        .args(["vm", "fit-timing"])
        .arg(&csv)
        .arg("--base")
        .arg(&base)
        .arg("--out")
        .arg(&costs)
        .assert()
        .success()
        .get_output()
        .stdout
        .clone();
    let out = String::from_utf8(out).unwrap();
    assert!(out.contains("draw_text"), "{out}");
    let table = CostTable::from_toml(&std::fs::read_to_string(&costs).unwrap()).unwrap();
    let want = brick.get(CostClass::Float);
    assert!((table.get(CostClass::Float) - want).abs() < 0.01 * want);
    // The empty loop under the fitted table: as under the brick's own.
    let expect = run_ms(&fixture("empty_loop"), brick);
    let json = nxtbal()
        .args(["vm", "run"])
        .arg(dir().join("fixtures/empty_loop.rxe"))
        .arg("--costs")
        .arg(&costs)
        .args(["--json", "--out"])
        .arg(tmp.path().join("run"))
        .assert()
        .success()
        .get_output()
        .stdout
        .clone();
    let v: serde_json::Value = serde_json::from_slice(&json).unwrap();
    let got = v["elapsed_ms"].as_f64().unwrap();
    assert!(
        (got - f64::from(expect)).abs() <= 0.01 * f64::from(expect),
        "{got} vs {expect}"
    );
    assert_eq!(v["timing_is_estimate"], true);
    assert!(v["timing"]["mean_busy_us_per_frame"].as_f64().unwrap() > 0.0);
}

fn run_ms(rxe: &[u8], costs: CostTable) -> u32 {
    run(rxe, costs, 10_000).elapsed_ms
}

#[test]
fn bad_cost_and_timing_files_are_errors_naming_the_line() {
    let tmp = tempfile::tempdir().unwrap();
    let costs = tmp.path().join("costs.toml");
    std::fs::write(&costs, "move_us = 7\nfloat_us = -2\n").unwrap();
    nxtbal()
        .args(["vm", "run"])
        .arg(dir().join("fixtures/empty_loop.rxe"))
        .arg("--costs")
        .arg(&costs)
        .assert()
        .failure()
        .stderr(predicates::str::contains("line 2: float_us = -2"));
    let csv = tmp.path().join("timing.csv");
    std::fs::write(&csv, "bench,loops,per_loop,elapsed_ms\nempty,ten,10,773\n").unwrap();
    nxtbal()
        .args(["vm", "fit-timing"])
        .arg(&csv)
        .assert()
        .failure()
        .stderr(predicates::str::contains("line 2: loops \"ten\""));
}

/// Runs a balancing program with the gyro at rest for `settle_ms` (calibration), then
/// `measure_ms` more, and returns the VM's busy time per `period_ms` in the second part, ms.
fn busy_per_period_ms(rxe: &[u8], period_ms: u32, settle_ms: u32, measure_ms: u32) -> f64 {
    use nxtbal::vm::io::HeadlessIo;
    let program = Arc::new(Program::load(rxe).unwrap());
    let mut world = HeadlessSettings::default();
    world.sensors[3].raw = 600; // the gyro on S4, at rest
    let mut vm = nxtbal::vm::Vm::new(program, HeadlessIo::new(world), VmSettings::default());
    vm.run_ms(settle_ms);
    assert_eq!(vm.io.screen[0], "balancing", "calibration is over");
    let before = vm.timing().busy_ms;
    vm.run_ms(measure_ms);
    assert_eq!(*vm.status(), Status::Running);
    (vm.timing().busy_ms - before) * f64::from(period_ms) / f64::from(measure_ms)
}

#[test]
fn the_servo_template_loop_fits_in_its_period_on_the_default_table() {
    // The servo template paces its loop by CurrentTick (4 ms in the fixture); the VM's work per
    // period must fit in it or the loop runs late. (docs/rxe-vm.md §5.5 estimates 1.6-3 ms of
    // work for an HTWay-sized loop of ~190 instructions; that is a sanity check, not a test.)
    let busy = busy_per_period_ms(&fixture("servo"), 4, 3_000, 2_000);
    eprintln!("servo fixture, default table: {busy:.2} ms of VM time per 4 ms period");
    assert!(busy > 0.1 && busy < 4.0, "{busy}");
}

#[test]
#[ignore = "needs nbc (apt-get install nbc)"]
fn the_shipped_templates_busy_time_per_period_is_reported() {
    use nxtbal::config::{Config, TemplateKind};
    use nxtbal::nxc::generate::{balance_program, GainSource};
    let config = Config::seed();
    let period = config.deploy.loop_period_ms;
    for (kind, gains) in [
        (TemplateKind::Htway, vec![7.5, 1.15, 0.07, 0.1]),
        (TemplateKind::Servo, vec![-0.836, -34.2, -1.1, -2.8, -0.5]),
    ] {
        let program = balance_program(
            kind,
            &gains,
            &GainSource::CommandLine,
            &nxtbal::nxc::generate::ProgramSpec::from_config(&config),
            "2026-01-01T00:00:00Z",
        )
        .unwrap();
        let tmp = tempfile::tempdir().unwrap();
        let src = tmp.path().join("prog.nxc");
        std::fs::write(&src, &program.source).unwrap();
        let busy = busy_per_period_ms(&nbc(&src), period, 3_000, 3_000);
        eprintln!(
            "{kind:?} template, default table: {busy:.2} ms of VM time per {period} ms period \
             (a loop that waited {period} ms after its work would run every {:.1} ms)",
            busy + f64::from(period)
        );
        assert!(busy > 0.1 && busy < f64::from(period), "{kind:?}: {busy}");
    }
}
