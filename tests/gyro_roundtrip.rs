//! Gyro noise that round-trips: `gyro-idle` on the in-process virtual brick finds the noise the
//! brick's gyro was given (before its ADC rounded it), the drift and the offset, and stores that
//! noise with `--write-config`. The truths are set here with `--set`; the measurement never reads
//! them (the `truth` the CLI prints beside it is checked against what this test set).

mod common;
use common::{nxtbal_in, run_json};

/// Readings and their spacing: 100 s on the brick's simulated clock.
const SAMPLES: usize = 20_000;
const PERIOD_MS: f64 = 5.0;
/// The drift every identified case uses: 2.5 counts over the record, so the mean crosses whole
/// counts and even a noise of 0.1 count shows in how wide each changeover is.
const DRIFT_COUNTS_PER_MIN: f64 = 1.5;

/// `gyro-idle --brick sim --json` from an empty folder with the gyro `[virtual.gyro]` given.
fn gyro_idle(
    dir: &std::path::Path,
    offset: f64,
    noise: f64,
    drift: f64,
    samples: usize,
    extra: &[&str],
) -> serde_json::Value {
    gyro_idle_at(dir, offset, noise, drift, samples, PERIOD_MS, extra)
}

/// As [`gyro_idle`], `period_ms` apart.
fn gyro_idle_at(
    dir: &std::path::Path,
    offset: f64,
    noise: f64,
    drift: f64,
    samples: usize,
    period_ms: f64,
    extra: &[&str],
) -> serde_json::Value {
    let sets = [
        format!("virtual.gyro.offset_counts={offset}"),
        format!("virtual.gyro.noise_std_counts={noise}"),
        format!("virtual.gyro.drift_counts_per_min={drift}"),
    ];
    let samples = samples.to_string();
    let period = period_ms.to_string();
    let mut args = vec![
        "gyro-idle",
        "--brick",
        "sim",
        "--json",
        "--quiet",
        "--samples",
        &samples,
        "--period-ms",
        &period,
        "--out",
        "out",
    ];
    for s in &sets {
        args.extend(["--set", s]);
    }
    args.extend(extra);
    run_json(dir, &args)
}

fn config_drift(path: &std::path::Path) -> Option<f64> {
    nxtbal::config::Config::load(path, &[])
        .unwrap()
        .gyro
        .and_then(|g| g.drift_counts_per_min)
}

fn num(j: &serde_json::Value, key: &str) -> f64 {
    j[key]
        .as_f64()
        .unwrap_or_else(|| panic!("{key} missing: {j}"))
}

#[test]
fn gyro_idle_measures_the_noise_under_the_rounding() {
    let n = SAMPLES as f64;
    let span_s = (n - 1.0) * PERIOD_MS / 1000.0;
    let mut seen = Vec::new();
    for offset in [599.6, 600.25] {
        for noise in [0.1, 0.2, 0.5, 1.0, 2.0] {
            let dir = tempfile::tempdir().unwrap();
            let j = gyro_idle(
                dir.path(),
                offset,
                noise,
                DRIFT_COUNTS_PER_MIN,
                SAMPLES,
                &[],
            );
            let case = format!("offset {offset}, noise {noise}: {j}");
            // The truth beside the measurement is the gyro this test set.
            let truth = &j["truth"];
            assert_eq!(num(truth, "noise_std_counts"), noise, "{case}");
            assert_eq!(
                num(truth, "drift_counts_per_min"),
                DRIFT_COUNTS_PER_MIN,
                "{case}"
            );
            let start_s = num(truth, "start_s");
            assert!((0.0..1.0).contains(&start_s), "{case}");
            let offset_at_start = offset + DRIFT_COUNTS_PER_MIN * start_s / 60.0;
            assert!(
                (num(truth, "offset_counts_at_start") - offset_at_start).abs() < 1e-9,
                "{case}"
            );

            assert_eq!(j["samples"], SAMPLES, "{case}");
            assert_eq!(j["noise_std_is_upper_bound"], false, "{case}");
            assert!(j["warnings"].as_array().unwrap().is_empty(), "{case}");
            let measured = num(&j, "noise_std_counts");
            assert!((measured - noise).abs() < 0.1 * noise, "{case}");
            // The readings' own spread has the rounding in it: √(s² + 1/12) or so.
            let quantized = num(&j, "quantized_noise_std_counts");
            let expected = (noise * noise + 1.0 / 12.0).sqrt();
            assert!((quantized - expected).abs() < 0.1 * expected, "{case}");

            // Drift and offset: a least-squares line through the readings, whose noise is at
            // most sigma = √(s² + 1/12), has slope SE sigma √(12/n) / T and start-value SE
            // 2 sigma / √n (a line over [0, T] read at t = 0); the maximum-likelihood fit is no
            // less precise. Four standard errors, plus the truth's own timing (the record's
            // start is known to within a command's 2 ms latency: 5e-5 count at this drift).
            let sigma = expected;
            let drift_tol = 4.0 * 60.0 * sigma * (12.0 / n).sqrt() / span_s;
            let offset_tol = 4.0 * 2.0 * sigma / n.sqrt() + 1e-3;
            let drift = num(&j, "drift_counts_per_min");
            assert!(
                (drift - DRIFT_COUNTS_PER_MIN).abs() < drift_tol,
                "drift off by more than {drift_tol}: {case}"
            );
            // The fit's own standard error is no larger than the least-squares one, and covers.
            assert_eq!(j["drift_is_uncertain"], false, "{case}");
            let drift_se = num(&j, "drift_std_error_counts_per_min");
            assert!(drift_se > 0.0 && 4.0 * drift_se < 1.1 * drift_tol, "{case}");
            assert!(
                (drift - DRIFT_COUNTS_PER_MIN).abs() < 4.0 * drift_se,
                "drift off by more than 4 of its standard errors: {case}"
            );
            let start = num(&j, "offset_counts_at_start");
            assert!(
                (start - offset_at_start).abs() < offset_tol,
                "offset off by more than {offset_tol}: {case}"
            );
            seen.push(format!(
                "offset {offset} noise {noise}: {measured:.4} (readings {quantized:.4}), drift \
                 {drift:.4}, start {start:.4} vs {offset_at_start:.4}"
            ));
        }
    }
    eprintln!("{}", seen.join("\n"));
}

