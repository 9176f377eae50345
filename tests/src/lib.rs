//! Helpers shared by the loopback hardware-in-the-loop tests: the workspace's binaries as
//! child processes, configuration files, a status-socket client and a spying robot peer.

use a1_proto::udp::RobotEndpoint;
use a1_proto::{LowState, MODE_STOP, Robot};
use std::io::{BufRead, BufReader, Write};
use std::net::{SocketAddr, UdpSocket};
use std::os::unix::net::UnixStream;
use std::path::{Path, PathBuf};
use std::process::{Child, Command, ExitStatus, Stdio};
use std::sync::atomic::{AtomicBool, Ordering};
use std::sync::{Arc, Mutex, PoisonError};
use std::thread::JoinHandle;
use std::time::{Duration, Instant};

pub mod pause_probe;
pub mod stall;
pub mod streaming;
pub mod tap;

/// Makes the calling thread SCHED_FIFO at `priority` when allowed (CI runs as root); without
/// the privilege it stays as it is.
pub(crate) fn make_current_thread_fifo(priority: i32) {
    let param = libc::sched_param {
        sched_priority: priority,
    };
    // SAFETY: sets the calling thread's own policy; failure changes nothing.
    unsafe {
        libc::sched_setscheduler(0, libc::SCHED_FIFO, &param);
    }
}

/// Whether a slow consumer (a stalled live-view client, a ROS 2 subscriber that never reads)
/// left the loop's deadline misses per tick alone, against `baseline` with nobody there: at
/// most three times the baseline plus 2e-3, or under one tick in ten. A loop that waited on
/// the consumer would miss on most ticks; a busy machine's misses come in bursts that follow
/// the host taking the CPUs away (a debug build of four legs has shown 1e-4 to 2e-2 per tick,
/// with and without consumers, as the host took from 0 to 37 % of the CPUs), not the consumer.
pub fn misses_unraised(baseline: f64, with_consumer: f64) -> bool {
    with_consumer <= (3.0 * baseline + 2e-3).max(0.1)
}

/// A binary of the workspace, next to the test executable (target/<profile>/).
pub fn bin_path(name: &str) -> PathBuf {
    let exe = std::env::current_exe().expect("the test executable has a path");
    // target/<profile>/deps/<test> -> target/<profile>/<name>
    let dir = exe
        .parent()
        .and_then(Path::parent)
        .expect("the test executable lives in target/<profile>/deps");
    let path = dir.join(name);
    assert!(
        path.is_file(),
        "{} not found: build the binaries first (cargo test --workspace builds them, or cargo build --workspace --bins)",
        path.display()
    );
    path
}

/// A free loopback UDP port (bound and released), never one this process handed out before:
/// two ports asked for in a row (an emulator's and the daemon's, neither bound yet) must
/// differ, and the kernel may give the same free port twice.
pub fn free_udp_port() -> u16 {
    static GIVEN: std::sync::Mutex<Vec<u16>> = std::sync::Mutex::new(Vec::new());
    let mut given = GIVEN
        .lock()
        .unwrap_or_else(std::sync::PoisonError::into_inner);
    loop {
        let s = UdpSocket::bind("127.0.0.1:0").expect("bind a loopback UDP socket");
        let port = s.local_addr().expect("local address").port();
        if !given.contains(&port) {
            given.push(port);
            return port;
        }
    }
}

/// A free loopback TCP port (bound and released; the short race is acceptable on loopback).
pub fn free_tcp_port() -> u16 {
    let s = std::net::TcpListener::bind("127.0.0.1:0").expect("bind a loopback TCP socket");
    s.local_addr().expect("local address").port()
}

/// The project venv's Python (A1_VENV, else <root>/.venv), with a clear failure when missing.
pub fn venv_python() -> PathBuf {
    let venv = std::env::var_os("A1_VENV")
        .map(PathBuf::from)
        .unwrap_or_else(|| Path::new(env!("CARGO_MANIFEST_DIR")).join("../.venv"));
    let python = venv.join("bin/python");
    assert!(
        python.exists(),
        "no Python venv at {} (set A1_VENV or run scripts/setup-venv)",
        venv.display()
    );
    python
}

/// Page faults (minor + major) the daemon's RT thread (`a1legd-rt`) has taken so far, from
/// `/proc/PID/task/TID/stat`; None when the process or the thread is gone.
pub fn rt_thread_page_faults(pid: i32) -> Option<u64> {
    for entry in std::fs::read_dir(format!("/proc/{pid}/task")).ok()? {
        let task = entry.ok()?.path();
        let Ok(comm) = std::fs::read_to_string(task.join("comm")) else {
            continue;
        };
        if comm.trim_end() != "a1legd-rt" {
            continue;
        }
        let stat = std::fs::read_to_string(task.join("stat")).ok()?;
        return a1legd::rt::page_faults_in_stat(&stat);
    }
    None
}

