//! `a1leg experiment` and `a1leg identify` end to end on short runs.

use std::path::Path;
use std::process::{Command, ExitStatus, Output};

/// Runs `a1leg experiment ARGS --out OUT`.
fn run_experiment(args: &[&str], out: &Path) -> ExitStatus {
    Command::new(env!("CARGO_BIN_EXE_a1leg"))
        .arg("experiment")
        .args(args)
        .arg("--out")
        .arg(out)
        .status()
        .unwrap()
}

/// Runs `a1leg identify DATA --out OUT`.
fn run_identify(data: &Path, out: &Path) -> Output {
    Command::new(env!("CARGO_BIN_EXE_a1leg"))
        .arg("identify")
        .arg(data)
        .arg("--out")
        .arg(out)
        .output()
        .unwrap()
}

/// `a1leg identify`, which must succeed, and the TOML it wrote.
fn identified(data: &Path, out: &Path) -> toml::Value {
    let o = run_identify(data, out);
    assert!(o.status.success(), "{}", String::from_utf8_lossy(&o.stderr));
    toml::from_str(&std::fs::read_to_string(out).unwrap()).unwrap()
}

#[test]
fn short_experiment_writes_metrics_csv_and_figures() {
    let tmp = tempfile::tempdir().unwrap();
    let dir = tmp.path();
    let status = run_experiment(
        &[
            "--preset",
            "paper",
            "--controller",
            "all",
            "--duration",
            "1.5",
            "--seed",
            "3",
        ],
        dir,
    );
    assert!(status.success());
    let text = std::fs::read_to_string(dir.join("metrics.json")).unwrap();
    let m: serde_json::Value = serde_json::from_str(&text).unwrap();
    assert_eq!(m["preset"], "paper");
    let controllers = m["controllers"].as_object().unwrap();
    for name in [
        "proposed",
        "conventional",
        "composite",
        "proposed_gamma_p_0",
    ] {
        let c = &controllers[name];
        assert!(c.is_object(), "{name} missing");
        // Structure.
        for key in [
            "transient_time_s",
            "transient_time_s_by_threshold",
            "rms_tracking_error_last_2s_rad",
            "max_abs_torque_nm",
            "param_error_initial",
            "param_error_final",
            "param_error_monotone_after_s",
            "sigma_min",
            "against_reference_q_r",
        ] {
            assert!(c.get(key).is_some(), "{name}: no `{key}`");
        }
        let by = c["transient_time_s_by_threshold"].as_object().unwrap();
        assert_eq!(by.len(), 3);
        assert!(
            c["against_reference_q_r"]["transient_time_s_by_threshold"]["0.1"].is_number()
                || c["against_reference_q_r"]["transient_time_s_by_threshold"]["0.1"].is_null()
        );
        // Plausible values: the run completed, torques within the daemon's limit, the leg
        // followed the desired path to within 0.3 rad, the estimates started at nominal
        // (10 to 40 % off the 2022 truth on the identifiable subspace).
        assert_eq!(c["completed"], true, "{name}: {}", c["failure"]);
        let tau = c["max_abs_torque_nm"].as_f64().unwrap();
        assert!(tau > 0.5 && tau <= 20.0, "{name}: max torque {tau}");
        let rms = c["rms_tracking_error_last_2s_rad"].as_f64().unwrap();
        assert!(rms > 0.0 && rms < 0.3, "{name}: rms {rms}");
        let p0 = c["param_error_initial"].as_f64().unwrap();
        assert!(
            p0 > 0.05 && p0 < 0.6,
            "{name}: initial parameter error {p0}"
        );
        let sigma = c["sigma_min"]["median"].as_f64().unwrap();
        assert!(sigma >= 0.0);
    }
    // The conventional law does not use the momentum filters, the ablation equals it in that
    // respect: both keep a finite prediction error statistic anyway.
    for f in [
        "fig3_tracking.png",
        "fig4_masses.png",
        "fig5_convergence.png",
        "timeseries_proposed.csv",
    ] {
        let len = std::fs::metadata(dir.join(f)).map(|m| m.len()).unwrap_or(0);
        assert!(len > 1000, "{f}: {len} bytes");
    }
    let csv = std::fs::read_to_string(dir.join("timeseries_proposed.csv")).unwrap();
    assert_eq!(csv.lines().count(), 1 + 1500);

    // Identification from the recorded run.
    let v = identified(
        &dir.join("timeseries_proposed.csv"),
        &dir.join("identified.toml"),
    );
    // The friction table is usable as the controller's friction configuration.
    let friction: adaptive::config::FrictionFeedForward = v["friction"].clone().try_into().unwrap();
    assert!(
        friction
            .viscous
            .iter()
            .chain(&friction.coulomb)
            .all(|x| x.is_finite() && *x >= 0.0)
    );
    let rank = v["fit"]["rank"].as_integer().unwrap();
    assert!(rank > 10 && rank < 39, "rank {rank}");
    assert!(v["fit"]["relative_residual"].as_float().unwrap() < 0.2);

    // The same run as the daemon records it: identification reads the MCAP recording.
    identify_from_recording_matches_csv(dir, &csv);
}

