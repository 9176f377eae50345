//! The last-gasp path with a real daemon process: its RT loop is stalled (or panics) in
//! Run by the stall injection of the test binary `a1legd-stalling` (the daemon with a
//! wrapped RT clock), and the spying robot must then see damping from
//! the watchdog's own socket, then stop commands, and nothing with torque or stiffness; the
//! daemon must end non-zero. Timing bounds are generous (a loaded two-core machine). The run
//! is recorded: after the last gasp the MCAP file must be finished (summary and footer) and
//! hold the loop's samples up to the stall and the `last_gasp` event.

use a1legd::last_gasp::{EXIT_LOOP_DEAD, FINAL_STOP_COMMANDS};
use a1legd_api::recording::read_recording;
use hil_tests::stall::{PANIC_VAR, STALL_VAR};
use hil_tests::*;
use leg_loop::telemetry::EventKind;
use std::path::{Path, PathBuf};
use std::process::ExitStatus;
use std::time::{Duration, Instant};

/// One daemon at a time (see daemon_loopback.rs).
static SERIAL: std::sync::Mutex<()> = std::sync::Mutex::new(());

const STALL_AFTER_TICKS: usize = 1500;
/// From the daemon_config: 0.3 s of damping at 1 ms, 20 stop commands, kd 2.
const DAMPING_COMMANDS: usize = 300;
const STOP_COMMANDS: usize = 20;
const DAMPING_KD: f32 = 2.0;

/// A Run command: torque only, no gains.
fn is_torque(c: &SeenCmd) -> bool {
    (0..3).all(|j| c.kp[j] == 0.0 && c.kd[j] == 0.0) && c.tau.iter().any(|t| *t != 0.0)
}

/// Polls for the daemon's exit; `None` after `timeout`.
fn wait_exit(daemon: &mut Proc, timeout: Duration) -> Option<(ExitStatus, Instant)> {
    let end = Instant::now() + timeout;
    let child = daemon.child.as_mut().expect("running");
    while Instant::now() < end {
        if let Some(st) = child.try_wait().expect("wait for a1legd") {
            return Some((st, Instant::now()));
        }
        std::thread::sleep(Duration::from_millis(5));
    }
    None
}

/// The one recording in `dir`.
fn the_recording(dir: &Path) -> PathBuf {
    let files: Vec<PathBuf> = std::fs::read_dir(dir)
        .unwrap_or_else(|e| panic!("no recordings folder {}: {e}", dir.display()))
        .filter_map(|e| e.ok().map(|e| e.path()))
        .filter(|p| p.extension().is_some_and(|x| x == "mcap"))
        .collect();
    assert_eq!(
        files.len(),
        1,
        "one recording expected in {}: {files:?}",
        dir.display()
    );
    files[0].clone()
}

/// The recording after the last gasp: finished, the samples of every tick up to the stall,
/// and the watchdog's event last.
fn check_recording(var: &str, dir: &Path) {
    let path = the_recording(dir);
    let rec = read_recording(&path)
        .unwrap_or_else(|e| panic!("{var}: the recording is not readable: {e}"));
    assert!(
        rec.has_summary,
        "{var}: the recording {} has no summary: it was not finished",
        path.display()
    );
    assert_eq!(rec.truncated, None, "{var}: the recording ends early");
    let ticks: Vec<u64> = rec.states.iter().map(|m| m.tick).collect();
    let last_tick = ticks.last().copied().unwrap_or(0);
    // The loop stalls in the sleep after its STALL_AFTER_TICKS-th tick (samples count ticks
    // from 0): every tick up to it is recorded (none dropped from the rings).
    assert!(
        ticks.len() >= STALL_AFTER_TICKS && last_tick + 1 >= STALL_AFTER_TICKS as u64,
        "{var}: {} samples up to tick {last_tick}, expected the {STALL_AFTER_TICKS} ticks \
         before the stall",
        ticks.len()
    );
    assert!(
        ticks.windows(2).all(|w| w[1] == w[0] + 1),
        "{var}: ticks missing from the recording"
    );
    assert!(
        rec.states
            .iter()
            .any(|m| m.state == leg_loop::telemetry::SupervisorState::Run),
        "{var}: the recording never shows Run"
    );
    let gasp = rec
        .events
        .iter()
        .find(|e| e.kind == EventKind::LastGasp)
        .unwrap_or_else(|| panic!("{var}: no last_gasp event in {:?}", rec.events));
    assert!(
        gasp.message.as_str().contains("stop commands sent"),
        "{var}: {gasp:?}"
    );
    eprintln!(
        "{var}: recording finished with {} samples (ticks {}..={last_tick}), {} events; \
         last gasp: {:?}",
        ticks.len(),
        ticks.first().copied().unwrap_or(0),
        rec.events.len(),
        gasp.message
    );
}