/// A daemon on its embedded emulator (realtime clock), recording into `<dir>/rec`, status
/// socket `<dir>/status.sock`; `extra` is appended (e.g. a `[live]` table).
pub fn embedded_daemon_config(dir: &Path, extra: &str) -> String {
    format!(
        r#"[robot]
variant = "a1"
leg = "FR"
local = "127.0.0.1:0"
address = "127.0.0.1:8007"

[realtime]
priority = 70
require_rt = false

[recording]
enabled = true
dir = "{rec}"

[telemetry]
status_line = false

[status]
socket = "{sock}"

[emulator]
enabled = true
clock = "realtime"

# Not what these tests are about, and this virtual machine pauses for tens of ms at times:
# the emulated leg is given 200 ms before its silence trips the loop.
[timeouts]
state_timeout_ms = 200
frozen_ms = 300

{extra}
"#,
        rec = dir.join("rec").display(),
        sock = dir.join("status.sock").display(),
    )
}

/// The one recording in `dir`.
pub fn only_recording_in(dir: &Path) -> PathBuf {
    let files: Vec<PathBuf> = std::fs::read_dir(dir)
        .expect("the recording directory")
        .filter_map(|e| e.ok().map(|e| e.path()))
        .filter(|p| p.extension().is_some_and(|x| x == "mcap"))
        .collect();
    assert_eq!(files.len(), 1, "one recording expected: {files:?}");
    files[0].clone()
}

/// A daemon configuration for loopback tests: robot at `robot`, local port `local_port`,
/// status socket in `dir`; `extra` is appended (e.g. a `[controller]` table).
pub fn daemon_config(
    dir: &Path,
    local_port: u16,
    robot: SocketAddr,
    timeout_ms: u32,
    extra: &str,
) -> String {
    // The product's 50 ms frozen-state timeout, but never shorter than the state timeout
    // (so a silence trips as one): twice it, up to the 1000 ms the config allows.
    let frozen_ms = (2 * timeout_ms).clamp(50, 1000);
    format!(
        r#"[robot]
variant = "a1"
leg = "FR"
local = "127.0.0.1:{local_port}"
address = "{robot}"

[timeouts]
state_timeout_ms = {timeout_ms}
frozen_ms = {frozen_ms}

[stopping]
damping_s = 0.3
stop_commands = 20
damping_kd = [2.0, 2.0, 2.0]

[realtime]
period_us = 1000
priority = 70
require_rt = false

[recording]
enabled = false

[telemetry]
status_line = false

[status]
socket = "{}"

{extra}
"#,
        dir.join("status.sock").display()
    )
}

/// Replaces a file the way editors do: write a temporary file, then rename it over.
pub fn replace_file(path: &Path, text: &str) {
    let tmp = path.with_extension("tmp~");
    std::fs::write(&tmp, text).expect("write the temporary file");
    std::fs::rename(&tmp, path).expect("rename over the file");
}

/// A child process killed on drop.
pub struct Proc {
    pub child: Option<Child>,
    pub name: String,
}

impl Proc {
    pub fn spawn(bin: &str, args: &[String]) -> Proc {
        Self::spawn_with_env(bin, args, &[])
    }

    /// Like [`Proc::spawn`], with extra environment variables.
    pub fn spawn_with_env(bin: &str, args: &[String], env: &[(&str, &str)]) -> Proc {
        let child = Command::new(bin_path(bin))
            .args(args)
            .envs(env.iter().copied())
            .stdin(Stdio::null())
            .stdout(Stdio::null())
            .stderr(Stdio::inherit())
            .spawn()
            .unwrap_or_else(|e| panic!("cannot start {bin}: {e}"));
        Proc {
            child: Some(child),
            name: bin.to_string(),
        }
    }

    pub fn pid(&self) -> i32 {
        self.child.as_ref().map_or(0, |c| c.id() as i32)
    }

    pub fn signal(&self, sig: i32) {
        // SAFETY: kill with our own child's pid.
        unsafe {
            libc::kill(self.pid(), sig);
        }
    }

