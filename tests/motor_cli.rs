//! `nxtbal motor-test` on a robot file, through the command line: the added-inertia run that
//! measures J, the errors a forgotten load or a bad `--baseline` give, and `--on-brick`.

mod common;

use common::{nxtbal_in as nxtbal, run_json};
use std::path::Path;

/// A new folder holding `nxtbal init --model nxtway`'s robot file.
fn robot_folder() -> tempfile::TempDir {
    let tmp = tempfile::tempdir().unwrap();
    nxtbal(tmp.path())
        .args(["init", "--model", "nxtway"])
        .assert()
        .success();
    tmp
}

/// `motor-test --brick sim --json -q ARGS` in `dir`, which must succeed.
fn motor_test(dir: &Path, extra: &[&str]) -> serde_json::Value {
    run_json(
        dir,
        &[&["motor-test", "--brick", "sim", "--json", "-q"][..], extra].concat(),
    )
}

/// The stderr of `nxtbal ARGS` in `dir`, which must fail without a panic.
fn failure(dir: &Path, args: &[&str]) -> String {
    let out = nxtbal(dir)
        .args(args)
        .assert()
        .failure()
        .get_output()
        .clone();
    let stderr = String::from_utf8_lossy(&out.stderr).into_owned();
    assert!(!stderr.contains("panicked"), "{stderr}");
    // A panic exits with 101; an error with 1 or 2.
    assert_ne!(out.status.code(), Some(101), "{stderr}");
    stderr
}

fn f(v: &serde_json::Value) -> f64 {
    v.as_f64().unwrap_or_else(|| panic!("not a number: {v}"))
}

fn within(value: f64, want: f64, rel: f64) -> bool {
    (value - want).abs() <= rel * want.abs()
}

/// The file's motor_inertia_kg_m2 is 8.8e-4; the virtual brick's hidden motor has twice that.
const HIDDEN_JM: f64 = 1.76e-3;
const HIDDEN: &str = "virtual.robot.motor_inertia_kg_m2=1.76e-3";
/// The beam clamped on the shaft for the second run, kg m² (about the J expected).
const LOAD: &str = "2e-3";

/// The bare run and the added-inertia run on a hidden motor of [`HIDDEN_JM`], both with `extra`;
/// returns the measured J, the truth's J of the bare shaft and the stored robot.motor_inertia_kg_m2.
fn measure_inertia(extra: &[&str]) -> (f64, f64, f64) {
    let tmp = robot_folder();
    let dir = tmp.path();
    let both = [&["--set", HIDDEN][..], extra].concat();
    let bare = motor_test(dir, &[&both[..], &["--out", "bare"]].concat());
    let truth_j = f(&bare["truth"]["inertia_kg_m2"]);
    assert_eq!(f(&bare["truth"]["bench_load_inertia_kg_m2"]), 0.0, "{bare}");
    let load_key = format!("virtual.bench_load_inertia_kg_m2={LOAD}");
    let loaded = motor_test(
        dir,
        &[
            &both[..],
            &[
                "--added-inertia-kg-m2",
                LOAD,
                "--baseline",
                "bare",
                "--set",
                &load_key,
                "--write-config",
                "nxtbal.toml",
            ],
        ]
        .concat(),
    );
    let run = &loaded["dc"]["inertia_run"];
    let j = f(&run["inertia_kg_m2"]);
    // The loaded run's truth is the shaft with the load on it.
    let load: f64 = LOAD.parse().unwrap();
    assert!(within(
        f(&loaded["truth"]["inertia_kg_m2"]),
        truth_j + load,
        1e-9
    ));
    assert_eq!(
        loaded["dc"]["assumptions"]["inertia_from"], "added-inertia run",
        "{loaded}"
    );
    assert_eq!(loaded["stored_in"], "nxtbal.toml");
    let file = std::fs::read_to_string(dir.join("nxtbal.toml")).unwrap();
    let stored: toml::Table = toml::from_str(&file).unwrap();
    let jm = stored["robot"]["motor_inertia_kg_m2"].as_float().unwrap();
    eprintln!(
        "{extra:?}: J {j:.4e} vs truth {truth_j:.4e} ({:+.2} %), coast J {:.4e}; stored Jm {jm:.4e} vs hidden {HIDDEN_JM:.4e} ({:+.2} %)",
        100.0 * (j / truth_j - 1.0),
        f(&run["coast_inertia_kg_m2"]),
        100.0 * (jm / HIDDEN_JM - 1.0)
    );
    (j, truth_j, jm)
}

#[test]
fn an_added_inertia_run_measures_the_hidden_inertia_and_stores_the_rotor() {
    let (j, truth_j, jm) = measure_inertia(&[]);
    assert!(within(j, truth_j, 0.05), "J {j} vs {truth_j}");
    assert!(within(jm, HIDDEN_JM, 0.05), "stored Jm {jm} vs {HIDDEN_JM}");
}

#[test]
fn the_stored_rotor_leaves_out_the_wheel_the_bench_turns() {
    // A wheel ten times as heavy (Jw 2.4e-4 kg m², 12 % of J) in the file and on the virtual
    // bench: the bench turns it, and the stored rotor is J less the file's Jw. Left in (or
    // subtracted twice) it would be 12 % off.
    let heavy = [
        "--set",
        "robot.wheel_mass_kg=0.3",
        "--set",
        "virtual.robot.wheel_mass_kg=0.3",
    ];
    let (j, truth_j, jm) = measure_inertia(&heavy);
    let jw = 0.3 * 0.04 * 0.04 / 2.0;
    assert!(within(truth_j, HIDDEN_JM + jw, 1e-9), "truth J {truth_j}");
    assert!(within(j, truth_j, 0.05), "J {j} vs {truth_j}");
    assert!(within(jm, HIDDEN_JM, 0.05), "stored Jm {jm} vs {HIDDEN_JM}");
}