/// The default virtual gyro (set here, not read from the embedded config): 599.6 counts,
/// 0.2 count of noise, 1 count/min.
const DEFAULT_GYRO: (f64, f64, f64) = (599.6, 0.2, 1.0);

#[test]
fn the_default_record_flags_a_drift_it_cannot_determine() {
    // 513 readings 20 ms apart: the mean moves 0.17 count, the readings are 599 and 600, and the
    // record tells drift / noise but neither. The drift must be flagged with a range that covers
    // the truth (or, if a stray 598 or 601 measured the noise, be within 4 standard errors).
    let (offset, noise, drift) = DEFAULT_GYRO;
    let mut seen = Vec::new();
    for seed in 1..=4 {
        let dir = tempfile::tempdir().unwrap();
        let seed_set = format!("virtual.seed={seed}");
        let j = gyro_idle_at(
            dir.path(),
            offset,
            noise,
            drift,
            513,
            20.0,
            &["--set", &seed_set],
        );
        let case = format!("seed {seed}: {j}");
        assert_eq!(num(&j["truth"], "drift_counts_per_min"), drift, "{case}");
        let measured = num(&j, "drift_counts_per_min");
        let se = num(&j, "drift_std_error_counts_per_min");
        if j["drift_is_uncertain"] == true {
            assert_eq!(j["noise_std_is_upper_bound"], true, "{case}");
            let [lo, hi] = [0, 1].map(|i| j["drift_range_counts_per_min"][i].as_f64().unwrap());
            assert!(lo < drift && drift < hi, "range misses the truth: {case}");
            assert!(lo <= measured && measured <= hi, "{case}");
            // drift / noise (5 per minute) is what the record tells, to its error.
            let ratio = num(&j, "drift_over_noise_per_min");
            let ratio_se = num(&j, "drift_over_noise_std_error_per_min");
            assert!((ratio - drift / noise).abs() < 3.0 * ratio_se, "{case}");
            let suggested = j["suggested_samples"].as_u64().unwrap();
            assert!((1000..20_000).contains(&suggested), "{case}");
            let warned = j["warnings"].as_array().unwrap().iter().any(|w| {
                let w = w.as_str().unwrap();
                w.contains("cannot determine the drift")
                    && w.contains(&format!("--samples {suggested}"))
            });
            assert!(warned, "{case}");
        } else {
            assert!((measured - drift).abs() < 4.0 * se, "{case}");
        }
        seen.push(format!(
            "seed {seed}: drift {measured:.3} ± {se:.3}, uncertain {}, range {}",
            j["drift_is_uncertain"], j["drift_range_counts_per_min"]
        ));
    }
    // At least one of the four is flagged (all four are, with the brick's generator).
    assert!(
        seen.iter().any(|l| l.contains("uncertain true")),
        "{seen:?}"
    );
    eprintln!("{}", seen.join("\n"));
}