/// How the loop is made to die, and how long the watchdog waits for a silent heartbeat.
struct Death {
    var: &'static str,
    watchdog_ms: u64,
    env: &'static [(&'static str, &'static str)],
}

fn last_gasp_after(death: Death) -> Duration {
    let var = death.var;
    let _serial = SERIAL
        .lock()
        .unwrap_or_else(std::sync::PoisonError::into_inner);
    let spy = SpyRobot::start([0.0, 0.8, -1.5]);
    let dir = tempfile::Builder::new()
        .prefix("lastgasp")
        .tempdir()
        .unwrap();
    let local_port = free_udp_port();
    // The spy's leg does not move: without a wide following-error bound the loop would trip
    // to Fault (damping) before the stall, and the state timeout is wide so that a spy thread
    // the machine delays does not trip it either. The stall must find the loop in Run.
    let extra = "[limits]\nfollowing_error = 3.0\nfollowing_ms = 10000.0\n";
    let config = dir.path().join("a1legd.toml");
    let recordings = dir.path().join("recordings");
    let text = daemon_config(dir.path(), local_port, spy.addr, 1000, extra)
        .replace(
            "[realtime]\n",
            &format!("[realtime]\nwatchdog_ms = {}\n", death.watchdog_ms),
        )
        .replace(
            "[recording]\nenabled = false\n",
            &format!(
                "[recording]\nenabled = true\ndir = \"{}\"\n",
                recordings.display()
            ),
        );
    assert!(
        text.contains("watchdog_ms"),
        "no [realtime] table to set watchdog_ms in"
    );
    assert!(
        text.contains("[recording]\nenabled = true"),
        "no [recording] table to enable recording in"
    );
    std::fs::write(&config, text).unwrap();
    let ticks = STALL_AFTER_TICKS.to_string();
    let mut env = vec![(var, ticks.as_str())];
    env.extend_from_slice(death.env);
    let args = ["--config".to_string(), config.display().to_string()];
    let mut daemon = Proc::spawn_with_env("a1legd-stalling", &args, &env);
    let Some((status, exited_at)) = wait_exit(&mut daemon, Duration::from_secs(60)) else {
        panic!("{var}={ticks}: a1legd-stalling still runs after 60 s, so its loop never stalled");
    };
    assert_eq!(
        status.code(),
        Some(EXIT_LOOP_DEAD),
        "{var}: the daemon must end with the last-gasp status, got {status:?}"
    );
    // Commands still in flight when the process ended.
    std::thread::sleep(Duration::from_millis(100));
    let seen = spy.seen();

    let from_loop = |c: &SeenCmd| c.from.port() == local_port;
    let first_gasp = seen
        .iter()
        .position(|c| !from_loop(c))
        .unwrap_or_else(|| panic!("{var}: no command from another socket than the loop's"));
    let (before, after) = seen.split_at(first_gasp);
    assert!(before.iter().all(from_loop));
    let loop_cmds = before.len();
    assert!(
        (STALL_AFTER_TICKS * 9 / 10..=STALL_AFTER_TICKS).contains(&loop_cmds),
        "{var}: {loop_cmds} commands from the loop, expected up to {STALL_AFTER_TICKS}: it stalls \
         after that many ticks and the watchdog must not fire before"
    );
    let last_loop = before.last().expect("loop commands");
    assert!(
        is_torque(last_loop),
        "{var}: the loop was not in Run at the stall: {last_loop:?}"
    );

    // After the watchdog took over: only its socket, damping then stops, no torque, no kp.
    let gasp_port = after[0].from.port();
    for c in after {
        assert_eq!(
            c.from.port(),
            gasp_port,
            "{var}: a second sender after the stall: {c:?}"
        );
        assert!(
            !c.has_torque_or_stiffness(),
            "{var}: torque or stiffness after the stall: {c:?}"
        );
    }
    let damping = after.iter().take_while(|c| !c.all_stop).count();
    for c in &after[..damping] {
        assert!(c.is_damping(), "{var}: not a damping command: {c:?}");
        assert_eq!(c.kd, [DAMPING_KD; 3], "{var}: stopping.damping_kd");
    }
    let stops = &after[damping..];
    assert!(
        stops.iter().all(|c| c.all_stop),
        "{var}: damping after the stops"
    );
    // Loopback may drop a few datagrams if the spy's thread is descheduled; none are added.
    assert!(
        (DAMPING_COMMANDS * 5 / 6..=DAMPING_COMMANDS).contains(&damping),
        "{var}: {damping} damping commands, expected {DAMPING_COMMANDS}"
    );
    // The planned stops, then a few more once the recording was finished, just before the
    // exit (the last thing the robot hears is a stop).
    let all_stops = STOP_COMMANDS + FINAL_STOP_COMMANDS as usize;
    assert!(
        (all_stops * 3 / 4..=all_stops).contains(&stops.len()),
        "{var}: {} stop commands, expected {all_stops}",
        stops.len()
    );

    let stalled = last_loop.at;
    let to_damping = after[0].at - stalled;
    let to_stop = stops.first().map(|c| c.at - stalled);
    let to_exit = exited_at - stalled;
    eprintln!(
        "{var}: last loop command -> first damping {to_damping:?}, first stop {to_stop:?}, \
         exit seen {to_exit:?} ({damping} damping, {} stops)",
        stops.len()
    );
    assert!(
        to_damping < Duration::from_secs(3),
        "{var}: damping after {to_damping:?}"
    );
    assert!(
        to_exit < Duration::from_secs(10),
        "{var}: exit after {to_exit:?}"
    );
    check_recording(var, &recordings);
    to_damping
}

