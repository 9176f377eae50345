//! `a1leg plot` on a recording made by the Recorder from synthetic samples: the PNG files
//! exist, are well-formed PNGs of the expected size with real content, and bad input is
//! refused naming the file.

use a1legd::recorder::{Recorder, RecorderConfig};
use leg_loop::telemetry::{self, ControllerMode, Event, EventKind, FaultReason, Sample};
use std::path::{Path, PathBuf};
use std::process::{Command, Output};

fn synthetic(k: u64) -> Sample {
    let t = k as f64 * 1e-3;
    let mut s = Sample {
        tick: k,
        time_ns: 1_000_000_000 + k * 1_000_000,
        mode: ControllerMode::Proposed,
        estimates_len: 12,
        prediction_error_norm: (-t).exp() + 1e-3,
        sigma_min: 0.1 + 0.05 * (t * 3.0).sin().abs(),
        wake_latency_ns: 2_000 + (k * 37) % 900,
        compute_ns: 30_000 + (k * 11) % 500,
        ..Sample::default()
    };
    for j in 0..3 {
        let phase = j as f64;
        s.q_r[j] = 0.5 * (std::f64::consts::TAU * 0.8 * t + phase).sin();
        s.q_d[j] = 0.95 * s.q_r[j];
        s.q[j] = s.q_d[j] + 0.02 * (-(t * 2.0)).exp() * (t * 20.0).sin();
        s.tau_cmd[j] = 5.0 * (std::f64::consts::TAU * 0.8 * t + phase).cos();
        s.tau_raw[j] = s.tau_cmd[j] * 1.05;
        s.tau_est[j] = s.tau_cmd[j] * 0.97;
        s.temperature[j] = 30.0 + 10.0 * j as f64 + t;
    }
    for i in 0..12 {
        s.estimates[i] = (i as f64 + 1.0) * (1.0 - (-t * (i as f64 + 1.0) * 0.3).exp());
    }
    s
}

/// A recording in `dir` of what `push` hands the loop's rings.
fn record_with(dir: &Path, push: impl FnOnce(&mut telemetry::RtTelemetry)) -> PathBuf {
    let (mut rt, consumer, _events) = telemetry::channel(8192, 16);
    let recorder = Recorder::start(
        RecorderConfig {
            dir: Some(dir.to_path_buf()),
            ..RecorderConfig::default()
        },
        consumer,
    )
    .unwrap();
    push(&mut rt);
    recorder.stop().unwrap().unwrap().path
}

fn record(dir: &Path, samples: u64) -> PathBuf {
    record_with(dir, |rt| record_one_leg(rt, samples))
}

fn record_one_leg(rt: &mut telemetry::RtTelemetry, samples: u64) {
    assert!(rt.push_event(Event::new(
        0,
        1_000_000_000,
        EventKind::Started,
        "SCHED_FIFO"
    )));
    for k in 0..samples {
        assert!(rt.push_sample(synthetic(k)));
    }
    assert!(rt.push_event(Event::new(
        samples - 1,
        1_000_000_000 + (samples - 1) * 1_000_000,
        EventKind::Fault {
            reason: FaultReason::PositionBand
        },
        "calf left its band",
    )));
}

fn a1leg_plot(recording: &Path, out: &Path) -> Output {
    Command::new(env!("CARGO_BIN_EXE_a1leg"))
        .arg("plot")
        .arg(recording)
        .arg("--out")
        .arg(out)
        .output()
        .unwrap()
}

/// Checks the PNG structure: signature, IHDR first with the size, chunk CRCs, IDAT data,
/// IEND last. Returns (width, height, bytes of image data).
fn check_png(path: &Path) -> (u32, u32, usize) {
    let bytes = std::fs::read(path).unwrap();
    assert_eq!(&bytes[..8], b"\x89PNG\r\n\x1a\n", "{}", path.display());
    let mut at = 8;
    let mut chunks = Vec::new();
    let (mut width, mut height, mut idat) = (0, 0, 0);
    while at < bytes.len() {
        let len = u32::from_be_bytes(bytes[at..at + 4].try_into().unwrap()) as usize;
        let kind = &bytes[at + 4..at + 8];
        let data = &bytes[at + 8..at + 8 + len];
        let crc = u32::from_be_bytes(bytes[at + 8 + len..at + 12 + len].try_into().unwrap());
        assert_eq!(
            crc,
            crc32(&bytes[at + 4..at + 8 + len]),
            "CRC of chunk {} in {}",
            String::from_utf8_lossy(kind),
            path.display()
        );
        match kind {
            b"IHDR" => {
                width = u32::from_be_bytes(data[0..4].try_into().unwrap());
                height = u32::from_be_bytes(data[4..8].try_into().unwrap());
            }
            b"IDAT" => idat += len,
            _ => {}
        }
        chunks.push(kind.to_vec());
        at += 12 + len;
    }
    assert_eq!(at, bytes.len(), "no trailing bytes");
    assert_eq!(chunks.first().map(Vec::as_slice), Some(&b"IHDR"[..]));
    assert_eq!(chunks.last().map(Vec::as_slice), Some(&b"IEND"[..]));
    (width, height, idat)
}

fn crc32(data: &[u8]) -> u32 {
    let mut crc = 0xffff_ffffu32;
    for &b in data {
        crc ^= u32::from(b);
        for _ in 0..8 {
            crc = if crc & 1 != 0 {
                (crc >> 1) ^ 0xedb8_8320
            } else {
                crc >> 1
            };
        }
    }
    !crc
}