#[test]
fn a_minute_of_readings_determines_the_drift() {
    // 3000 readings 20 ms apart: the mean crosses 599.5 → 600.5 ... once, and the changeover's
    // width tells the noise, so the drift is determined, within 4 standard errors.
    let (offset, noise, drift) = DEFAULT_GYRO;
    for seed in 1..=4 {
        let dir = tempfile::tempdir().unwrap();
        let seed_set = format!("virtual.seed={seed}");
        let j = gyro_idle_at(
            dir.path(),
            offset,
            noise,
            drift,
            3000,
            20.0,
            &["--set", &seed_set],
        );
        let case = format!("seed {seed}: {j}");
        assert_eq!(j["drift_is_uncertain"], false, "{case}");
        assert_eq!(j["noise_std_is_upper_bound"], false, "{case}");
        assert!(j["suggested_samples"].is_null(), "{case}");
        let measured = num(&j, "drift_counts_per_min");
        let se = num(&j, "drift_std_error_counts_per_min");
        assert!(se > 0.0 && se < 0.05, "{case}");
        assert!((measured - drift).abs() < 4.0 * se, "{case}");
        let [lo, hi] = [0, 1].map(|i| j["drift_range_counts_per_min"][i].as_f64().unwrap());
        assert!((hi - lo - 3.92 * se).abs() < 1e-9, "{case}");
        assert!((num(&j, "noise_std_counts") - noise).abs() < 0.03, "{case}");
    }
}

#[test]
fn write_config_keeps_the_files_drift_when_the_record_cannot_determine_it() {
    let dir = tempfile::tempdir().unwrap();
    let (offset, noise, drift) = DEFAULT_GYRO;
    let sets = [
        format!("virtual.gyro.offset_counts={offset}"),
        format!("virtual.gyro.noise_std_counts={noise}"),
        format!("virtual.gyro.drift_counts_per_min={drift}"),
        "virtual.seed=1".to_string(),
    ];
    let mut args = vec![
        "gyro-idle",
        "--brick",
        "sim",
        "--quiet",
        "--out",
        "out",
        "--write-config",
        "robot.toml",
    ];
    for s in &sets {
        args.extend(["--set", s]);
    }
    let out = nxtbal_in(dir.path())
        .args(&args)
        .assert()
        .success()
        .get_output()
        .clone();
    let stdout = String::from_utf8(out.stdout).unwrap();
    let stderr = String::from_utf8(out.stderr).unwrap();
    assert!(
        stderr.contains("cannot determine the drift") && stderr.contains("--samples"),
        "{stderr}"
    );
    assert!(
        stdout
            .lines()
            .any(|l| l.starts_with("drift error") && l.contains("UNCERTAIN")),
        "{stdout}"
    );
    assert!(
        stdout.contains("not drift_counts_per_min") && stdout.contains("the file's is kept"),
        "{stdout}"
    );
    // The file came from the template, whose [gyro] drift is commented out: it still is.
    let config = nxtbal::config::Config::load(&dir.path().join("robot.toml"), &[]).unwrap();
    let gyro = config.gyro.expect("[gyro] written");
    assert_eq!(gyro.drift_counts_per_min, None, "{stdout}");
    // The noise's upper bound is stored (above the truth), and an EMA weight.
    let stored = gyro.noise_std_counts.unwrap();
    assert!(stored > noise && stored < 0.35, "{stored}");
    assert!(config.deploy.gyro_ema_weight > 0.0);
}