#[test]
fn forgetting_the_load_names_the_bench_load_key() {
    let tmp = robot_folder();
    let dir = tmp.path();
    motor_test(dir, &["--out", "bare"]);
    for extra in [&[][..], &["--write-config", "nxtbal.toml"][..]] {
        let err = failure(
            dir,
            &[
                &[
                    "motor-test",
                    "--brick",
                    "sim",
                    "--json",
                    "-q",
                    "--added-inertia-kg-m2",
                    LOAD,
                    "--baseline",
                    "bare",
                ][..],
                extra,
            ]
            .concat(),
        );
        assert!(err.contains("virtual.bench_load_inertia_kg_m2"), "{err}");
        assert!(err.contains("added inertia"), "{err}");
    }
    // Nothing was stored.
    let file = std::fs::read_to_string(dir.join("nxtbal.toml")).unwrap();
    assert_eq!(file, nxtbal::config::NXTWAY_CONFIG_TOML);
}

#[test]
fn a_bad_baseline_is_refused_with_a_reason() {
    let tmp = robot_folder();
    let dir = tmp.path();
    let good = motor_test(dir, &["--out", "bare"]);
    let text = std::fs::read_to_string(dir.join("bare/motor_test.json")).unwrap();
    let with_port = |name: &str, port: serde_json::Value| {
        let mut j: serde_json::Value = serde_json::from_str(&text).unwrap();
        j["port"] = port;
        std::fs::write(dir.join(name), format!("{j}")).unwrap();
    };
    with_port("port_b.json", 1.into());
    with_port("port_200.json", 200.into());
    with_port("port_300.json", 300.into());
    with_port("port_neg.json", (-1).into());
    with_port("port_text.json", "A".into());
    std::fs::write(dir.join("garbage.json"), b"\x00\xffnot json {").unwrap();
    std::fs::write(dir.join("array.json"), b"[1, 2, 3]").unwrap();
    std::fs::write(
        dir.join("no_fit.json"),
        br#"{"port": 0, "dc": {"fit": null}}"#,
    )
    .unwrap();
    std::fs::write(
        dir.join("bad_fit.json"),
        br#"{"port": 0, "dc": {"fit": {"speed_per_volt_rad_s_v": "fast"}}}"#,
    )
    .unwrap();
    std::fs::create_dir(dir.join("empty")).unwrap();
    let loaded = {
        let mut j = good.clone();
        j["dc"]["inertia_run"] = serde_json::json!({"inertia_kg_m2": 1e-3});
        j
    };
    std::fs::write(dir.join("loaded.json"), format!("{loaded}")).unwrap();
    let cases: [(&str, &[&str]); 12] = [
        ("garbage.json", &["not a motor-test JSON"]),
        ("array.json", &["no DC fit"]),
        ("no_fit.json", &["no DC fit"]),
        ("bad_fit.json", &["no DC fit"]),
        ("missing.json", &["--baseline", "missing.json"]),
        ("empty", &["--baseline", "motor_test.json"]),
        ("port_b.json", &["tested port B", "port A"]),
        ("port_200.json", &["port 200", "not an output port"]),
        ("port_300.json", &["port 300", "not an output port"]),
        ("port_neg.json", &["port -1", "not an output port"]),
        ("port_text.json", &["not an output port"]),
        ("loaded.json", &["added-inertia run", "bare run"]),
    ];
    for (baseline, wants) in cases {
        let err = failure(
            dir,
            &[
                "motor-test",
                "--brick",
                "sim",
                "--json",
                "-q",
                "--added-inertia-kg-m2",
                LOAD,
                "--baseline",
                baseline,
                "--set",
                &format!("virtual.bench_load_inertia_kg_m2={LOAD}"),
            ],
        );
        for want in wants {
            assert!(err.contains(want), "{baseline}: wants {want:?} in {err}");
        }
    }
    // The same bare run on port B's motor test is refused the other way round.
    let err = failure(
        dir,
        &[
            "motor-test",
            "--brick",
            "sim",
            "--port",
            "B",
            "--added-inertia-kg-m2",
            LOAD,
            "--baseline",
            "bare",
        ],
    );
    assert!(err.contains("tested port A, this run port B"), "{err}");
}

#[test]
#[ignore = "needs nbc (apt-get install nbc)"]
fn on_brick_identifies_the_virtual_motor_within_two_percent() {
    let _ = common::nbc();
    let tmp = robot_folder();
    let dir = tmp.path();
    let j = motor_test(dir, &["--on-brick"]);
    assert_eq!(j["on_brick"], true, "{j}");
    let truth = &j["truth"];
    let m = &j["dc"]["measured"];
    for (measured, want) in [
        ("back_emf_v_s_rad", "back_emf_v_s_rad"),
        ("alpha_per_inertia", "alpha_per_inertia"),
        ("beta_per_inertia", "beta_per_inertia"),
        ("friction_per_inertia", "friction_per_inertia"),
    ] {
        let (got, want_v) = (f(&m[measured]), f(&truth[want]));
        eprintln!(
            "{measured}: {got:.5} vs truth {want_v:.5} ({:+.2} %)",
            100.0 * (got / want_v - 1.0)
        );
        assert!(
            within(got, want_v, 0.02),
            "{measured} {got} vs {want_v}: {j}"
        );
    }
}
