//! The `mock-motor` binary as a separate process: serving, stats JSON on SIGTERM and on an
//! `exit` fault, argument errors.

mod common;

use std::io::{BufRead, BufReader};
use std::net::SocketAddr;
use std::path::PathBuf;
use std::process::{Child, Command, Stdio};
use std::time::{Duration, Instant};

use a1_proto::{MotorCmd, Robot};
use common::{Client, SILENCE, leg_command};

const BIN: &str = env!("CARGO_BIN_EXE_mock-motor");

fn stats_path(name: &str) -> PathBuf {
    std::env::temp_dir().join(format!("mock-motor-{}-{name}.json", std::process::id()))
}

/// Starts the binary on a free port and reads the address it reports.
fn start(args: &[&str]) -> (Child, SocketAddr) {
    let mut child = Command::new(BIN)
        .args(["--listen", "127.0.0.1:0", "--duration", "120"])
        .args(args)
        .stderr(Stdio::piped())
        .spawn()
        .unwrap();
    let mut line = String::new();
    let mut stderr = BufReader::new(child.stderr.take().unwrap());
    stderr.read_line(&mut line).unwrap();
    // Keep draining, so a later message never meets a closed pipe.
    std::thread::spawn(move || std::io::copy(&mut stderr, &mut std::io::sink()));
    let addr = line
        .trim()
        .rsplit(" on ")
        .next()
        .and_then(|a| a.parse().ok())
        .unwrap_or_else(|| panic!("no address in {line:?}"));
    (child, addr)
}

fn wait_exit(child: &mut Child) -> std::process::ExitStatus {
    let deadline = Instant::now() + Duration::from_secs(20);
    loop {
        if let Some(status) = child.try_wait().unwrap() {
            return status;
        }
        if Instant::now() > deadline {
            let _ = child.kill();
            panic!("mock-motor did not exit");
        }
        std::thread::sleep(Duration::from_millis(10));
    }
}

fn read_stats(path: &PathBuf) -> serde_json::Value {
    let text = std::fs::read_to_string(path).unwrap();
    let _ = std::fs::remove_file(path);
    serde_json::from_str(&text).unwrap()
}

fn torque() -> a1_proto::LowCmd {
    leg_command(Robot::A1, 0, [MotorCmd::torque(1.0); 3])
}

#[test]
fn binary_serves_lockstep_and_writes_stats_on_sigterm() {
    let path = stats_path("sigterm");
    let (mut child, addr) = start(&[
        "--clock",
        "lockstep",
        "--stats-json",
        path.to_str().unwrap(),
    ]);
    let mut client = Client::new(addr, Robot::A1);
    for k in 1..=25u32 {
        assert_eq!(client.exchange(&torque()).tick, k);
    }
    client.send_raw(&[1, 2, 3]);
    assert!(client.recv(SILENCE).is_none());
    // SAFETY: kill(2) on our own child's pid.
    assert_eq!(unsafe { libc::kill(child.id() as i32, libc::SIGTERM) }, 0);
    assert!(wait_exit(&mut child).success());
    let stats = read_stats(&path);
    assert_eq!(stats["commands_received"], 25);
    assert_eq!(stats["states_sent"], 25);
    assert_eq!(stats["malformed"]["wrong_length"], 1);
    assert_eq!(stats["dropped_by_fault"], 0);
    let t = stats["time_simulated_s"].as_f64().unwrap();
    assert!((t - 0.025).abs() < 1e-9, "{t}");
}

#[test]
fn binary_exits_on_its_exit_fault_with_stats() {
    let path = stats_path("exit");
    let (mut child, addr) = start(&[
        "--clock",
        "lockstep",
        "--robot",
        "go1",
        "--faults",
        "exit=3ms,drop=0",
        "--stats-json",
        path.to_str().unwrap(),
    ]);
    let mut client = Client::new(addr, Robot::Go1);
    let cmd = leg_command(Robot::Go1, 0, [MotorCmd::torque(0.5); 3]);
    for _ in 0..2 {
        client.exchange(&cmd);
    }
    client.send(&cmd);
    assert!(wait_exit(&mut child).success());
    assert!(client.recv(SILENCE).is_none());
    let stats = read_stats(&path);
    assert_eq!(stats["exited_by_fault"], true);
    assert_eq!(stats["commands_received"], 3);
    assert_eq!(stats["states_sent"], 2);
}

#[test]
fn bad_arguments_are_named() {
    for (args, needle) in [
        (vec!["--faults", "lose=0.1"], "lose"),
        (vec!["--robot", "b1"], "b1"),
        (vec!["--clock", "slow"], "slow"),
        (vec!["--leg", "XX"], "XX"),
        (
            vec!["--truth", "/nonexistent/truth.toml"],
            "/nonexistent/truth.toml",
        ),
    ] {
        let out = Command::new(BIN)
            .args(["--listen", "127.0.0.1:0", "--duration", "0"])
            .args(&args)
            .output()
            .unwrap();
        assert!(!out.status.success(), "{args:?}");
        let stderr = String::from_utf8_lossy(&out.stderr);
        assert!(stderr.contains(needle), "{args:?}: {stderr}");
    }
}