#[test]
fn a_stalled_loop_is_damped_and_stopped_from_the_watchdog_and_the_daemon_exits() {
    last_gasp_after(Death {
        var: STALL_VAR,
        watchdog_ms: 50,
        env: &[],
    });
}

/// The RT thread's end is seen at once, not after the heartbeat's timeout: with a 1 s
/// watchdog, damping well before 1 s after the loop's last command can only come from it.
#[test]
fn a_panicked_loop_is_damped_and_stopped_from_the_watchdog_and_the_daemon_exits() {
    let to_damping = last_gasp_after(Death {
        var: PANIC_VAR,
        watchdog_ms: 1000,
        // A symbolised backtrace can take longer than the unwinding it follows.
        env: &[("RUST_BACKTRACE", "0")],
    });
    assert!(
        to_damping < Duration::from_millis(700),
        "damping {to_damping:?} after the panic: the thread's end was not seen"
    );
}

/// No build of the workspace gives the shipped daemon test-only code: the stall injection is
/// in the test binary `a1legd-stalling` only (both built by this very test run).
#[test]
fn the_shipped_daemon_carries_no_stall_injection() {
    let contains = |name: &str| {
        let bytes = std::fs::read(bin_path(name)).expect("the binary");
        let needle = STALL_VAR.as_bytes();
        bytes.windows(needle.len()).any(|w| w == needle)
    };
    assert!(!contains("a1legd"), "a1legd reads the stall variable");
    assert!(
        contains("a1legd-stalling"),
        "the test binary lost its stall injection"
    );
}
