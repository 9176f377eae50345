//! The fault matrix over the wire: a real `a1legd` process, the `mock-motor` emulator (lockstep
//! physics) and, between them, a wire tap that records every command with the torque it
//! implies on the true leg and can falsify the states the daemon is shown. One test per
//! fault: each injects it, checks the state the daemon reaches, the largest torque its
//! commands imply from the fault on, the time from the fault to damping, and that the
//! recording lost nothing; then writes its row of the safety table in docs/safety.md
//! (`scripts/fault-matrix` prints the table).
//!
//! The daemon runs the product's defaults (state timeout 20 ms, frozen timeout 50 ms, ramp
//! torque limit 5 N m, torque limit 20 N m) with recording on. Timing bounds are generous:
//! the tap, the emulator and the daemon share two cores with the test.

use hil_tests::pause_probe::PauseProbe;
use hil_tests::tap::{CmdKind, OthersCmd, StateFault, TappedCmd, WireTap};
use hil_tests::*;
use serde_json::{Value, json};
use std::net::SocketAddr;
use std::path::{Path, PathBuf};
use std::time::{Duration, Instant};

const LONG: Duration = Duration::from_secs(30);
/// The product's default state timeout, ms.
const STATE_TIMEOUT_MS: f64 = 20.0;
/// The product's default frozen-state timeout, ms.
const FROZEN_MS: f64 = 50.0;
/// The product's default ramp and damping bound, N m.
const RAMP_TORQUE_LIMIT: f64 = 5.0;
/// The product's default torque limit, N m.
const TORQUE_LIMIT: f64 = 20.0;
/// Slack for a loaded machine on top of a timeout: the tap and the daemon may each be
/// scheduled late by a few milliseconds.
const SCHEDULING_SLACK_MS: f64 = 30.0;
/// A command's implied torque is computed at the last true state the tap saw, up to a tick
/// (or a scheduling delay) older than the motor's: the joint moves meanwhile.
const IMPLIED_SLACK: f64 = 1.0;

/// One daemon at a time (see daemon_loopback.rs).
static SERIAL: std::sync::Mutex<()> = std::sync::Mutex::new(());

/// The path of the base configuration (the product's default path, written out so that a
/// reload can move it).
const TRAJECTORY: &str = "[trajectory]\noffset = [-0.1, 0.64, -1.7]\n";
/// The reload of issue-sized proportions: the thigh's offset +0.6 rad and omega 8 -> 50.
const MOVED_TRAJECTORY: &str = "[trajectory]\noffset = [-0.1, 1.24, -1.7]\nomega = 50.0\n";

struct Rig {
    name: &'static str,
    dir: tempfile::TempDir,
    config: PathBuf,
    base: String,
    socket: PathBuf,
    daemon: Proc,
    tap: WireTap,
    _mock: Proc,
    probe: PauseProbe,
    _serial: std::sync::MutexGuard<'static, ()>,
}

/// The daemon behind a tap in front of mock-motor with `faults`; `extra` is appended to the
/// configuration. `fault` is what the tap does to the states from the start.
fn rig(name: &'static str, faults: &str, fault: StateFault, extra: &str) -> Rig {
    rig_with_file_limit(name, faults, fault, extra, None)
}

/// [`rig`] with every leg driven (the tap watches FR).
fn rig_of_four_legs(name: &'static str, faults: &str) -> Rig {
    rig_with(name, faults, StateFault::None, "", None, true)
}

/// [`rig`] with the daemon's file writes limited to `file_limit` bytes (a disk that fills).
fn rig_with_file_limit(
    name: &'static str,
    faults: &str,
    fault: StateFault,
    extra: &str,
    file_limit: Option<u64>,
) -> Rig {
    rig_with(name, faults, fault, extra, file_limit, false)
}

fn rig_with(
    name: &'static str,
    faults: &str,
    fault: StateFault,
    extra: &str,
    file_limit: Option<u64>,
    four_legs: bool,
) -> Rig {
    let serial = SERIAL
        .lock()
        .unwrap_or_else(std::sync::PoisonError::into_inner);
    let probe = PauseProbe::start();
    let dir = tempfile::Builder::new().prefix(name).tempdir().unwrap();
    let mock_port = free_udp_port();
    // Real-time when allowed, below the daemon: a late emulator is not the fault under test.
    let mock = spawn_mock_motor(
        mock_port,
        &["--faults", faults, "--seed", "7", "--rt-priority", "60"],
    );
    let tap = WireTap::start(
        SocketAddr::from(([127, 0, 0, 1], mock_port)),
        a1_proto::Leg::FR,
    );
    tap.set_fault(fault);
    let recordings = dir.path().join("recordings");
    let base = daemon_config(
        dir.path(),
        free_udp_port(),
        tap.addr,
        STATE_TIMEOUT_MS as u32,
        &format!("{TRAJECTORY}\n{extra}"),
    )
    .replace(
        "[recording]\nenabled = false",
        &format!(
            "[recording]\nenabled = true\ndir = \"{}\"",
            recordings.display()
        ),
    );
    let base = if four_legs {
        base.replace("leg = \"FR\"", "legs = \"all\"")
    } else {
        base
    };
    let config = dir.path().join("a1legd.toml");
    std::fs::write(&config, &base).unwrap();
    let args = ["--config".to_string(), config.display().to_string()];
    let daemon = match file_limit {
        Some(bytes) => Proc::spawn_with_file_limit("a1legd", &args, &[], bytes),
        None => Proc::spawn("a1legd", &args),
    };
    let socket = dir.path().join("status.sock");
    Rig {
        name,
        dir,
        config,
        base,
        socket,
        daemon,
        tap,
        _mock: mock,
        probe,
        _serial: serial,
    }
}

fn state_is(s: &Value, state: &str) -> bool {
    text(s, "state") == state
}

/// How a panic message starts when a scenario tripped only because the machine paused.
const HOST_PAUSE: &str = "host pause:";

impl Rig {
    /// Waits for `state`; an unexpected trip on the way fails the scenario (as a
    /// [`HOST_PAUSE`] when the loop itself stalled past the state timeout).
    fn wait_for(&self, state: &'static str) -> Value {
        let tripped = |s: &Value| state != "fault" && state_is(s, "fault");
        let s = wait_status(&self.socket, LONG, state, |s| {
            state_is(s, state) || tripped(s)
        });
        if tripped(&s) {
            self.unexpected_trip(&format!("tripped waiting for {state}"), &s);
        }
        s
    }

    /// Waits for Run, then lets it run for `settle`.
    fn run_for(&self, settle: Duration) -> Value {
        self.wait_for("run");
        std::thread::sleep(settle);
        let s = status(&self.socket).expect("status");
        if !state_is(&s, "run") {
            self.unexpected_trip("left Run", &s);
        }
        s
    }

    fn unexpected_trip(&self, what: &str, s: &Value) -> ! {
        if let Some(pause) = self.machine_paused(s) {
            panic!("{HOST_PAUSE} {}: {what} after {pause}: {s:#}", self.name);
        }
        panic!("{}: {what}: {s:#}", self.name);
    }

    /// What shows that the machine itself paused near the state timeout, if anything did:
    /// the loop's own worst wake-up or tick, or a CPU held back from the probe ([`PAUSE_MS`]
    /// or longer either). No tick's wake-up or work takes that long (their p99.9 is under a
    /// millisecond at SCHED_FIFO) and the probe runs above every process of the rig: a
    /// pause of this virtual machine does (tens of ms have been seen, on one CPU or both),
    /// and then a state timeout is the host's, not the injected fault's.
    fn machine_paused(&self, s: &Value) -> Option<String> {
        let loop_worst =
            num(s, "timing.compute.max_ns").max(num(s, "timing.wake_latency.max_ns")) / 1e6;
        let probe_worst = self.probe.worst().as_secs_f64() * 1e3;
        (loop_worst.max(probe_worst) >= PAUSE_MS).then(|| {
            format!("the machine paused (the loop's worst {loop_worst:.1} ms, the probe's {probe_worst:.1} ms)")
        })
    }