/// Writes the experiment's samples as a daemon recording (the first ticks before the
/// controller runs, the rest in torque mode), identifies from it and from the CSV rows of
/// the controlled ticks, and compares.
fn identify_from_recording_matches_csv(dir: &Path, csv: &str) {
    use a1legd_api::recording::{McapRecording, TimeBase};
    use leg_loop::telemetry::{ControllerMode, Sample, SupervisorState};
    const CONNECTING: usize = 20;
    let mut lines = csv.lines();
    let header: Vec<&str> = lines.next().unwrap().split(',').collect();
    let col = |name: &str| header.iter().position(|h| *h == name).unwrap();
    let joints = ["hip", "thigh", "calf"];
    let rows: Vec<Vec<f64>> = lines
        .map(|l| l.split(',').map(|x| x.parse().unwrap()).collect())
        .collect();
    let path = dir.join("run.mcap");
    let mut rec = McapRecording::create(&path, TimeBase::identity(), &Default::default()).unwrap();
    for (k, row) in rows.iter().enumerate() {
        let mut s = Sample {
            tick: k as u64,
            time_ns: 5_000_000_000 + k as u64 * 1_000_000,
            state: if k < CONNECTING {
                SupervisorState::Connecting
            } else {
                SupervisorState::Run
            },
            mode: ControllerMode::Proposed,
            fresh_state: true,
            ..Sample::default()
        };
        for (j, name) in joints.iter().enumerate() {
            s.q[j] = row[col(&format!("q_meas_{name}"))];
            s.dq[j] = row[col(&format!("dq_meas_{name}"))];
            s.dq_est[j] = row[col(&format!("dq_est_{name}"))];
            s.tau_cmd[j] = row[col(&format!("tau_{name}"))];
        }
        rec.write_sample(&s, 0, 0).unwrap();
    }
    rec.finish().unwrap();
    let trimmed: Vec<&str> = csv
        .lines()
        .take(1)
        .chain(csv.lines().skip(1 + CONNECTING))
        .collect();
    let trimmed_csv = dir.join("controlled.csv");
    std::fs::write(&trimmed_csv, trimmed.join("\n")).unwrap();
    let from_mcap = identified(&path, &dir.join("from_mcap.toml"));
    let from_csv = identified(&trimmed_csv, &dir.join("from_csv.toml"));
    assert_eq!(from_mcap["fit"]["rows"], from_csv["fit"]["rows"]);
    assert_eq!(from_mcap["fit"]["rank"], from_csv["fit"]["rank"]);
    for key in ["viscous", "coulomb"] {
        let a = from_mcap["friction"][key].as_array().unwrap();
        let b = from_csv["friction"][key].as_array().unwrap();
        for (x, y) in a.iter().zip(b) {
            let (x, y) = (x.as_float().unwrap(), y.as_float().unwrap());
            // The recording carries the commanded torque, identification applies the wire's
            // 1/256 N m rounding to it.
            assert!((x - y).abs() <= 2e-3 + 0.02 * y.abs(), "{key}: {x} vs {y}");
        }
    }

    // A recording without a long enough controlled run is refused with the reason.
    let short = dir.join("short.mcap");
    let mut rec = McapRecording::create(&short, TimeBase::identity(), &Default::default()).unwrap();
    for k in 0..500u64 {
        let s = Sample {
            tick: k,
            time_ns: k * 1_000_000,
            state: SupervisorState::Run,
            // Every 50th state is stale: no run reaches 100 ticks.
            fresh_state: k % 50 != 0,
            ..Sample::default()
        };
        rec.write_sample(&s, 0, 0).unwrap();
    }
    rec.finish().unwrap();
    let o = run_identify(&short, &dir.join("short.toml"));
    assert!(!o.status.success());
    let err = String::from_utf8_lossy(&o.stderr);
    assert!(
        err.contains("longest run") && err.contains("49 samples"),
        "{err}"
    );
}

