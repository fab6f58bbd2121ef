//! Truth and belief apart (issue 21): the virtual brick's world comes from `[virtual]` only, so
//! nothing a measurement stores in the file's `[robot]` or `[gyro]` changes the robot it measures.

mod common;

use common::{nxtbal_in as nxtbal, run_json};

/// `motor-test --brick BRICK --json` in `dir`, on ./nxtbal.toml.
fn motor_test_on(brick: &str, dir: &std::path::Path, extra: &[&str]) -> serde_json::Value {
    run_json(
        dir,
        &[&["motor-test", "--brick", brick, "--json", "-q"][..], extra].concat(),
    )
}

/// `motor-test` on the in-process virtual brick.
fn motor_test(dir: &std::path::Path, extra: &[&str]) -> serde_json::Value {
    motor_test_on("sim", dir, extra)
}

/// A new folder holding `nxtbal init --model nxtway`'s robot file.
fn robot_folder() -> tempfile::TempDir {
    let tmp = tempfile::tempdir().unwrap();
    nxtbal(tmp.path())
        .args(["init", "--model", "nxtway"])
        .assert()
        .success();
    tmp
}

/// The stderr of `nxtbal ARGS` in `dir`, which must fail.
fn failure(dir: &std::path::Path, args: &[&str]) -> String {
    let out = nxtbal(dir)
        .args(args)
        .assert()
        .failure()
        .get_output()
        .clone();
    String::from_utf8_lossy(&out.stderr).into_owned()
}

#[test]
fn write_config_never_changes_the_simulated_robot() {
    let tmp = robot_folder();
    let dir = tmp.path();
    // A motor no file holds: set on the command line for [virtual.robot] only.
    let hidden = [
        "--set",
        "virtual.robot.back_emf_v_s_rad=0.61",
        "--set",
        "virtual.robot.torque_constant_n_m_a=0.4132",
        "--set",
        "virtual.robot.friction_body_motor=0.0041",
    ];
    let first = motor_test(
        dir,
        &[&hidden[..], &["--write-config", "nxtbal.toml"]].concat(),
    );
    let file = std::fs::read_to_string(dir.join("nxtbal.toml")).unwrap();
    let stored: toml::Table = toml::from_str(&file).unwrap();
    let kb = stored["robot"]["back_emf_v_s_rad"].as_float().unwrap();
    // Kb does not rest on the assumed inertia: the bench measures the hidden one.
    assert!((kb - 0.61).abs() < 0.03 * 0.61, "stored Kb {kb}: {first}");
    // The file's [virtual.robot] is as init wrote it: the measurement wrote only the belief.
    let template: toml::Table = toml::from_str(nxtbal::config::NXTWAY_CONFIG_TOML).unwrap();
    assert_eq!(stored["virtual"]["robot"], template["virtual"]["robot"]);
    // The truth reported beside the measurement is the hidden motor, before and after.
    let second = motor_test(dir, &hidden);
    for run in [&first, &second] {
        assert_eq!(run["truth"]["back_emf_v_s_rad"], 0.61, "{run}");
        assert_eq!(run["truth"]["friction_body_motor"], 0.0041, "{run}");
    }
    // Measured again on the updated file, the hidden motor is found again (not the stored
    // figures fed back into the brick).
    let kb2 = second["dc"]["identified"]["back_emf_v_s_rad"]
        .as_f64()
        .unwrap();
    let fm2 = second["dc"]["identified"]["friction_body_motor"]
        .as_f64()
        .unwrap();
    assert!((kb2 - 0.61).abs() < 0.03 * 0.61, "{second}");
    assert!((fm2 - 0.0041).abs() < 0.03 * 0.0041, "{second}");
    // Without the hidden keys the brick is init's [virtual.robot] again, whatever the file's
    // [robot] now says.
    let plain = motor_test(dir, &[]);
    assert_eq!(plain["truth"]["back_emf_v_s_rad"], 0.50, "{plain}");
}

#[test]
fn a_served_brick_keeps_its_truth_to_itself() {
    let tmp = robot_folder();
    let dir = tmp.path();
    let (_server, addr) = common::serve_virtual_brick_in(dir, &[]);
    let m = motor_test_on(&format!("tcp:{addr}"), dir, &[]);
    assert!(m.get("truth").is_none(), "{m}");
}