    /// Like [`Proc::spawn_with_env`], with writes to files limited to `bytes` (RLIMIT_FSIZE:
    /// past it a write fails as on a full disk).
    pub fn spawn_with_file_limit(
        bin: &str,
        args: &[String],
        env: &[(&str, &str)],
        bytes: u64,
    ) -> Proc {
        use std::os::unix::process::CommandExt;
        let mut cmd = Command::new(bin_path(bin));
        cmd.args(args)
            .envs(env.iter().copied())
            .stdin(Stdio::null())
            .stdout(Stdio::null())
            .stderr(Stdio::inherit());
        let limit = libc::rlimit {
            rlim_cur: bytes,
            rlim_max: bytes,
        };
        // SAFETY: setrlimit is async-signal-safe and touches only the child's own limits.
        unsafe {
            cmd.pre_exec(move || {
                if libc::setrlimit(libc::RLIMIT_FSIZE, &limit) == 0 {
                    Ok(())
                } else {
                    Err(std::io::Error::last_os_error())
                }
            });
        }
        let child = cmd
            .spawn()
            .unwrap_or_else(|e| panic!("cannot start {bin}: {e}"));
        Proc {
            child: Some(child),
            name: bin.to_string(),
        }
    }

    /// Waits for the exit, up to `timeout`.
    pub fn wait(&mut self, timeout: Duration) -> ExitStatus {
        let end = Instant::now() + timeout;
        let child = self.child.as_mut().expect("still running");
        loop {
            if let Some(st) = child.try_wait().expect("wait for the child") {
                self.child = None;
                return st;
            }
            assert!(
                Instant::now() < end,
                "{} did not exit within {timeout:?}",
                self.name
            );
            std::thread::sleep(Duration::from_millis(20));
        }
    }
}

impl Drop for Proc {
    fn drop(&mut self) {
        if let Some(mut c) = self.child.take() {
            let _ = c.kill();
            let _ = c.wait();
        }
    }
}

/// The `mock-motor` binary on a loopback port, lockstep clock (deterministic physics,
/// independent of how the machine schedules it).
pub fn spawn_mock_motor(port: u16, extra: &[&str]) -> Proc {
    let mut args = vec![
        "--listen".to_string(),
        format!("127.0.0.1:{port}"),
        "--clock".to_string(),
        "lockstep".to_string(),
    ];
    args.extend(extra.iter().map(|s| s.to_string()));
    Proc::spawn("mock-motor", &args)
}

/// `a1legd --config FILE` with optional extra arguments.
pub fn spawn_daemon(config: &Path, extra: &[&str]) -> Proc {
    spawn_daemon_with_env(config, extra, &[])
}

/// [`spawn_daemon`] with extra environment variables.
pub fn spawn_daemon_with_env(config: &Path, extra: &[&str], env: &[(&str, &str)]) -> Proc {
    let mut args = vec!["--config".to_string(), config.display().to_string()];
    args.extend(extra.iter().map(|s| s.to_string()));
    Proc::spawn_with_env("a1legd", &args, env)
}

/// One request line to the status socket; the parsed answer.
pub fn status_request(socket: &Path, request: &str) -> Option<serde_json::Value> {
    let mut s = UnixStream::connect(socket).ok()?;
    s.set_read_timeout(Some(Duration::from_secs(2))).ok()?;
    s.write_all(request.as_bytes()).ok()?;
    s.write_all(b"\n").ok()?;
    let mut line = String::new();
    BufReader::new(s).read_line(&mut line).ok()?;
    serde_json::from_str(&line).ok()
}