#[test]
fn bad_arguments_are_reported() {
    let tmp = tempfile::tempdir().unwrap();
    let dir = tmp.path().join("out");
    let out = Command::new(env!("CARGO_BIN_EXE_a1leg"))
        .args(["experiment", "--duration=-1", "--out"])
        .arg(&dir)
        .output()
        .unwrap();
    assert_eq!(out.status.code(), Some(2));
    assert!(String::from_utf8_lossy(&out.stderr).contains("--duration"));
    let cfg = tmp.path().join("bad.toml");
    std::fs::write(&cfg, "mode = \"proposed\"\nlamda = 3\n").unwrap();
    let out = Command::new(env!("CARGO_BIN_EXE_a1leg"))
        .args(["experiment", "--duration", "1", "--config"])
        .arg(&cfg)
        .arg("--out")
        .arg(&dir)
        .output()
        .unwrap();
    assert_eq!(out.status.code(), Some(2));
    assert!(String::from_utf8_lossy(&out.stderr).contains("controller config"));
    let out = Command::new(env!("CARGO_BIN_EXE_a1leg"))
        .args(["identify", "/nonexistent/run.csv", "--out"])
        .arg(dir.join("x.toml"))
        .output()
        .unwrap();
    assert_eq!(out.status.code(), Some(2));
    assert!(String::from_utf8_lossy(&out.stderr).contains("/nonexistent/run.csv"));
}

/// On the tuned preset's run the friction identified from the recorded samples matches the
/// emulated truth (the plant's viscous and dry friction per joint).
#[test]
fn identified_friction_matches_the_truth() {
    let tmp = tempfile::tempdir().unwrap();
    let dir = tmp.path();
    let status = run_experiment(
        &[
            "--preset",
            "tuned",
            "--controller",
            "proposed",
            "--duration",
            "6",
        ],
        dir,
    );
    assert!(status.success());
    let v = identified(
        &dir.join("timeseries_proposed.csv"),
        &dir.join("identified.toml"),
    );
    let truth = leg_plant::Truth::a1_2022();
    for (key, want) in [("viscous", truth.viscous), ("coulomb", truth.coulomb)] {
        let got: Vec<f64> = v["friction"][key]
            .as_array()
            .unwrap()
            .iter()
            .map(|x| x.as_float().unwrap())
            .collect();
        for (j, (g, w)) in got.iter().zip(want).enumerate() {
            assert!(
                (g - w).abs() <= 0.05 * w,
                "{key}[{j}]: identified {g}, truth {w}"
            );
        }
    }
}