#[test]
fn the_seed_motor_keys_are_refused_on_a_robot_file_and_the_robot_keys_on_a_seed_file() {
    let tmp = robot_folder();
    let dir = tmp.path();
    let err = failure(
        dir,
        &[
            "motor-test",
            "--brick",
            "sim",
            "--set",
            "virtual.motor.time_constant_s=0.07",
        ],
    );
    assert!(err.contains("virtual.motor.time_constant_s"), "{err}");
    assert!(err.contains("virtual.robot.motor_inertia_kg_m2"), "{err}");
    let seed = tempfile::tempdir().unwrap();
    let err = failure(
        seed.path(),
        &[
            "motor-test",
            "--brick",
            "sim",
            "--set",
            "virtual.robot.body_mass_kg=0.7",
        ],
    );
    assert!(
        err.contains("virtual.robot") && err.contains("nxtway"),
        "{err}"
    );
    // A bad truth names its key under [virtual.robot].
    let err = failure(
        dir,
        &[
            "motor-test",
            "--brick",
            "sim",
            "--set",
            "virtual.robot.motor_resistance_ohm=-1.0",
        ],
    );
    assert!(err.contains("virtual.robot.motor_resistance_ohm"), "{err}");
}

#[test]
fn a_results_program_runs_in_the_world_of_the_config_in_force() {
    let tmp = tempfile::tempdir().unwrap();
    let dir = tmp.path();
    // R is tuned on a file whose virtual brick is named TUNED ...
    nxtbal(dir)
        .args(["init", "--model", "nxtway", "tuned.toml"])
        .assert()
        .success();
    run_json(
        dir,
        &[
            "tune",
            "--config",
            "tuned.toml",
            "--method",
            "lqr",
            "--json",
            "--out",
            "tune",
            "--set",
            "virtual.name=\"TUNED\"",
        ],
    );
    let info = |extra: &[&str]| {
        let (_server, addr) = common::serve_virtual_brick_in(
            dir,
            &[&["--result", "tune/result.toml"][..], extra].concat(),
        );
        run_json(
            dir,
            &["brick", "info", "--brick", &format!("tcp:{addr}"), "--json"],
        )
    };
    // ... with no config in force, the world is R's own [virtual] ...
    assert_eq!(info(&[])["name"], "TUNED");
    // ... with ./nxtbal.toml, that file's [virtual] (the truth), not R's ...
    nxtbal(dir)
        .args(["init", "--model", "nxtway"])
        .assert()
        .success();
    let file = std::fs::read_to_string(dir.join("nxtbal.toml")).unwrap();
    std::fs::write(
        dir.join("nxtbal.toml"),
        file.replace("[virtual]", "[virtual]\nname = \"HERE\""),
    )
    .unwrap();
    assert_eq!(info(&[])["name"], "HERE");
    // ... and with --config, that file's, --set applied.
    assert_eq!(
        info(&["--config", "tuned.toml", "--set", "virtual.name=\"GIVEN\""])["name"],
        "GIVEN"
    );
}

#[test]
fn the_robot_world_stands_the_truth_and_run_sim_simulates_the_belief() {
    use nxtbal::config::{Config, TemplateKind, NXTWAY_CONFIG_TOML};
    let sets: Vec<String> = [
        "virtual.world=\"robot\"",
        // The belief ...
        "robot.battery_mv=8000.0",
        "gyro.offset_counts=590.0",
        // ... and the truth, apart.
        "virtual.robot.battery_mv=7100.0",
        "virtual.gyro.offset_counts=610.0",
    ]
    .map(String::from)
    .to_vec();
    let config = Config::from_toml_str(NXTWAY_CONFIG_TOML, "the template", &sets).unwrap();
    let mut fw = nxtbal::virtual_brick::Firmware::from_config(&config);
    nxtbal::workflows::world::apply(&mut fw, &config, TemplateKind::Servo, None).unwrap();
    // The battery the standing robot's motors see comes from its plant: the true robot's.
    assert_eq!(fw.battery_mv(), 7100);
    assert_eq!(fw.gyro_params().offset_counts, 610.0);
    assert!(fw.robot_state().is_some(), "the robot stands on the floor");

    // run --sim simulates the belief: the truth changes nothing in it.
    let tmp = robot_folder();
    let run = |extra: &[&str]| {
        let mut j = run_json(
            tmp.path(),
            &[&["run", "--sim", "--duration", "3", "--json"][..], extra].concat(),
        );
        j.as_object_mut().unwrap().remove("out_dir");
        j
    };
    let plain = run(&[]);
    let other_truth = run(&[
        "--set",
        "virtual.robot.body_mass_kg=0.9",
        "--set",
        "virtual.robot.motor_resistance_ohm=4.0",
        "--set",
        "virtual.gyro.noise_std_counts=3.0",
        "--set",
        "virtual.gyro.offset_counts=620.0",
    ]);
    assert_eq!(plain, other_truth);
    // ... while a belief key does.
    let other_belief = run(&["--set", "robot.body_mass_kg=0.9"]);
    assert_ne!(plain, other_belief);
}