#[test]
fn a_noise_the_rounding_hides_is_reported_as_an_upper_bound() {
    // A tenth of a count around a whole count, no drift: every reading is 600 (another value has
    // probability 2 Q(5) ≈ 6e-7 a reading), so nothing tells 0.1 from 0.01 or from none.
    let dir = tempfile::tempdir().unwrap();
    let j = gyro_idle(dir.path(), 600.0, 0.1, 0.0, 2000, &[]);
    assert_eq!(j["noise_std_is_upper_bound"], true, "{j}");
    let warnings = j["warnings"].as_array().unwrap();
    assert!(
        warnings
            .iter()
            .any(|w| w.as_str().unwrap().contains("upper bound")),
        "{j}"
    );
    // The 95 % bound covers the truth; for 2000 equal readings it is about 0.15 count
    // (2000 · 2 Q(0.5 / s) = 1.92).
    let bound = num(&j, "noise_std_counts");
    assert!((0.1..0.2).contains(&bound), "{j}");
    assert_eq!(num(&j, "quantized_noise_std_counts"), 0.0, "{j}");
    // Nor the drift: all it says is that the mean stayed within the one count, so the range is
    // what that allows (finite, about ±(1 + 4 · 0.15) / 10 s).
    assert_eq!(j["drift_is_uncertain"], true, "{j}");
    let [lo, hi] = [0, 1].map(|i| j["drift_range_counts_per_min"][i].as_f64().unwrap());
    assert!(lo < 0.0 && 0.0 < hi && hi < 20.0, "{j}");
    assert!(
        (num(&j, "offset_counts_at_start") - 600.0).abs() < 0.5,
        "{j}"
    );
    // The text says so too, and which noise is which.
    let out = nxtbal_in(dir.path())
        .args([
            "gyro-idle",
            "--brick",
            "sim",
            "--samples",
            "2000",
            "--period-ms",
            "5",
            "--set",
            "virtual.gyro.offset_counts=600",
            "--set",
            "virtual.gyro.noise_std_counts=0.1",
            "--set",
            "virtual.gyro.drift_counts_per_min=0",
            "--out",
            "text",
        ])
        .assert()
        .success()
        .get_output()
        .clone();
    let stdout = String::from_utf8(out.stdout).unwrap();
    let stderr = String::from_utf8(out.stderr).unwrap();
    assert!(stderr.contains("upper bound"), "{stderr}");
    assert!(
        stdout.contains("an upper bound on the signal's before the rounding")
            && stdout.contains("the readings' own spread"),
        "{stdout}"
    );
    assert!(
        stdout
            .lines()
            .any(|l| l.starts_with("truth") && l.contains("noise 0.1 counts")),
        "{stdout}"
    );
}

#[test]
fn write_config_stores_the_underlying_noise() {
    let dir = tempfile::tempdir().unwrap();
    let j = gyro_idle(
        dir.path(),
        599.6,
        0.2,
        DRIFT_COUNTS_PER_MIN,
        SAMPLES,
        &["--write-config", "robot.toml"],
    );
    let config = nxtbal::config::Config::load(&dir.path().join("robot.toml"), &[]).unwrap();
    let stored = config
        .gyro
        .and_then(|g| g.noise_std_counts)
        .expect("[gyro] noise_std_counts written");
    // What is stored is the printed figure to 3 decimals: the noise before rounding (0.2), not
    // the readings' spread (√(0.04 + 1/12) ≈ 0.35).
    assert_eq!(
        stored,
        (num(&j, "noise_std_counts") * 1000.0).round() / 1000.0,
        "{j}"
    );
    assert!((stored - 0.2).abs() < 0.02, "{stored}: {j}");
    // The drift is determined by this record, so it is stored too.
    assert_eq!(j["drift_is_uncertain"], false, "{j}");
    let stored_drift = config_drift(&dir.path().join("robot.toml"));
    assert_eq!(
        stored_drift,
        Some((num(&j, "drift_counts_per_min") * 1000.0).round() / 1000.0),
        "{j}"
    );
    assert!(num(&j, "quantized_noise_std_counts") > 0.3, "{j}");
}

#[test]
fn calibrate_shows_the_truth_in_process_and_no_brick_served_over_tcp_does() {
    let dir = tempfile::tempdir().unwrap();
    let j = run_json(dir.path(), &["calibrate", "--brick", "sim", "--json"]);
    let truth = &j["truth"];
    // The embedded config's [virtual.gyro]: 599.6 counts drifting 1 count/min.
    assert_eq!(num(truth, "noise_std_counts"), 0.2, "{j}");
    let at_s = num(truth, "at_s");
    assert!(at_s > 0.0 && at_s < 10.0, "{j}");
    assert!(
        (num(truth, "offset_counts") - (599.6 + at_s / 60.0)).abs() < 1e-9,
        "{j}"
    );
    assert!(
        (num(&j, "offset_counts") - num(truth, "offset_counts")).abs() < 0.5,
        "{j}"
    );

    let (_server, addr) = common::serve_virtual_brick();
    let brick = format!("tcp:{addr}");
    let j = run_json(dir.path(), &["calibrate", "--brick", &brick, "--json"]);
    assert!(j.get("truth").is_none(), "{j}");
    let j = run_json(
        dir.path(),
        &[
            "gyro-idle",
            "--brick",
            &brick,
            "--json",
            "--samples",
            "20",
            "--period-ms",
            "5",
            "--out",
            "tcp",
        ],
    );
    assert!(
        j.get("truth").is_none() && j["noise_std_counts"].is_number(),
        "{j}"
    );
}