/// Runs `a1leg experiment ARGS --out OUT`, which must succeed, quietly.
fn experiment_ok(args: &[&str], out: &Path) {
    let o = Command::new(env!("CARGO_BIN_EXE_a1leg"))
        .arg("experiment")
        .args(args)
        .arg("--out")
        .arg(out)
        .output()
        .unwrap();
    assert!(o.status.success(), "{}", String::from_utf8_lossy(&o.stderr));
}

/// The files of a directory (not its subdirectories), by name.
fn files(dir: &Path) -> Vec<String> {
    let mut names: Vec<String> = std::fs::read_dir(dir)
        .unwrap()
        .map(|e| e.unwrap())
        .filter(|e| e.file_type().unwrap().is_file())
        .map(|e| e.file_name().into_string().unwrap())
        .collect();
    names.sort();
    names
}

fn json(path: &Path) -> serde_json::Value {
    serde_json::from_str(&std::fs::read_to_string(path).unwrap()).unwrap()
}

/// The runs are independent and deterministic: one thread or two give the same bytes, and
/// the wall-clock figures stay out of metrics.json.
#[test]
fn jobs_do_not_change_the_outputs() {
    let tmp = tempfile::tempdir().unwrap();
    let plan = [
        "--preset",
        "tuned",
        "--controller",
        "all",
        "--sweep",
        "gains",
        "--duration",
        "0.3",
    ];
    let (one, two) = (tmp.path().join("one"), tmp.path().join("two"));
    experiment_ok(&[&plan[..], &["--jobs", "1"]].concat(), &one);
    experiment_ok(&[&plan[..], &["--jobs", "2"]].concat(), &two);
    let names = files(&one);
    assert_eq!(names, files(&two));
    let csvs = names.iter().filter(|n| n.ends_with(".csv")).count();
    assert_eq!(csvs, 6, "{names:?}");
    for name in names.iter().filter(|n| *n != "timing.json") {
        let (a, b) = (
            std::fs::read(one.join(name)).unwrap(),
            std::fs::read(two.join(name)).unwrap(),
        );
        assert!(a == b, "{name} differs between --jobs 1 and --jobs 2");
    }
    assert!(
        !std::fs::read_to_string(one.join("metrics.json"))
            .unwrap()
            .contains("wall")
    );
    for (dir, jobs) in [(&one, 1), (&two, 2)] {
        let t = json(&dir.join("timing.json"));
        assert_eq!(t["jobs"], jobs);
        assert_eq!(t["runs"].as_array().unwrap().len(), 6);
        assert!(t["simulated_s"].as_f64().unwrap() >= 6.0 * 0.3);
        assert!(t["simulated_s_per_wall_s"].is_number());
    }
}