/// The daemon's status snapshot.
pub fn status(socket: &Path) -> Option<serde_json::Value> {
    let v = status_request(socket, r#"{"cmd":"status"}"#)?;
    v.get("status").cloned()
}

/// Polls the status until `pred` holds, up to `timeout`; returns the last snapshot.
pub fn wait_status(
    socket: &Path,
    timeout: Duration,
    what: &str,
    pred: impl Fn(&serde_json::Value) -> bool,
) -> serde_json::Value {
    let end = Instant::now() + timeout;
    let mut last = serde_json::Value::Null;
    while Instant::now() < end {
        if let Some(s) = status(socket) {
            if pred(&s) {
                return s;
            }
            last = s;
        }
        std::thread::sleep(Duration::from_millis(20));
    }
    panic!("timed out waiting for {what}; last status: {last:#}");
}

/// One command as the robot saw it (the leg's three motors).
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct SeenCmd {
    pub mode: [u8; 3],
    pub tau: [f32; 3],
    pub kp: [f32; 3],
    pub kd: [f32; 3],
    /// Every one of the 20 motors in stop mode.
    pub all_stop: bool,
    /// Received while the spy was silent.
    pub blind: bool,
    /// The sender's address (the loop's socket, or another one).
    pub from: SocketAddr,
    pub at: Instant,
}

impl SeenCmd {
    pub fn is_damping(&self) -> bool {
        (0..3).all(|j| {
            self.mode[j] != MODE_STOP && self.tau[j] == 0.0 && self.kp[j] == 0.0 && self.kd[j] > 0.0
        })
    }
    pub fn has_torque_or_stiffness(&self) -> bool {
        (0..3).any(|j| self.tau[j] != 0.0 || self.kp[j] != 0.0)
    }
}

/// A robot peer that answers every command with a fixed standing pose (no physics) and
/// records what it was told; it can go silent (blackout) on request.
pub struct SpyRobot {
    pub addr: SocketAddr,
    pub seen: Arc<Mutex<Vec<SeenCmd>>>,
    pub silent: Arc<AtomicBool>,
    stop: Arc<AtomicBool>,
    thread: Option<JoinHandle<()>>,
}

impl SpyRobot {
    pub fn start(pose: [f32; 3]) -> SpyRobot {
        let mut ep = RobotEndpoint::bind("127.0.0.1:0".parse().expect("address"), Robot::A1)
            .expect("bind the spy robot");
        let addr = ep.local_addr().expect("spy address");
        let seen = Arc::new(Mutex::new(Vec::new()));
        let silent = Arc::new(AtomicBool::new(false));
        let stop = Arc::new(AtomicBool::new(false));
        let (s2, q2, st2) = (seen.clone(), silent.clone(), stop.clone());
        let thread = std::thread::spawn(move || {
            let mut state = LowState::default_for(Robot::A1);
            let motors = a1_proto::Leg::FR.motors();
            for (j, &m) in motors.iter().enumerate() {
                state.motor_state[m].q = pose[j];
                state.motor_state[m].mode = a1_proto::MODE_SERVO;
            }
            while !st2.load(Ordering::Relaxed) {
                let Ok(Some((cmd, from))) = ep.recv_cmd(Some(Duration::from_millis(50))) else {
                    continue;
                };
                let at = Instant::now();
                let blind = q2.load(Ordering::Relaxed);
                let m = motors;
                s2.lock()
                    .unwrap_or_else(PoisonError::into_inner)
                    .push(SeenCmd {
                        mode: m.map(|i| cmd.motor_cmd[i].mode),
                        tau: m.map(|i| cmd.motor_cmd[i].tau),
                        kp: m.map(|i| cmd.motor_cmd[i].kp),
                        kd: m.map(|i| cmd.motor_cmd[i].kd),
                        all_stop: cmd.motor_cmd.iter().all(|c| c.mode == MODE_STOP),
                        blind,
                        from,
                        at,
                    });
                if !blind {
                    state.tick = state.tick.wrapping_add(1);
                    let _ = ep.send_state(&state, from);
                }
            }
        });
        SpyRobot {
            addr,
            seen,
            silent,
            stop,
            thread: Some(thread),
        }
    }

    pub fn seen(&self) -> Vec<SeenCmd> {
        self.seen
            .lock()
            .unwrap_or_else(PoisonError::into_inner)
            .clone()
    }
}

impl Drop for SpyRobot {
    fn drop(&mut self) {
        self.stop.store(true, Ordering::Relaxed);
        if let Some(t) = self.thread.take() {
            let _ = t.join();
        }
    }
}

/// A number field of a status snapshot.
pub fn num(v: &serde_json::Value, path: &str) -> f64 {
    let mut cur = v;
    for p in path.split('.') {
        cur = &cur[p];
    }
    cur.as_f64()
        .unwrap_or_else(|| panic!("status has no number at {path}: {v:#}"))
}

pub fn text<'a>(v: &'a serde_json::Value, path: &str) -> &'a str {
    let mut cur = v;
    for p in path.split('.') {
        cur = &cur[p];
    }
    cur.as_str().unwrap_or("")
}

#[cfg(test)]
mod tests {
    use super::misses_unraised;

    #[test]
    fn a_waiting_loop_is_told_from_a_busy_machine() {
        // A busy machine: bursts up to one tick in ten, or three times the baseline.
        assert!(misses_unraised(1e-4, 7e-3));
        assert!(misses_unraised(1.3e-2, 9e-2));
        assert!(misses_unraised(5e-2, 0.14));
        // A loop that waited on the consumer: most ticks.
        assert!(!misses_unraised(1e-3, 0.6));
        assert!(!misses_unraised(0.0, 0.11));
    }
}