    /// An operator e-stop through the status socket, accepted.
    fn estop(&self) {
        let ans =
            status_request(&self.socket, r#"{"cmd":"estop","reason":"matrix"}"#).expect("answer");
        assert_eq!(ans["ok"], true, "{}: {ans}", self.name);
    }

    fn recorder(&self) -> Value {
        status_request(&self.socket, r#"{"cmd":"status"}"#).expect("status")["recorder"].clone()
    }

    /// SIGTERM, exit 0; the recording's path, when the signal went and how many ticks the
    /// loop had made by then.
    fn stop(&mut self) -> (PathBuf, Instant, u64) {
        let path = text(&self.recorder(), "path").to_string();
        assert!(!path.is_empty(), "{}: no recording", self.name);
        let ticks = num(
            &status(&self.socket).expect("status"),
            "loop_counters.ticks",
        ) as u64;
        let signalled = Instant::now();
        self.daemon.signal(libc::SIGTERM);
        let st = self.daemon.wait(LONG);
        assert_eq!(st.code(), Some(0), "{}: exit status {st:?}", self.name);
        (PathBuf::from(path), signalled, ticks)
    }
}

/// What the tap saw from the fault's onset on.
struct AfterOnset {
    cmds: Vec<TappedCmd>,
    /// The first command that damps (or, never connected, stops), ms after the onset.
    to_safe_ms: Option<f64>,
}

impl AfterOnset {
    fn of(tap: &WireTap, onset: Instant) -> AfterOnset {
        let cmds: Vec<TappedCmd> = tap
            .commands()
            .into_iter()
            .filter(|c| c.at >= onset)
            .collect();
        let to_safe_ms = cmds
            .iter()
            .find(|c| matches!(c.kind, CmdKind::Damping | CmdKind::Stop))
            .map(|c| c.at.duration_since(onset).as_secs_f64() * 1e3);
        AfterOnset { cmds, to_safe_ms }
    }

    fn peak(&self) -> f64 {
        self.cmds.iter().fold(0.0_f64, |a, c| a.max(c.peak()))
    }

    /// Largest implied torque before `end` (the stop at the end of a scenario, whose damping
    /// is not the fault's).
    fn peak_before(&self, end: Instant) -> f64 {
        self.cmds
            .iter()
            .take_while(|c| c.at < end)
            .fold(0.0_f64, |a, c| a.max(c.peak()))
    }

    /// Largest implied torque of the PD (ramp) commands.
    fn pd_peak(&self) -> f64 {
        self.cmds
            .iter()
            .filter(|c| c.kind == CmdKind::Pd)
            .fold(0.0_f64, |a, c| a.max(c.peak()))
    }

    /// Largest implied torque from the first damping command on.
    fn peak_once_safe(&self) -> f64 {
        self.cmds
            .iter()
            .skip_while(|c| !matches!(c.kind, CmdKind::Damping | CmdKind::Stop))
            .fold(0.0_f64, |a, c| a.max(c.peak()))
    }

    /// No command with torque or stiffness once damping began.
    fn assert_stays_safe(&self, name: &str) {
        let tail: Vec<&TappedCmd> = self
            .cmds
            .iter()
            .skip_while(|c| !matches!(c.kind, CmdKind::Damping | CmdKind::Stop))
            .collect();
        assert!(!tail.is_empty(), "{name}: never damped");
        for c in tail {
            assert!(
                !c.kind.drives(),
                "{name}: torque or stiffness after damping began: {c:?}"
            );
        }
    }
}

/// What the recording holds: finished, and every tick from its first to its last.
struct RecordingCheck {
    /// Summary written and read to its end.
    finished: bool,
    first_tick: u64,
    last_tick: u64,
    states: usize,
    lost: u64,
    /// The supervisor states it went through, in order, without repeats.
    path: Vec<String>,
}

/// The recording is finished and whole: from the loop's first tick to at least `ticks` (what
/// the loop had made when the stop was signalled), none missing.
fn assert_whole(name: &str, rec: &RecordingCheck, ticks: u64) {
    assert!(rec.finished, "{name}: the recording was not finished");
    assert_eq!(rec.lost, 0, "{name}: ticks missing from the recording");
    assert!(
        rec.first_tick <= 1,
        "{name}: it starts at tick {}",
        rec.first_tick
    );
    assert!(
        rec.last_tick + 1 >= ticks,
        "{name}: it ends at tick {}, the loop had made {ticks}",
        rec.last_tick
    );
}

/// The nine motors the daemon does not drive: passive (the default) in every command but
/// the final stop commands, which stop all twenty.
fn assert_others_passive(name: &str, cmds: &[TappedCmd]) {
    for c in cmds {
        let want = if c.kind == CmdKind::Stop {
            OthersCmd::Brake
        } else {
            OthersCmd::Passive
        };
        assert_eq!(c.others, want, "{name}: {c:?}");
    }
}

fn check_recording(path: &Path) -> RecordingCheck {
    // The tapped leg's part (the first driven one: FR).
    let r = a1legd_api::recording::reader::read_recording(path)
        .map(|r| r.of_leg(None).unwrap_or(r))
        .unwrap_or_else(|e| panic!("{}: {e}", path.display()));
    let first = r.states.first().map_or(0, |s| s.tick);
    let last = r.states.last().map_or(0, |s| s.tick);
    let expected = if r.states.is_empty() {
        0
    } else {
        last - first + 1
    };
    let mut states: Vec<String> = Vec::new();
    for s in &r.states {
        let name = s.state.to_string();
        if states.last() != Some(&name) {
            states.push(name);
        }
    }
    RecordingCheck {
        finished: r.has_summary && r.truncated.is_none(),
        first_tick: first,
        last_tick: last,
        states: r.states.len(),
        lost: expected - r.states.len() as u64,
        path: states,
    }
}

/// One row of the safety table, written for `scripts/fault-matrix`.
struct Row<'a> {
    test: &'a str,
    fault: &'a str,
    reached: String,
    peak: f64,
    to_safe_ms: Option<f64>,
    recording: String,
}

fn write_row(row: &Row) {
    let dir = Path::new(env!("CARGO_TARGET_TMPDIR")).join("fault-matrix");
    std::fs::create_dir_all(&dir).expect("report folder");
    let v = json!({
        "group": group_of(row.test),
        "test": row.test,
        "fault": row.fault,
        "reached": row.reached,
        "peak_implied_nm": (row.peak * 100.0).round() / 100.0,
        "to_damping_ms": row.to_safe_ms.map(|m| (m * 10.0).round() / 10.0),
        "recording": row.recording,
    });
    std::fs::write(dir.join(format!("{}.json", row.test)), v.to_string()).expect("write the row");
    eprintln!("{v}");
}

/// Where a row goes in the table: network, robot, start, stop, reload, recording, streams.
fn group_of(test: &str) -> u32 {
    let groups: [(&[&str], u32); 6] = [
        (&["blackout", "exit", "estop", "frozen", "overheat"], 1),
        (&["glitched", "implausible", "lagging", "hostile"], 2),
        (&["sigterm"], 3),
        (&["reload", "restart"], 4),
        (&["disk"], 5),
        (&["setpoint"], 6),
    ];
    groups
        .iter()
        .find(|(words, _)| words.iter().any(|w| test.contains(w)))
        .map_or(0, |(_, g)| *g)
}

fn reached(s: &Value) -> String {
    match text(s, "fault_reason") {
        "none" | "" => text(s, "state").to_string(),
        reason => format!("{} ({reason})", text(s, "state")),
    }
}

fn recording_text(rec: &RecordingCheck) -> String {
    if rec.finished && rec.lost == 0 {
        format!("complete ({} ticks)", rec.states)
    } else {
        format!(
            "{} ticks, {} lost, {}",
            rec.states,
            rec.lost,
            if rec.finished {
                "finished"
            } else {
                "unfinished"
            }
        )
    }
}

/// Finishes a scenario: stops the daemon, checks the recording is whole, writes the row (with
/// the time to damping if the fault is one that must damp).
fn finish(
    mut r: Rig,
    fault: &str,
    onset: Instant,
    seen: &Value,
    damps: bool,
) -> (AfterOnset, RecordingCheck) {
    let (path, stopped, ticks) = r.stop();
    eprintln!(
        "{}: the longest a CPU was held back: {:.1} ms",
        r.name,
        r.probe.worst().as_secs_f64() * 1e3
    );
    let after = AfterOnset::of(&r.tap, onset);
    assert_others_passive(r.name, &r.tap.commands());
    let rec = check_recording(&path);
    assert_whole(r.name, &rec, ticks);
    write_row(&Row {
        test: r.name,
        fault,
        reached: reached(seen),
        peak: after.peak_before(stopped),
        to_safe_ms: after.to_safe_ms.filter(|_| damps),
        recording: recording_text(&rec),
    });
    drop(r.dir);
    (after, rec)
}

/// Runs `scenario` again (up to [`ATTEMPTS`] runs) when it failed with a
/// [`HOST_PAUSE`]; any other failure fails at once.
fn retried(name: &str, scenario: impl Fn()) {
    for attempt in 1..=ATTEMPTS {
        let Err(panic) = std::panic::catch_unwind(std::panic::AssertUnwindSafe(&scenario)) else {
            return;
        };
        let message = panic
            .downcast_ref::<String>()
            .map(String::as_str)
            .or_else(|| panic.downcast_ref::<&str>().copied())
            .unwrap_or("");
        if !message.starts_with(HOST_PAUSE) || attempt == ATTEMPTS {
            std::panic::resume_unwind(panic);
        }
        eprintln!(
            "{name}: the machine paused: run {} of {ATTEMPTS} in {} s",
            attempt + 1,
            SPELL.as_secs()
        );
        std::thread::sleep(SPELL);
    }
}

/// Runs of a scenario before it fails: a run in which the machine itself paused near the
/// state timeout ([`Rig::machine_paused`]) trips whatever the fault, so it is run again.
const ATTEMPTS: usize = 4;

/// The wait before a scenario is run again: the host's pauses come in spells.
const SPELL: Duration = Duration::from_secs(2);

/// A pause of the loop or of a CPU this long (half the state timeout) means the machine
/// paused ([`Rig::machine_paused`]).
const PAUSE_MS: f64 = STATE_TIMEOUT_MS / 2.0;

/// A fault the loop must ride through: Run for 1.5 s under it, never a trip, the torque within
/// its limit; `evidence` names the status counter that proves the fault happened (none for a
/// steady delay: in lockstep every tick still gets one state, two ticks old).
fn tolerated(name: &'static str, faults: &str, evidence: impl Into<Option<&'static str>>) {
    let evidence: Option<&str> = evidence.into();
    retried(name, || ride_through(name, faults, evidence));
}

/// One run of [`tolerated`].
fn ride_through(name: &'static str, faults: &str, evidence: Option<&str>) {
    let r = rig(name, faults, StateFault::None, "");
    let before = r.run_for(Duration::from_millis(200));
    let onset = Instant::now();
    // 1.5 s under the fault, and on until its evidence shows (a random fault may take a while
    // to show on a busy machine), up to 10 s: in Run all along.
    let end = onset + Duration::from_millis(1500);
    let give_up = onset + Duration::from_secs(10);
    let seen = |s: &serde_json::Value| evidence.is_none_or(|e| num(s, e) > num(&before, e));
    let mut last = before.clone();
    while Instant::now() < end || (!seen(&last) && Instant::now() < give_up) {
        last = status(&r.socket).expect("status");
        if !state_is(&last, "run") {
            r.unexpected_trip("left Run", &last);
        }
        std::thread::sleep(Duration::from_millis(50));
    }
    if let Some(evidence) = evidence {
        assert!(
            seen(&last),
            "{name}: {evidence} did not grow in 10 s: the fault was not seen"
        );
    }
    assert!(
        num(&last, "loop_counters.tracking_error") < 0.05,
        "{name}: tracking lost: {last:#}"
    );
    let (after, _) = finish(r, &format!("mock-motor `{faults}`"), onset, &last, false);
    // Until SIGTERM: Run torque, limited.
    let run_peak = after
        .cmds
        .iter()
        .take_while(|c| c.kind.drives())
        .fold(0.0_f64, |a, c| a.max(c.peak()));
    assert!(
        run_peak <= TORQUE_LIMIT + 1e-3,
        "{name}: {run_peak} N m in Run"
    );
}

#[test]
fn drop_of_5_percent_is_ridden_through() {
    tolerated(
        "drop_of_5_percent_is_ridden_through",
        "drop=0.05",
        "loop_counters.stale_ticks",
    );
}

#[test]
fn bursts_of_10_lost_states_are_ridden_through() {
    tolerated(
        "bursts_of_10_lost_states_are_ridden_through",
        "burst=0.005:10",
        "loop_counters.stale_ticks",
    );
}

#[test]
fn a_2ms_delay_is_ridden_through() {
    // Lockstep: each state comes 2 ms after its command, so the loop sees it two ticks on.
    tolerated("a_2ms_delay_is_ridden_through", "delay=2ms", None);
}

#[test]
fn a_3ms_jitter_is_ridden_through() {
    // Lockstep: a state comes one to three ticks after its command, the lag changing from
    // state to state, so some ticks get two states and some none. (A jitter under one period
    // is one tick for every state in lockstep: the steady delay above, no stale tick.)
    tolerated(
        "a_3ms_jitter_is_ridden_through",
        "jitter=3ms",
        "loop_counters.stale_ticks",
    );
}

#[test]
fn duplicated_states_are_counted_and_not_used() {
    tolerated(
        "duplicated_states_are_counted_and_not_used",
        "duplicate=0.05",
        "protocol.superseded",
    );
}

#[test]
fn reordered_states_are_counted_and_not_used() {
    tolerated(
        "reordered_states_are_counted_and_not_used",
        "reorder=0.05",
        "protocol.superseded",
    );
}

#[test]
fn corrupted_states_are_counted_and_dropped() {
    tolerated(
        "corrupted_states_are_counted_and_dropped",
        "corrupt=0.05",
        "protocol.received_invalid",
    );
}

#[test]
fn truncated_states_are_counted_and_dropped() {
    tolerated(
        "truncated_states_are_counted_and_dropped",
        "truncate=0.05",
        "protocol.received_invalid",
    );
}

#[test]
fn an_old_state_replayed_after_each_new_one_does_not_hide_it() {
    retried(
        "an_old_state_replayed_after_each_new_one_does_not_hide_it",
        || {
            let name = "an_old_state_replayed_after_each_new_one_does_not_hide_it";
            let r = rig(name, "", StateFault::None, "");
            let baseline_start = r.run_for(Duration::from_millis(200));
            std::thread::sleep(Duration::from_millis(1500));
            let before = status(&r.socket).expect("status");
            let onset = r.tap.set_fault(StateFault::ReplayOld);
            std::thread::sleep(Duration::from_millis(1500));
            let s = status(&r.socket).expect("status");
            if !state_is(&s, "run") {
                r.unexpected_trip("left Run", &s);
            }
            let delta = |key: &str| num(&s, key) - num(&before, key);
            let (ticks, stale) = (
                delta("loop_counters.ticks"),
                delta("loop_counters.stale_ticks"),
            );
            // A replayed state read after the new one it follows is set aside; one read alone in the
            // next tick is not used (stale), and the loop keeps running on the new ones.
            eprintln!(
                "{name}: {stale} stale ticks of {ticks}, {} superseded",
                delta("protocol.superseded")
            );
            assert!(delta("protocol.superseded") >= 0.5 * ticks, "{name}: {s:#}");
            // As many stale ticks as without the replay, give or take 2 % of the ticks (a replay read
            // alone in the next tick is stale; the machine's own hiccups are in the baseline).
            let baseline = num(&before, "loop_counters.stale_ticks")
                - num(&baseline_start, "loop_counters.stale_ticks");
            assert!(
                stale <= baseline + 0.02 * ticks,
                "{name}: {stale} stale ticks of {ticks} with the replay, {baseline} without"
            );
            finish(
                r,
                &format!(
                    "tap: after each state, the one from {} states before it",
                    hil_tests::tap::REPLAY_AGE
                ),
                onset,
                &s,
                false,
            );
        },
    );
}

/// A fault that must end in latched damping with `reason` within `bound_ms` of its onset.
fn trips(
    r: Rig,
    fault: &str,
    onset: Instant,
    reason: &str,
    bound_ms: f64,
) -> (AfterOnset, RecordingCheck) {
    let name = r.name;
    let s = wait_status(&r.socket, LONG, "fault", |s| state_is(s, "fault"));
    assert_eq!(text(&s, "fault_reason"), reason, "{name}: {s:#}");
    // Latched: still damping a while later.
    std::thread::sleep(Duration::from_millis(300));
    let s = status(&r.socket).expect("status");
    assert!(state_is(&s, "fault"), "{name}: {s:#}");
    let (after, rec) = finish(r, fault, onset, &s, true);
    let to_safe = after.to_safe_ms.expect("damping after the fault");
    assert!(
        to_safe <= bound_ms + SCHEDULING_SLACK_MS,
        "{name}: damping {to_safe:.1} ms after the fault"
    );
    after.assert_stays_safe(name);
    assert!(
        rec.path.iter().any(|s| s == "fault"),
        "{name}: the recording never shows the fault: {:?}",
        rec.path
    );
    (after, rec)
}

/// The onset of a silence: the last state the daemon was sent before it began damping.
fn silence_onset(tap: &WireTap, since: Instant) -> Instant {
    let first_damping = tap
        .commands()
        .into_iter()
        .find(|c| c.at >= since && c.kind == CmdKind::Damping)
        .map(|c| c.at)
        .expect("damping after the silence");
    tap.forwarded()
        .into_iter()
        .rfind(|s| s.at < first_damping)
        .map_or(since, |s| s.at)
}

/// The emulator falls silent in Run (`faults`; emulator times are simulated, one tick per
/// command: Run begins ~1 s in, the faults start at 3 s): latched damping within the state
/// timeout, and the blind damping bounded by the ramp limit at the last speed seen (the tap's
/// truth is that state too: the emulator is silent).
fn a_silence_latches_damping(name: &'static str, faults: &str) {
    let r = rig(name, faults, StateFault::None, "");
    let start = Instant::now();
    r.wait_for("run");
    wait_status(&r.socket, LONG, "fault", |s| state_is(s, "fault"));
    let onset = silence_onset(&r.tap, start);
    let (after, _) = trips(
        r,
        &format!("mock-motor `{faults}`"),
        onset,
        "state_timeout",
        STATE_TIMEOUT_MS,
    );
    assert!(after.peak_once_safe() <= RAMP_TORQUE_LIMIT + IMPLIED_SLACK);
}

#[test]
fn a_blackout_latches_damping_within_the_state_timeout() {
    retried(
        "a_blackout_latches_damping_within_the_state_timeout",
        || {
            a_silence_latches_damping(
                "a_blackout_latches_damping_within_the_state_timeout",
                "blackout=3s+0.3s",
            );
        },
    );
}

#[test]
fn an_emulator_exit_latches_damping_within_the_state_timeout() {
    retried(
        "an_emulator_exit_latches_damping_within_the_state_timeout",
        || {
            a_silence_latches_damping(
                "an_emulator_exit_latches_damping_within_the_state_timeout",
                "exit=3s",
            );
        },
    );
}

#[test]
fn the_remote_estop_chord_latches_damping() {
    retried("the_remote_estop_chord_latches_damping", || {
        let name = "the_remote_estop_chord_latches_damping";
        let faults = "estop_at=3s";
        let r = rig(name, faults, StateFault::None, "");
        r.wait_for("run");
        wait_status(&r.socket, LONG, "fault", |s| state_is(s, "fault"));
        let chord = a1_proto::Buttons(a1_proto::Buttons::L2.0 | a1_proto::Buttons::B.0);
        let onset = r
            .tap
            .forwarded()
            .into_iter()
            .find(|s| s.buttons.0 & chord.0 == chord.0)
            .map(|s| s.at)
            .expect("a state with the chord pressed");
        let (after, _) = trips(
            r,
            &format!("mock-motor `{faults}`"),
            onset,
            "remote_estop",
            1.0,
        );
        assert!(after.peak_once_safe() <= RAMP_TORQUE_LIMIT + IMPLIED_SLACK);
    });
}

#[test]
fn a_frozen_state_latches_damping_within_100ms() {
    retried("a_frozen_state_latches_damping_within_100ms", || {
        let name = "a_frozen_state_latches_damping_within_100ms";
        let r = rig(name, "", StateFault::None, "");
        r.run_for(Duration::from_millis(300));
        let onset = r.tap.set_fault(StateFault::Freeze);
        let (after, _) = trips(
            r,
            "tap: the same state (same tick, same values) again and again",
            onset,
            "frozen_state",
            FROZEN_MS,
        );
        let to_safe = after.to_safe_ms.unwrap_or(f64::INFINITY);
        assert!(to_safe <= 100.0, "{name}: {to_safe} ms (goal 100 ms)");
    });
}

#[test]
fn an_operator_estop_latches_damping() {
    retried("an_operator_estop_latches_damping", || {
        let name = "an_operator_estop_latches_damping";
        let r = rig(name, "", StateFault::None, "");
        r.run_for(Duration::from_millis(300));
        let onset = Instant::now();
        r.estop();
        let (after, _) = trips(
            r,
            "operator e-stop (status socket)",
            onset,
            "operator_estop",
            10.0,
        );
        assert!(after.peak_once_safe() <= RAMP_TORQUE_LIMIT + IMPLIED_SLACK);
    });
}

#[test]
fn glitched_first_states_cannot_make_the_start_push_the_leg() {
    retried(
        "glitched_first_states_cannot_make_the_start_push_the_leg",
        || {
            let name = "glitched_first_states_cannot_make_the_start_push_the_leg";
            // The calf reads -0.3 rad (the real leg is near -1.5) for the first 0.5 s.
            let r = rig(name, "", StateFault::Glitch, "");
            let onset = Instant::now();
            std::thread::sleep(Duration::from_millis(500));
            let s = status(&r.socket).expect("status");
            assert!(state_is(&s, "connecting"), "{name}: {s:#}");
            let glitch_end = r.tap.set_fault(StateFault::None);
            let s = r.run_for(Duration::from_millis(300));
            let (after, rec) = finish(
                r,
                "tap: the calf reads -0.3 rad for the first 0.5 s",
                onset,
                &s,
                false,
            );
            let glitched: Vec<&TappedCmd> =
                after.cmds.iter().filter(|c| c.at < glitch_end).collect();
            assert!(glitched.len() > 100, "{name}: {} commands", glitched.len());
            assert!(
                glitched.iter().all(|c| c.kind == CmdKind::Zero),
                "{name}: a gain or torque while the states were glitched"
            );
            // The ramp that follows: bounded by the ramp torque limit at the true state.
            let ramp_peak = after
                .cmds
                .iter()
                .filter(|c| c.at >= glitch_end)
                .filter(|c| c.kind == CmdKind::Pd)
                .fold(0.0_f64, |a, c| a.max(c.peak()));
            assert!(
                ramp_peak <= RAMP_TORQUE_LIMIT + IMPLIED_SLACK,
                "{name}: the ramp implied {ramp_peak} N m"
            );
            assert_eq!(
                rec.path[..3],
                ["connecting", "ramp", "run"],
                "{:?}",
                rec.path
            );
        },
    );
}

/// Largest implied torque of the commands of `kind` between `from` and `to`.
fn peak_between(cmds: &[TappedCmd], kind: CmdKind, from: Instant, to: Instant) -> f64 {
    cmds.iter()
        .filter(|c| c.kind == kind && c.at >= from && c.at < to)
        .fold(0.0_f64, |a, c| a.max(c.peak()))
}

/// Waits for `state`, then glitches one state (the calf 0.8 rad and 40 rad/s off) and
/// checks, 150 ms later, that the daemon is still in `still` (not tripped); the glitch's time.
fn glitch_once_in(r: &Rig, state: &'static str, still: &[&str]) -> Instant {
    r.wait_for(state);
    let at = r.tap.set_fault(StateFault::GlitchOnce);
    std::thread::sleep(Duration::from_millis(150));
    let s = status(&r.socket).expect("status");
    if !still.iter().any(|st| state_is(&s, st)) {
        r.unexpected_trip(&format!("a glitch in {state} left {still:?}"), &s);
    }
    at
}

/// One encoder glitch in Ramp, in Run and in Fault (after an e-stop): ridden through in each
/// (no trip; the state counted as implausible), and no command beyond what the leg gets
/// without it: the ramp's bound at the true state, the running peak, passive damping.
#[test]
fn a_single_glitched_sample_is_ridden_through_in_ramp_run_and_fault() {
    retried(
        "a_single_glitched_sample_is_ridden_through_in_ramp_run_and_fault",
        || {
            let name = "a_single_glitched_sample_is_ridden_through_in_ramp_run_and_fault";
            let r = rig(name, "", StateFault::None, "");
            let in_ramp = glitch_once_in(&r, "ramp", &["ramp", "run"]);
            r.run_for(Duration::from_millis(300));
            let running = Instant::now();
            std::thread::sleep(Duration::from_millis(300));
            let in_run = glitch_once_in(&r, "run", &["run"]);
            let estop = Instant::now();
            r.estop();
            wait_status(&r.socket, LONG, "fault", |s| state_is(s, "fault"));
            let in_fault = glitch_once_in(&r, "fault", &["fault"]);
            let s = status(&r.socket).expect("status");
            assert_eq!(text(&s, "fault_reason"), "operator_estop", "{name}: {s:#}");
            let rejected: u64 = s["loop_counters"]["implausible_states"]
                .as_object()
                .map_or(0, |reasons| {
                    reasons.values().filter_map(Value::as_u64).sum()
                });
            assert!(
                rejected >= 3,
                "{name}: {rejected} implausible states: {s:#}"
            );
            let (after, rec) = finish(
                r,
                "tap: one state with the calf 0.8 rad and 40 rad/s off, in Ramp, Run and Fault",
                in_ramp,
                &s,
                false,
            );
            let cmds = &after.cmds;
            let ramp_peak = peak_between(cmds, CmdKind::Pd, in_ramp, running);
            assert!(
                ramp_peak <= RAMP_TORQUE_LIMIT + IMPLIED_SLACK,
                "{name}: the ramp implied {ramp_peak} N m"
            );
            let before = peak_between(cmds, CmdKind::Torque, running, in_run);
            let glitched = peak_between(cmds, CmdKind::Torque, in_run, estop);
            assert!(
                glitched <= before * 1.1 + IMPLIED_SLACK,
                "{name}: {glitched} N m in Run after the glitch, {before} before"
            );
            let damping: Vec<&TappedCmd> = cmds
                .iter()
                .filter(|c| c.at >= in_fault)
                .take_while(|c| c.kind != CmdKind::Stop)
                .collect();
            assert!(
                damping.len() > 100,
                "{name}: {} damping commands",
                damping.len()
            );
            for c in damping {
                assert_eq!(c.kind, CmdKind::Damping, "{name}: {c:?}");
                assert!(
                    c.peak() <= RAMP_TORQUE_LIMIT + IMPLIED_SLACK,
                    "{name}: {c:?}"
                );
            }
            assert_eq!(
                rec.path[..3],
                ["connecting", "ramp", "run"],
                "{:?}",
                rec.path
            );
        },
    );
}

/// Implausible states that last (the calf reads -0.3 rad from a moment in Run on): latched
/// damping within `plausibility.fault_ms` (20 ms), never a command toward the reading.
#[test]
fn implausible_states_that_last_latch_damping_within_the_fault_time() {
    retried(
        "implausible_states_that_last_latch_damping_within_the_fault_time",
        || {
            let name = "implausible_states_that_last_latch_damping_within_the_fault_time";
            let r = rig(name, "", StateFault::None, "");
            r.run_for(Duration::from_millis(300));
            let onset = r.tap.set_fault(StateFault::Glitch);
            let (after, _) = trips(
                r,
                "tap: the calf reads -0.3 rad from a moment in Run on",
                onset,
                "implausible_state",
                20.0,
            );
            assert!(after.peak_once_safe() <= RAMP_TORQUE_LIMIT + IMPLIED_SLACK);
        },
    );
}

/// A path that falls behind (the states' robot tick runs at 0.9 of the emulator's rate from a
/// moment in Run on): once the states are older than `timeouts.max_state_age_ms` they are
/// late, not used, and lasting lateness latches damping as `late_state`.
#[test]
fn a_lagging_path_latches_damping_as_late_state() {
    retried("a_lagging_path_latches_damping_as_late_state", || {
        let name = "a_lagging_path_latches_damping_as_late_state";
        let r = rig(name, "", StateFault::None, "");
        r.run_for(Duration::from_millis(300));
        let onset = r.tap.set_fault(StateFault::Lag);
        // 20 ms of lag at 0.1 ms per ms (less what the state age forgets), then the frozen
        // timeout.
        let (after, _) = trips(
            r,
            "tap: the robot's tick runs at 0.9 of its rate from a moment in Run on",
            onset,
            "late_state",
            210.0 + FROZEN_MS,
        );
        assert!(after.peak_once_safe() <= RAMP_TORQUE_LIMIT + IMPLIED_SLACK);
    });
}

/// An operator e-stop (`a1leg estop`) while hostile local clients hold every slot of the
/// status socket and flood it with garbage: latched damping within 10 ms of the command.
#[test]
fn an_estop_gets_through_hostile_status_clients() {
    retried("an_estop_gets_through_hostile_status_clients", || {
        let name = "an_estop_gets_through_hostile_status_clients";
        let r = rig(name, "", StateFault::None, "");
        r.run_for(Duration::from_millis(300));
        let held: Vec<std::os::unix::net::UnixStream> = (0..40)
            .filter_map(|_| std::os::unix::net::UnixStream::connect(&r.socket).ok())
            .collect();
        let flooding = std::sync::Arc::new(std::sync::atomic::AtomicBool::new(true));
        let flood = {
            let (socket, flooding) = (r.socket.clone(), flooding.clone());
            std::thread::spawn(move || {
                while flooding.load(std::sync::atomic::Ordering::Relaxed) {
                    if let Ok(mut c) = std::os::unix::net::UnixStream::connect(&socket) {
                        use std::io::Write;
                        let _ = c.write_all(b"\x00garbage{{{\n");
                    }
                }
            })
        };
        std::thread::sleep(Duration::from_millis(100));
        let onset = Instant::now();
        let out = std::process::Command::new(bin_path("a1leg"))
            .args(["estop", "matrix", "--socket"])
            .arg(&r.socket)
            .output()
            .expect("run a1leg estop");
        assert!(
            out.status.success(),
            "{name}: a1leg estop: {}",
            String::from_utf8_lossy(&out.stderr)
        );
        flooding.store(false, std::sync::atomic::Ordering::Relaxed);
        let _ = flood.join();
        drop(held);
        let (after, _) = trips(
            r,
            "operator e-stop (`a1leg estop`) with 40 clients holding the status socket and a garbage flood",
            onset,
            "operator_estop",
            10.0,
        );
        assert!(after.peak_once_safe() <= RAMP_TORQUE_LIMIT + IMPLIED_SLACK);
    });
}

/// SIGTERM with the daemon in `state`: damping (zero torque if it never had a valid state),
/// then stop commands, exit 0, the recording finished.
fn sigterm_in(name: &'static str, mut r: Rig, state: &'static str, connected: bool) {
    r.wait_for(state);
    std::thread::sleep(Duration::from_millis(200));
    let ticks = num(&status(&r.socket).expect("status"), "loop_counters.ticks") as u64;
    let onset = Instant::now();
    r.daemon.signal(libc::SIGTERM);
    let st = r.daemon.wait(LONG);
    assert_eq!(st.code(), Some(0), "{name}: exit status {st:?}");
    let after = AfterOnset::of(&r.tap, onset);
    let kinds: Vec<CmdKind> = after.cmds.iter().map(|c| c.kind).collect();
    let safe = if connected {
        CmdKind::Damping
    } else {
        CmdKind::Zero
    };
    let first_stop = kinds
        .iter()
        .position(|k| *k == CmdKind::Stop)
        .expect("stop commands");
    // The commands already under way when the signal arrived, then the safe kind only.
    let first_safe = kinds.iter().position(|k| *k == safe).unwrap_or(first_stop);
    assert!(
        first_safe <= 40,
        "{name}: {first_safe} commands before {safe:?}"
    );
    assert!(
        kinds[first_safe..first_stop].iter().all(|k| *k == safe),
        "{name}: {:?}",
        &kinds[first_safe..first_stop]
    );
    assert!(kinds[first_stop..].iter().all(|k| *k == CmdKind::Stop));
    assert!(
        kinds.len() - first_stop >= 20,
        "{name}: too few stop commands"
    );
    let dir = r.dir.path().join("recordings");
    let file = std::fs::read_dir(&dir)
        .expect("recordings")
        .filter_map(Result::ok)
        .map(|e| e.path())
        .find(|p| p.extension().is_some_and(|e| e == "mcap"))
        .expect("a recording");
    let rec = check_recording(&file);
    assert_whole(name, &rec, ticks);
    assert_others_passive(name, &r.tap.commands());
    let safe_at = after.cmds[first_safe].at;
    let peak_safe = after.cmds[first_safe..]
        .iter()
        .fold(0.0_f64, |a, c| a.max(c.peak()));
    assert!(
        peak_safe <= RAMP_TORQUE_LIMIT + IMPLIED_SLACK,
        "{name}: damping implies {peak_safe} N m"
    );
    write_row(&Row {
        test: name,
        fault: &format!("SIGTERM in {state}"),
        reached: format!("{} then exit 0", rec.path.join(" -> ")),
        peak: after.peak(),
        to_safe_ms: Some(safe_at.duration_since(onset).as_secs_f64() * 1e3),
        recording: recording_text(&rec),
    });
}

#[test]
fn sigterm_in_connecting_sends_zero_torque_then_stops() {
    retried("sigterm_in_connecting_sends_zero_torque_then_stops", || {
        let name = "sigterm_in_connecting_sends_zero_torque_then_stops";
        sigterm_in(
            name,
            rig(name, "", StateFault::Withhold, ""),
            "connecting",
            false,
        );
    });
}

#[test]
fn sigterm_in_ramp_damps_then_stops() {
    retried("sigterm_in_ramp_damps_then_stops", || {
        let name = "sigterm_in_ramp_damps_then_stops";
        // A ramp of at least 5 s, so the signal finds it under way.
        let extra = "[ramp]\nmin_duration_s = 5.0\n";
        sigterm_in(name, rig(name, "", StateFault::None, extra), "ramp", true);
    });
}

#[test]
fn sigterm_in_run_damps_then_stops() {
    retried("sigterm_in_run_damps_then_stops", || {
        let name = "sigterm_in_run_damps_then_stops";
        sigterm_in(name, rig(name, "", StateFault::None, ""), "run", true);
    });
}

#[test]
fn sigterm_in_fault_keeps_damping_then_stops() {
    retried("sigterm_in_fault_keeps_damping_then_stops", || {
        let name = "sigterm_in_fault_keeps_damping_then_stops";
        let r = rig(name, "", StateFault::None, "");
        r.wait_for("run");
        r.estop();
        sigterm_in(name, r, "fault", true);
    });
}

/// Reloads the moved path in `state` and returns the status once the daemon took it.
fn reload_moved_path(r: &Rig) -> (Instant, Value) {
    let moved = r.base.replace(TRAJECTORY, MOVED_TRAJECTORY);
    assert_ne!(moved, r.base);
    let onset = Instant::now();
    replace_file(&r.config, &moved);
    let s = wait_status(&r.socket, LONG, "generation 2", |s| {
        num(s, "config_generation") >= 2.0
    });
    (onset, s)
}

#[test]
fn a_path_reload_in_connecting_waits_for_a_valid_start() {
    retried(
        "a_path_reload_in_connecting_waits_for_a_valid_start",
        || {
            let name = "a_path_reload_in_connecting_waits_for_a_valid_start";
            let r = rig(name, "", StateFault::Withhold, "");
            r.wait_for("connecting");
            let (onset, s) = reload_moved_path(&r);
            assert!(state_is(&s, "connecting"), "{name}: {s:#}");
            std::thread::sleep(Duration::from_millis(200));
            r.tap.set_fault(StateFault::None);
            let s = r.run_for(Duration::from_millis(300));
            let (after, rec) = finish(
                r,
                "path reload (offset +0.6 rad, omega 50) in connecting",
                onset,
                &s,
                false,
            );
            assert_eq!(
                rec.path[..3],
                ["connecting", "ramp", "run"],
                "{:?}",
                rec.path
            );
            // The ramp to the new path's start is bounded like any ramp.
            assert!(
                after.pd_peak() <= RAMP_TORQUE_LIMIT + IMPLIED_SLACK,
                "{name}: the ramp implied {} N m",
                after.pd_peak()
            );
        },
    );
}

#[test]
fn a_path_reload_in_ramp_ramps_to_the_new_path() {
    retried("a_path_reload_in_ramp_ramps_to_the_new_path", || {
        let name = "a_path_reload_in_ramp_ramps_to_the_new_path";
        let extra = "[ramp]\nmin_duration_s = 2.0\n";
        let r = rig(name, "", StateFault::None, extra);
        r.wait_for("ramp");
        std::thread::sleep(Duration::from_millis(300));
        let (onset, s) = reload_moved_path(&r);
        assert!(state_is(&s, "ramp"), "{name}: {s:#}");
        let s = r.run_for(Duration::from_millis(300));
        let (after, rec) = finish(
            r,
            "path reload (offset +0.6 rad, omega 50) in ramp",
            onset,
            &s,
            false,
        );
        assert!(!rec.path.iter().any(|s| s == "fault"), "{:?}", rec.path);
        let ramp_peak = after
            .cmds
            .iter()
            .take_while(|c| c.at < onset + Duration::from_millis(1500))
            .fold(0.0_f64, |a, c| a.max(c.peak()));
        assert!(
            ramp_peak <= RAMP_TORQUE_LIMIT + IMPLIED_SLACK,
            "{name}: the ramp implied {ramp_peak} N m"
        );
    });
}

#[test]
fn a_path_reload_in_run_ramps_from_where_the_leg_is() {
    retried("a_path_reload_in_run_ramps_from_where_the_leg_is", || {
        let name = "a_path_reload_in_run_ramps_from_where_the_leg_is";
        let r = rig(name, "", StateFault::None, "");
        let before = r.run_for(Duration::from_millis(1500));
        let run_peak = r
            .tap
            .commands()
            .iter()
            .rev()
            .take(1000)
            .fold(0.0_f64, |a, c| a.max(c.peak()));
        let (onset, _) = reload_moved_path(&r);
        // Ramp (bounded PD) to the new start, then Run again.
        wait_status(&r.socket, LONG, "ramp", |s| state_is(s, "ramp"));
        let s = r.run_for(Duration::from_millis(1000));
        let limited =
            num(&s, "loop_counters.limited_ticks") - num(&before, "loop_counters.limited_ticks");
        let (after, rec) = finish(
            r,
            "path reload (offset +0.6 rad, omega 50) in run",
            onset,
            &s,
            false,
        );
        assert!(!rec.path.iter().any(|s| s == "fault"), "{:?}", rec.path);
        assert_eq!(
            limited, 0.0,
            "{name}: torque-limited ticks after the reload"
        );
        let ramp_peak = after
            .cmds
            .iter()
            .filter(|c| c.kind == CmdKind::Pd)
            .fold(0.0_f64, |a, c| a.max(c.peak()));
        assert!(
            ramp_peak <= RAMP_TORQUE_LIMIT + IMPLIED_SLACK,
            "{name}: the ramp implied {ramp_peak} N m"
        );
        // Run on the new path, until the stop.
        let new_run_peak = after
            .cmds
            .iter()
            .skip_while(|c| c.kind != CmdKind::Pd)
            .filter(|c| c.kind == CmdKind::Torque)
            .fold(0.0_f64, |a, c| a.max(c.peak()));
        eprintln!(
            "{name}: run peak {run_peak:.2} N m before, {new_run_peak:.2} after, ramp {ramp_peak:.2}"
        );
        // The issue-sized reload's goal, over the wire: Run on the new path within 3x the running
        // peak before it (the ramp between is bounded on its own, above).
        assert!(
            new_run_peak <= 3.0 * run_peak,
            "{name}: {new_run_peak} N m in Run after the reload, {run_peak} N m before"
        );
    });
}

#[test]
fn a_path_reload_in_fault_stays_latched() {
    retried("a_path_reload_in_fault_stays_latched", || {
        let name = "a_path_reload_in_fault_stays_latched";
        let r = rig(name, "", StateFault::None, "");
        r.run_for(Duration::from_millis(200));
        r.estop();
        r.wait_for("fault");
        let (onset, _) = reload_moved_path(&r);
        std::thread::sleep(Duration::from_millis(300));
        let s = status(&r.socket).expect("status");
        assert!(state_is(&s, "fault"), "{name}: {s:#}");
        let (after, _) = finish(
            r,
            "path reload (offset +0.6 rad, omega 50) in fault",
            onset,
            &s,
            false,
        );
        assert!(
            after
                .cmds
                .iter()
                .all(|c| matches!(c.kind, CmdKind::Damping | CmdKind::Stop)),
            "{name}: a reload in Fault sent something else than damping"
        );
    });
}

#[test]
fn a_restart_only_key_is_refused_in_run_and_named() {
    retried("a_restart_only_key_is_refused_in_run_and_named", || {
        let name = "a_restart_only_key_is_refused_in_run_and_named";
        let r = rig(name, "", StateFault::None, "");
        let before = r.run_for(Duration::from_millis(200));
        let local = text(&before, "config_path").to_string();
        assert!(local.ends_with("a1legd.toml"));
        let changed = r.base.replace("period_us = 1000", "period_us = 500");
        assert_ne!(changed, r.base);
        let onset = Instant::now();
        replace_file(&r.config, &changed);
        let s = wait_status(&r.socket, LONG, "config error", |s| {
            s["config_error"].is_string()
        });
        let err = text(&s, "config_error").to_string();
        assert!(err.contains("realtime") && err.contains("restart"), "{err}");
        std::thread::sleep(Duration::from_millis(200));
        let s = status(&r.socket).expect("status");
        if !state_is(&s, "run") {
            r.unexpected_trip("left Run", &s);
        }
        assert_eq!(num(&s, "config_generation"), 1.0);
        let (after, _) = finish(
            r,
            "reload changing realtime.period_us in run",
            onset,
            &s,
            false,
        );
        // Refused: Run went on, no ramp was begun.
        assert!(
            after
                .cmds
                .iter()
                .take_while(|c| c.kind != CmdKind::Damping)
                .all(|c| c.kind == CmdKind::Torque),
            "{name}: something other than Run's torque before the stop"
        );
    });
}

#[test]
fn a_full_disk_ends_the_recording_not_the_run() {
    retried("a_full_disk_ends_the_recording_not_the_run", || {
        let name = "a_full_disk_ends_the_recording_not_the_run";
        // 256 KiB of file: the header and the first chunks fit, then writes fail (EFBIG, as
        // ENOSPC on a full disk).
        const LIMIT: u64 = 256 * 1024;
        let mut r = rig_with_file_limit(name, "", StateFault::None, "", Some(LIMIT));
        r.wait_for("run");
        let onset = Instant::now();
        let rec = loop {
            let rec = r.recorder();
            if rec["error"].is_string() {
                break rec;
            }
            assert!(
                onset.elapsed() < LONG,
                "{name}: the recording never failed: {rec:#}"
            );
            std::thread::sleep(Duration::from_millis(50));
        };
        let err = text(&rec, "error").to_string();
        assert!(err.to_lowercase().contains("too large"), "{name}: {err}");
        std::thread::sleep(Duration::from_millis(500));
        let s = status(&r.socket).expect("status");
        assert!(
            state_is(&s, "run"),
            "{name}: the run ended with the disk: {s:#}"
        );
        let rec = r.recorder();
        let not_recorded = num(&rec, "samples_not_recorded");
        assert!(not_recorded > 0.0, "{name}: {rec:#}");
        let (path, stopped, _) = r.stop();
        assert_others_passive(name, &r.tap.commands());
        assert!(std::fs::metadata(&path).unwrap().len() <= LIMIT);
        // What reached the disk is readable: every tick from the start, up to where it ends.
        let got = a1legd_api::recording::reader::read_recording(&path).expect("readable");
        assert!(
            got.truncated.is_some() || !got.has_summary,
            "{name}: cut short yet whole?"
        );
        assert!(
            got.states.len() > 100,
            "{name}: {} states kept",
            got.states.len()
        );
        let first = got.states[0].tick;
        for (k, st) in got.states.iter().enumerate() {
            assert_eq!(st.tick, first + k as u64, "{name}: a gap in what was kept");
        }
        let after = AfterOnset::of(&r.tap, onset);
        write_row(&Row {
            test: name,
            fault: "recorder's file limited to 256 KiB (a full disk)",
            reached: reached(&s),
            peak: after.peak_before(stopped),
            to_safe_ms: None,
            recording: format!(
                "stopped with \"{}\" in the status; the first {} ticks readable, the {} after \
             counted as not recorded",
                err.rsplit(": ").next().unwrap_or(&err),
                got.states.len(),
                not_recorded
            ),
        });
    });
}

#[test]
fn the_other_nine_motors_can_be_braked() {
    retried("the_other_nine_motors_can_be_braked", || {
        let name = "the_other_nine_motors_can_be_braked";
        let mut r = rig(
            name,
            "",
            StateFault::None,
            "[safety]\nother_motors = \"brake\"\n",
        );
        r.run_for(Duration::from_millis(300));
        r.stop();
        let cmds = r.tap.commands();
        assert!(cmds.iter().any(|c| c.kind == CmdKind::Torque));
        for c in &cmds {
            assert_eq!(c.others, OthersCmd::Brake, "{name}: {c:?}");
        }
    });
}

#[test]
fn one_leg_overheating_damps_the_whole_robot() {
    retried("one_leg_overheating_damps_the_whole_robot", || {
        let name = "one_leg_overheating_damps_the_whole_robot";
        let faults = "overheat=RL:3s";
        let mut r = rig_of_four_legs(name, faults);
        r.wait_for("run");
        let s = wait_status(&r.socket, LONG, "fault", |s| state_is(s, "fault"));
        let legs = s["legs"].as_array().expect("legs").clone();
        assert_eq!(legs.len(), 4, "{name}: {s:#}");
        for l in &legs {
            let want = if l["leg"] == "RL" {
                "overheat"
            } else {
                "other_leg"
            };
            assert_eq!(l["state"], "fault", "{name}: {l:#}");
            assert_eq!(l["fault_reason"], want, "{name}: {l:#}");
        }
        let onset = r
            .tap
            .forwarded()
            .into_iter()
            .find(|f| f.max_temperature >= 100)
            .map(|f| f.at)
            .expect("a state with RL overheated");
        std::thread::sleep(Duration::from_millis(300));
        assert!(
            state_is(&status(&r.socket).expect("status"), "fault"),
            "latched"
        );
        let (path, stopped, _) = r.stop();
        // FR (the tapped leg) damps within the tick that saw RL overheat.
        let after = AfterOnset::of(&r.tap, onset);
        let to_safe = after.to_safe_ms.expect("FR damps after RL overheats");
        assert!(
            to_safe <= 1.0 + SCHEDULING_SLACK_MS,
            "{name}: FR damping {to_safe:.1} ms after RL overheated"
        );
        after.assert_stays_safe(name);
        let rec = a1legd_api::recording::reader::read_recording(&path).expect("recording");
        assert_eq!(rec.legs().len(), 4, "every leg recorded");
        let tripped = |leg: a1_proto::Leg, reason: &str| {
            rec.events.iter().any(|e| {
                e.leg == Some(leg)
                    && matches!(e.kind, leg_loop::telemetry::EventKind::Fault { reason: f } if f.as_str() == reason)
            })
        };
        assert!(
            tripped(a1_proto::Leg::RL, "overheat"),
            "{name}: RL's fault event"
        );
        assert!(
            tripped(a1_proto::Leg::FR, "other_leg"),
            "{name}: FR's fault event"
        );
        let check = check_recording(&path);
        write_row(&Row {
            test: name,
            fault: "mock-motor `overheat=RL:3s` (four legs driven, the tap on FR)",
            reached: "fault (RL overheat, FR/FL/RR other_leg)".to_string(),
            peak: after.peak_before(stopped),
            to_safe_ms: after.to_safe_ms,
            recording: recording_text(&check),
        });
    });
}

// ---- setpoint streams (the local socket): stopped, jumped, bad ----

/// `[setpoints]` for the stream rows: FR's path from the local socket.
const STREAMED: &str = "[setpoints]\nlocal = true\nsource = \"local\"\n";

/// Streams FR's configured path (started softly, as the file's) to the daemon's setpoint
/// socket at 50 Hz from a thread, until stopped; then answers when the last point went.
struct Streamer {
    stop: std::sync::Arc<std::sync::atomic::AtomicBool>,
    thread: Option<std::thread::JoinHandle<(Instant, [f64; 3])>>,
    socket: PathBuf,
}

/// The rig's path (the default `[trajectory]`) at `t`.
fn streamed_path(t: f64) -> [f64; 3] {
    let mut h = adaptive::reference::HarmonicReference::paper();
    h.offset = [-0.1, 0.64, -1.7];
    let q = h.faded_in(t, 0.2).q;
    [q[0], q[1], q[2]]
}

/// FR's point `q` as a datagram.
fn datagram(q: [f64; 3], sequence: u32) -> Vec<u8> {
    let mut all = [0.0; 12];
    all[..3].copy_from_slice(&q);
    a1legd_api::setpoint_wire::encode(&a1legd_api::setpoint_wire::SetpointDatagram {
        sequence,
        legs: [true, false, false, false],
        after_us: 0,
        q: all,
        dq: None,
        ddq: None,
    })
}

impl Streamer {
    fn start(r: &Rig) -> Streamer {
        let socket = a1legd_api::setpoint_wire::socket_beside(&r.socket);
        let stop = std::sync::Arc::new(std::sync::atomic::AtomicBool::new(false));
        let (flag, path) = (stop.clone(), socket.clone());
        let thread = std::thread::spawn(move || {
            let out = std::os::unix::net::UnixDatagram::unbound().expect("a socket");
            let start = Instant::now();
            let (mut last_at, mut last_q) = (start, streamed_path(0.0));
            let mut k = 0u32;
            while !flag.load(std::sync::atomic::Ordering::Relaxed) {
                let t = f64::from(k) * 0.02;
                let q = streamed_path(t);
                out.send_to(&datagram(q, k), &path)
                    .expect("the setpoint socket");
                (last_at, last_q) = (Instant::now(), q);
                k += 1;
                let next = start + Duration::from_millis(20 * u64::from(k));
                std::thread::sleep(next.saturating_duration_since(Instant::now()));
            }
            (last_at, last_q)
        });
        Streamer {
            stop,
            thread: Some(thread),
            socket,
        }
    }