/// `--seeds 1..2` writes each seed's outputs as a `--seed N` run writes them, and the table
/// of the smallest and largest value over the two.
#[test]
fn seeds_range_writes_each_seed_and_the_spread() {
    use a1leg::cli::experiment::seeds::{SEED_KEYS, seed_figures, spread, value_cell};
    let tmp = tempfile::tempdir().unwrap();
    let plan = ["--controller", "all", "--duration", "0.3"];
    let both = tmp.path().join("both");
    experiment_ok(&[&plan[..], &["--seeds", "1..2"]].concat(), &both);
    let mut figures = Vec::new();
    for seed in ["1", "2"] {
        let single = tmp.path().join(format!("single-{seed}"));
        experiment_ok(&[&plan[..], &["--seed", seed]].concat(), &single);
        let dir = both.join(format!("seed-{seed}"));
        // The same files, timing.json aside (one per command, in OUT).
        let mut want = files(&single);
        want.retain(|n| n != "timing.json");
        assert_eq!(files(&dir), want);
        for name in want
            .iter()
            .filter(|n| n.ends_with(".json") || n.ends_with(".csv"))
        {
            assert!(
                std::fs::read(dir.join(name)).unwrap() == std::fs::read(single.join(name)).unwrap(),
                "seed {seed}: {name} differs from the --seed {seed} run"
            );
        }
        assert!(!single.join("seeds.json").exists());
        figures.push(seed_figures(&json(&single.join("metrics.json"))));
    }
    let table = json(&both.join("seeds.json"));
    assert_eq!(table["seeds"], serde_json::json!([1, 2]));
    assert_eq!(table["preset"], "tuned");
    let markdown = std::fs::read_to_string(both.join("seeds.md")).unwrap();
    assert!(
        markdown.contains("Over 2 sensor-noise seeds (1..2)"),
        "{markdown}"
    );
    for (k, key) in SEED_KEYS.iter().enumerate() {
        let values: Vec<Option<f64>> = figures.iter().map(|f| f[k]).collect();
        let present: Vec<f64> = values.iter().flatten().copied().collect();
        let range = &table["range"][key];
        assert_eq!(
            range["min"].as_f64(),
            present.iter().copied().reduce(f64::min),
            "{key}"
        );
        assert_eq!(
            range["max"].as_f64(),
            present.iter().copied().reduce(f64::max),
            "{key}"
        );
        for (row, v) in table["per_seed"].as_array().unwrap().iter().zip(&values) {
            assert_eq!(row[key].as_f64(), *v, "{key}");
        }
    }
    // The RMS and the ratio always exist on these runs; their cells are in the table.
    let rms: Vec<Option<f64>> = figures.iter().map(|f| f[2]).collect();
    let ratio: Vec<Option<f64>> = figures.iter().map(|f| f[3]).collect();
    assert!(rms.iter().chain(&ratio).all(Option::is_some));
    for cell in [value_cell(&spread(&rms)), value_cell(&spread(&ratio))] {
        assert!(
            markdown.contains(&format!("| {cell} |")),
            "{cell}: {markdown}"
        );
    }
    assert!(markdown.contains("| tuned |"), "{markdown}");
}

/// A bad `--seeds` is refused before anything runs, with the option named and the reason.
#[test]
fn bad_seeds_are_refused_naming_the_option() {
    let tmp = tempfile::tempdir().unwrap();
    let out = tmp.path().join("out");
    for (seeds, reason) in [
        ("5..2", "empty"),
        ("x", "`x` is not a seed"),
        ("", "no seeds"),
        ("1,,3", "empty item"),
        ("1..1001", "more than 1000 seeds"),
        ("0..18446744073709551615", "more than 1000 seeds"),
        ("1,3,1", "seed 1 appears twice"),
    ] {
        let o = Command::new(env!("CARGO_BIN_EXE_a1leg"))
            .args(["experiment", "--duration", "0.3", "--seeds", seeds, "--out"])
            .arg(&out)
            .output()
            .unwrap();
        let err = String::from_utf8_lossy(&o.stderr);
        assert_eq!(o.status.code(), Some(2), "--seeds {seeds:?}: {err}");
        assert!(
            err.contains("--seeds") && err.contains(reason),
            "--seeds {seeds:?}: {err}"
        );
    }
    let o = Command::new(env!("CARGO_BIN_EXE_a1leg"))
        .args(["experiment", "--seed", "3", "--seeds", "1..2", "--out"])
        .arg(&out)
        .output()
        .unwrap();
    let err = String::from_utf8_lossy(&o.stderr);
    assert_eq!(o.status.code(), Some(2), "{err}");
    assert!(
        err.contains("--seeds") && err.contains("--seed <SEED>"),
        "{err}"
    );
    assert!(!out.exists(), "nothing may run on a bad --seeds");
}