#[test]
fn plots_every_figure_from_a_recording() {
    let dir = tempfile::tempdir().unwrap();
    let recording = record(&dir.path().join("rec"), 4000);
    let out = dir.path().join("plots");
    let result = a1leg_plot(&recording, &out);
    let stdout = String::from_utf8_lossy(&result.stdout);
    assert!(
        result.status.success(),
        "{stdout}{}",
        String::from_utf8_lossy(&result.stderr)
    );
    assert!(stdout.contains("4000 samples over 3.999 s"), "{stdout}");
    assert!(stdout.contains("fault reason=position_band"), "{stdout}");
    let mut sizes = Vec::new();
    for name in [
        "tracking.png",
        "tracking_error.png",
        "torque.png",
        "estimates.png",
        "timing.png",
        "temperature.png",
    ] {
        let path = out.join(name);
        assert!(path.is_file(), "{name} missing");
        assert!(stdout.contains(&*path.to_string_lossy()), "{stdout}");
        let (w, h, idat) = check_png(&path);
        assert!(w >= 1000 && h >= 500, "{name}: {w}x{h}");
        // A blank white canvas of this size compresses to a few kB; lines, labels and
        // legends make tens of kB.
        assert!(idat > 20_000, "{name}: only {idat} bytes of image data");
        sizes.push(std::fs::metadata(&path).unwrap().len());
    }
    sizes.dedup();
    assert_eq!(sizes.len(), 6, "the figures differ from each other");
}

#[test]
fn an_empty_recording_is_refused() {
    let dir = tempfile::tempdir().unwrap();
    let (_rt, consumer, _e) = telemetry::channel(4, 4);
    let recorder = Recorder::start(
        RecorderConfig {
            dir: Some(dir.path().join("rec")),
            ..RecorderConfig::default()
        },
        consumer,
    )
    .unwrap();
    let recording = recorder.stop().unwrap().unwrap().path;
    let result = a1leg_plot(&recording, &dir.path().join("plots"));
    assert_eq!(result.status.code(), Some(2));
    let stderr = String::from_utf8_lossy(&result.stderr);
    assert!(stderr.contains("no /state messages"), "{stderr}");
}

#[test]
fn a_missing_or_foreign_file_is_refused_naming_it() {
    let dir = tempfile::tempdir().unwrap();
    let missing = dir.path().join("nope.mcap");
    let result = a1leg_plot(&missing, &dir.path().join("plots"));
    assert_eq!(result.status.code(), Some(2));
    let stderr = String::from_utf8_lossy(&result.stderr);
    assert!(stderr.contains(&*missing.to_string_lossy()), "{stderr}");

    let foreign = dir.path().join("notes.mcap");
    std::fs::write(&foreign, "these are not the bytes you are looking for").unwrap();
    let result = a1leg_plot(&foreign, &dir.path().join("plots"));
    assert_eq!(result.status.code(), Some(2));
    let stderr = String::from_utf8_lossy(&result.stderr);
    assert!(
        stderr.contains("notes.mcap") && stderr.contains("not a valid MCAP"),
        "{stderr}"
    );
    assert!(!dir.path().join("plots").exists(), "nothing written");
}

#[test]
fn plot_takes_one_leg_of_a_robot_recording_and_names_the_legs_it_has() {
    let dir = tempfile::tempdir().unwrap();
    // FR and RL at every tick; RL's thigh far from FR's.
    let recording = record_with(&dir.path().join("rec"), |rt| {
        for k in 0..1500 {
            let fr = synthetic(k);
            let mut rl = Sample {
                leg: a1_proto::Leg::RL,
                ..fr
            };
            rl.q[1] += 1.0;
            assert!(rt.push_sample(fr));
            assert!(rt.push_sample(rl));
        }
    });
    let read = a1legd_api::recording::read_recording(&recording).unwrap();
    assert_eq!(read.legs(), [a1_proto::Leg::FR, a1_proto::Leg::RL]);
    let rl = read.of_leg(Some(a1_proto::Leg::RL)).unwrap();
    assert_eq!(rl.states.len(), 1500);
    assert!(rl.states.iter().all(|s| s.leg == a1_proto::Leg::RL));
    assert_eq!(
        rl.timing.len(),
        1500,
        "one timing message per tick, not per leg"
    );
    let fr = read.of_leg(None).unwrap();
    assert!((rl.states[7].q[1] - fr.states[7].q[1] - 1.0).abs() < 1e-12);

    let plot = |leg: &str| {
        Command::new(env!("CARGO_BIN_EXE_a1leg"))
            .arg("plot")
            .arg(&recording)
            .arg("--out")
            .arg(dir.path().join(format!("plots-{leg}")))
            .args(["--leg", leg])
            .output()
            .unwrap()
    };
    let ok = plot("RL");
    let stdout = String::from_utf8_lossy(&ok.stdout);
    assert!(
        ok.status.success(),
        "{stdout}{}",
        String::from_utf8_lossy(&ok.stderr)
    );
    assert!(stdout.contains("1500 samples"), "{stdout}");
    let missing = plot("FL");
    assert!(!missing.status.success());
    let stderr = String::from_utf8_lossy(&missing.stderr);
    assert!(stderr.contains("no leg FL (it has: FR, RL)"), "{stderr}");
}