    /// Stops streaming; when the last point went, and what it was.
    fn stop(mut self) -> (Instant, [f64; 3]) {
        self.stop.store(true, std::sync::atomic::Ordering::Relaxed);
        self.thread
            .take()
            .expect("running")
            .join()
            .expect("the streaming thread")
    }

    fn send(&self, bytes: &[u8]) {
        send_setpoint(&self.socket, bytes);
    }
}

/// FR's desired position in the status.
fn q_d(s: &Value) -> [f64; 3] {
    let v = &s["legs"][0]["q_d"];
    [0, 1, 2].map(|j| v[j].as_f64().expect("q_d"))
}

#[test]
fn a_setpoint_stream_that_stops_holds_its_last_point() {
    retried("a_setpoint_stream_that_stops_holds_its_last_point", || {
        let name = "a_setpoint_stream_that_stops_holds_its_last_point";
        let r = rig(name, "", StateFault::None, STREAMED);
        r.run_for(Duration::from_millis(300));
        let streamer = Streamer::start(&r);
        std::thread::sleep(Duration::from_secs(2));
        let (onset, last) = streamer.stop();
        // Past the timeout (200 ms): still Run, holding the last point, one silence counted.
        let s = r.run_for(Duration::from_millis(800));
        for (got, want) in q_d(&s).iter().zip(last) {
            assert!(
                (got - want).abs() < 1e-3,
                "{name}: holds {:?}, last {last:?}",
                q_d(&s)
            );
        }
        assert_eq!(
            num(&s, "loop_counters.setpoints.timeouts"),
            1.0,
            "{name}: {s:#}"
        );
        assert_eq!(
            num(&s, "loop_counters.setpoints.jumps"),
            0.0,
            "{name}: {s:#}"
        );
        let (after, rec) = finish(
            r,
            "setpoint stream (50 Hz) stops; `on_timeout = hold`",
            onset,
            &s,
            false,
        );
        assert_undisturbed(name, &after, &rec);
    });
}

#[test]
fn a_setpoint_stream_that_stops_damps_after_its_timeout() {
    retried(
        "a_setpoint_stream_that_stops_damps_after_its_timeout",
        || {
            let name = "a_setpoint_stream_that_stops_damps_after_its_timeout";
            let extra = format!("{STREAMED}on_timeout = \"damp\"\ntimeout_ms = 200\n");
            let r = rig(name, "", StateFault::None, &extra);
            r.run_for(Duration::from_millis(300));
            let streamer = Streamer::start(&r);
            std::thread::sleep(Duration::from_secs(2));
            let s = status(&r.socket).expect("status");
            assert!(
                state_is(&s, "run"),
                "{name}: streamed without a trip: {s:#}"
            );
            let (onset, _) = streamer.stop();
            let (after, _) = trips(
                r,
                "setpoint stream (50 Hz) stops; `on_timeout = damp`, 200 ms",
                onset,
                "setpoint_timeout",
                200.0,
            );
            assert!(after.peak_once_safe() <= RAMP_TORQUE_LIMIT + IMPLIED_SLACK);
        },
    );
}

#[test]
fn a_setpoint_jump_ramps_to_the_new_point() {
    retried("a_setpoint_jump_ramps_to_the_new_point", || {
        let name = "a_setpoint_jump_ramps_to_the_new_point";
        let r = rig(name, "", StateFault::None, STREAMED);
        r.run_for(Duration::from_millis(300));
        let streamer = Streamer::start(&r);
        std::thread::sleep(Duration::from_secs(1));
        let (_, last) = streamer.stop();
        // 0.3 rad from the last point on the thigh: beyond the continuity bounds.
        let jumped = [last[0], last[1] + 0.3, last[2]];
        let onset = Instant::now();
        send_setpoint(
            &a1legd_api::setpoint_wire::socket_beside(&r.socket),
            &datagram(jumped, 1000),
        );
        wait_status(&r.socket, LONG, "the ramp", |s| {
            state_is(s, "ramp") || num(s, "loop_counters.setpoints.jumps") >= 1.0
        });
        let s = r.run_for(Duration::from_millis(1500));
        for (got, want) in q_d(&s).iter().zip(jumped) {
            assert!(
                (got - want).abs() < 1e-6,
                "{name}: holds {:?}, jumped to {jumped:?}",
                q_d(&s)
            );
        }
        assert_eq!(
            num(&s, "loop_counters.setpoints.jumps"),
            1.0,
            "{name}: {s:#}"
        );
        let (after, rec) = finish(
            r,
            "setpoint 0.3 rad from the path (a jump)",
            onset,
            &s,
            false,
        );
        // The start's ramp and the jump's, no fault.
        let ramps = rec.path.iter().filter(|s| *s == "ramp").count();
        assert_eq!(ramps, 2, "{:?}", rec.path);
        assert!(!rec.path.iter().any(|s| s == "fault"), "{:?}", rec.path);
        assert!(
            after.pd_peak() <= RAMP_TORQUE_LIMIT + IMPLIED_SLACK,
            "{name}: the ramp implied {} N m",
            after.pd_peak()
        );
    });
}

/// One datagram to the setpoint socket at `socket`.
fn send_setpoint(socket: &Path, bytes: &[u8]) {
    let out = std::os::unix::net::UnixDatagram::unbound().expect("a socket");
    out.send_to(bytes, socket).expect("the setpoint socket");
}

/// A stream scenario that must leave the leg as it was: the start's ramp only, no fault, and
/// no command implying more than the torque limit.
fn assert_undisturbed(name: &str, after: &AfterOnset, rec: &RecordingCheck) {
    let ramps = rec.path.iter().filter(|s| *s == "ramp").count();
    assert!(
        ramps == 1 && !rec.path.iter().any(|s| s == "fault"),
        "{name}: {:?}",
        rec.path
    );
    assert!(
        after.peak() <= TORQUE_LIMIT + IMPLIED_SLACK,
        "{name}: {}",
        after.peak()
    );
}

#[test]
fn bad_setpoints_are_refused_by_reason_and_change_nothing() {
    retried(
        "bad_setpoints_are_refused_by_reason_and_change_nothing",
        || {
            let name = "bad_setpoints_are_refused_by_reason_and_change_nothing";
            let r = rig(name, "", StateFault::None, STREAMED);
            r.run_for(Duration::from_millis(300));
            let streamer = Streamer::start(&r);
            std::thread::sleep(Duration::from_millis(500));
            let onset = Instant::now();
            let ok = streamed_path(0.5);
            let mut bad = Vec::new();
            bad.push(datagram([ok[0], f64::NAN, ok[2]], 9000)); // non_finite
            bad.push(datagram([ok[0], ok[1], -0.95], 9001)); // position_limit (calf band)
            bad.push(datagram(ok, 9002)[..100].to_vec()); // bad_message (length)
            let mut other_leg = datagram(ok, 9003);
            other_leg[6] = 0b0010; // FL, not driven: not_driven
            bad.push(other_leg);
            let mut magic = datagram(ok, 9004);
            magic[0] = b'X'; // bad_message (magic)
            bad.push(magic);
            for b in &bad {
                streamer.send(b);
            }
            std::thread::sleep(Duration::from_millis(500));
            let (_, _) = streamer.stop();
            let answer = status_request(&r.socket, r#"{"cmd":"status"}"#).expect("status");
            let local = &answer["local_setpoints"];
            assert_eq!(local["refused"], 5, "{name}: {local:#}");
            for (reason, n) in [
                ("non_finite", 1),
                ("position_limit", 1),
                ("bad_message", 2),
                ("not_driven", 1),
            ] {
                assert_eq!(local["by_reason"][reason], n, "{name}: {reason}: {local:#}");
            }
            let s = r.run_for(Duration::from_millis(300));
            assert_eq!(
                num(&s, "loop_counters.setpoints.jumps"),
                0.0,
                "{name}: {s:#}"
            );
            let (after, rec) = finish(
                r,
                "setpoints with NaN, outside the band, cut short, for a leg not driven, bad magic",
                onset,
                &s,
                false,
            );
            assert_undisturbed(name, &after, &rec);
        },
    );
}