#[test]
fn legs_run_the_experiment_on_each_leg_with_its_own_model() {
    let tmp = tempfile::tempdir().unwrap();
    let out = tmp.path().join("legs");
    experiment_ok(
        &[
            "--controller",
            "proposed",
            "--duration",
            "1.5",
            "--legs",
            "FR,RL",
        ],
        &out,
    );
    for leg in ["FR", "RL"] {
        assert!(out.join(leg).join("metrics.json").is_file(), "{leg}");
    }
    assert!(!out.join("FL").exists() && !out.join("metrics.json").exists());
    let table = json(&out.join("legs.json"));
    let rows = table["per_leg"].as_array().unwrap();
    assert_eq!(rows.len(), 2);
    assert_eq!(
        (rows[0]["leg"].as_str(), rows[1]["leg"].as_str()),
        (Some("FR"), Some("RL"))
    );
    // Each leg is its own chain: RL (rear, left: mirrored) does not track exactly as FR.
    let rms = |leg: &str| {
        json(&out.join(leg).join("metrics.json"))["controllers"]["proposed"]
            ["rms_tracking_error_last_2s_rad"]
            .as_f64()
            .unwrap()
    };
    assert!(rms("FR") > 0.0 && rms("RL") > 0.0);
    assert_ne!(rms("FR"), rms("RL"));
    let md = std::fs::read_to_string(out.join("legs.md")).unwrap();
    assert!(md.contains("| FR |") && md.contains("| RL |"), "{md}");
    // A leg name that is not one is refused, naming it.
    let o = Command::new(env!("CARGO_BIN_EXE_a1leg"))
        .args(["experiment", "--legs", "FR,XX", "--out"])
        .arg(tmp.path().join("bad"))
        .output()
        .unwrap();
    assert!(!o.status.success());
    assert!(String::from_utf8_lossy(&o.stderr).contains("XX"));
}

/// The proposed law's figures of one run's metrics.json: (RMS of the last 2 s, parameter
/// error end / start, whether the error stopped growing within the first half).
fn proposed_figures(dir: &Path) -> (f64, f64, bool) {
    let m: serde_json::Value =
        serde_json::from_str(&std::fs::read_to_string(dir.join("metrics.json")).unwrap()).unwrap();
    let p = &m["controllers"]["proposed"];
    assert_eq!(p["completed"], true, "{p:#}");
    let ratio =
        p["param_error_final"].as_f64().unwrap() / p["param_error_initial"].as_f64().unwrap();
    let settled = p["param_error_monotone_after_s"]
        .as_f64()
        .is_some_and(|t| t < 0.5 * m["scenario"]["duration_s"].as_f64().unwrap());
    (
        p["rms_tracking_error_last_2s_rad"].as_f64().unwrap(),
        ratio,
        settled,
    )
}

/// At a real A1's joint-velocity noise (the default truth: 0.1 rad/s, 2 ms lag) and a fixed
/// seed, the estimates stay bounded and keep improving with the loop's Kalman estimate, and
/// the same law fed the raw report drifts: the estimator is what keeps them.
#[test]
fn estimates_stay_bounded_under_realistic_velocity_noise_with_the_kalman_estimate() {
    let tmp = tempfile::tempdir().unwrap();
    let run = |name: &str, extra: &[&str]| {
        let dir = tmp.path().join(name);
        let mut args = vec![
            "--preset",
            "tuned",
            "--controller",
            "proposed",
            "--duration",
            "12",
        ];
        args.extend_from_slice(extra);
        assert!(run_experiment(&args, &dir).success());
        proposed_figures(&dir)
    };
    let (rms, ratio, settled) = run("kalman", &[]);
    assert!(ratio < 0.5, "parameter error end/start {ratio}");
    assert!(settled, "the parameter error still grows");
    assert!(rms < 0.004, "RMS {rms} rad");
    let raw_config = tmp.path().join("raw.toml");
    std::fs::write(&raw_config, "[robot]\n[estimation]\nvelocity = \"raw\"\n").unwrap();
    let raw = raw_config.to_str().unwrap();
    let (raw_rms, raw_ratio, _) = run("raw", &["--daemon-config", raw]);
    assert!(
        raw_ratio > ratio + 0.2,
        "raw {raw_ratio} against kalman {ratio}"
    );
    assert!(
        raw_rms > 3.0 * rms,
        "raw RMS {raw_rms} against kalman {rms}"
    );
}
