//! Loopback hardware-in-the-loop tests of `a1legd` as a real process over real UDP, against
//! the `mock-motor` binary (lockstep physics) or a spying robot peer. Checks are on states
//! and counters, with generous bounds, so a loaded machine does not make them flaky.

use hil_tests::*;
use std::net::SocketAddr;
use std::time::{Duration, Instant};

const LONG: Duration = Duration::from_secs(30);

/// One daemon at a time: several SCHED_FIFO loops and emulators on two cores would measure
/// the machine, not the daemon.
static SERIAL: std::sync::Mutex<()> = std::sync::Mutex::new(());

struct Rig {
    dir: tempfile::TempDir,
    config: std::path::PathBuf,
    socket: std::path::PathBuf,
    local_port: u16,
    daemon: Proc,
    _mock: Option<Proc>,
    // Last: released after the processes are gone.
    _serial: std::sync::MutexGuard<'static, ()>,
}

/// The emulator runs real-time below the daemon when allowed, so that other load on the
/// machine does not make its lockstep answers late (that would be a test of the machine).
fn rig(tag: &str, robot: Option<SocketAddr>, timeout_ms: u32, extra: &str) -> Rig {
    rig_with_mock(tag, robot, &["--rt-priority", "60"], timeout_ms, extra)
}

/// [`rig`] with extra arguments for mock-motor (when it is the robot).
fn rig_with_mock(
    tag: &str,
    robot: Option<SocketAddr>,
    mock_args: &[&str],
    timeout_ms: u32,
    extra: &str,
) -> Rig {
    rig_edited(tag, robot, mock_args, timeout_ms, extra, |c| c)
}

/// [`rig_with_mock`] with the daemon's configuration text passed through `edit` first.
fn rig_edited(
    tag: &str,
    robot: Option<SocketAddr>,
    mock_args: &[&str],
    timeout_ms: u32,
    extra: &str,
    edit: impl Fn(String) -> String,
) -> Rig {
    let serial = SERIAL
        .lock()
        .unwrap_or_else(std::sync::PoisonError::into_inner);
    let dir = tempfile::Builder::new().prefix(tag).tempdir().unwrap();
    let (robot, mock) = match robot {
        Some(a) => (a, None),
        None => {
            let port = free_udp_port();
            let m = spawn_mock_motor(port, mock_args);
            (SocketAddr::from(([127, 0, 0, 1], port)), Some(m))
        }
    };
    let local_port = free_udp_port();
    let config = dir.path().join("a1legd.toml");
    std::fs::write(
        &config,
        edit(daemon_config(
            dir.path(),
            local_port,
            robot,
            timeout_ms,
            extra,
        )),
    )
    .unwrap();
    let daemon = spawn_daemon(&config, &[]);
    let socket = dir.path().join("status.sock");
    Rig {
        _serial: serial,
        dir,
        config,
        socket,
        local_port,
        daemon,
        _mock: mock,
    }
}

fn in_run(s: &serde_json::Value) -> bool {
    text(s, "state") == "run"
}

/// (a) Tracking against mock-motor: after the transient the error stays below 0.05 rad
/// (the proposed controller's steady error here is a few mrad).
#[test]
fn tracks_the_trajectory_against_mock_motor() {
    let r = rig("track", None, 100, "");
    wait_status(&r.socket, LONG, "Run", in_run);
    // Transient: the reference model converges in well under 2 s.
    std::thread::sleep(Duration::from_secs(2));
    let mut worst: f64 = 0.0;
    let end = Instant::now() + Duration::from_secs(3);
    let mut samples = 0;
    while Instant::now() < end {
        let s = status(&r.socket).expect("status");
        assert_eq!(text(&s, "state"), "run", "left Run: {s:#}");
        worst = worst.max(num(&s, "loop_counters.tracking_error"));
        samples += 1;
        std::thread::sleep(Duration::from_millis(50));
    }
    assert!(samples > 10);
    assert!(
        worst < 0.05,
        "tracking error {worst} rad after the transient"
    );
}

fn mode_config(mode: &str) -> String {
    format!("[controller]\nmode = \"{mode}\"\n")
}

/// (b) Mode switched by editing the file (rename) and by SIGHUP: the loop runs the new
/// controller within 2 ticks of the hand-over, and the torque step stays bounded.
/// (c) An invalid file is refused and the running configuration stays.
#[test]
fn reload_by_edit_and_sighup_switches_modes_and_refuses_invalid_files() {
    let r = rig("reload", None, 100, &mode_config("proposed"));
    let base = std::fs::read_to_string(&r.config).unwrap();
    wait_status(&r.socket, LONG, "Run", in_run);
    std::thread::sleep(Duration::from_millis(500));

    // Edit: the directory watch picks up the rename.
    replace_file(
        &r.config,
        &base.replace("mode = \"proposed\"", "mode = \"composite\""),
    );
    let s = wait_status(&r.socket, LONG, "composite", |s| {
        text(&s["legs"][0], "controller_mode") == "composite"
    });
    assert_eq!(num(&s, "config_generation"), 2.0);
    assert!(
        num(&s, "loop_counters.config_switch_latency_ticks") <= 2.0,
        "{s:#}"
    );
    // tuned preset: switching.max_torque_step = 0.5 N m.
    assert!(
        num(&s, "loop_counters.config_switch_max_torque_step") <= 0.5 + 1e-6,
        "{s:#}"
    );
    assert_eq!(text(&s, "state"), "run", "{s:#}");

    // SIGHUP with unchanged text still reloads (a new generation, same mode).
    r.daemon.signal(libc::SIGHUP);
    let s = wait_status(&r.socket, LONG, "generation 3", |s| {
        num(s, "config_generation") >= 3.0
    });
    assert_eq!(text(&s["legs"][0], "controller_mode"), "composite");

    // SIGHUP after an in-place write (no rename event needed).
    std::fs::write(
        &r.config,
        base.replace("mode = \"proposed\"", "mode = \"conventional\""),
    )
    .unwrap();
    r.daemon.signal(libc::SIGHUP);
    let s = wait_status(&r.socket, LONG, "conventional", |s| {
        text(&s["legs"][0], "controller_mode") == "conventional"
    });
    assert!(
        num(&s, "loop_counters.config_switch_latency_ticks") <= 2.0,
        "{s:#}"
    );
    assert!(
        num(&s, "loop_counters.config_switch_max_torque_step") <= 0.5 + 1e-6,
        "{s:#}"
    );
    // The in-place write may also have been seen by the watch: let both reloads land.
    std::thread::sleep(Duration::from_millis(300));
    let generation = num(&status(&r.socket).unwrap(), "config_generation");

    // (c) Invalid: refused, error shown, old configuration keeps running.
    replace_file(
        &r.config,
        &base.replace(
            "mode = \"proposed\"",
            "mode = \"proposed\"\ngains.lambda = -3.0",
        ),
    );
    let s = wait_status(&r.socket, LONG, "config error", |s| {
        s["config_error"].is_string()
    });
    let err = text(&s, "config_error");
    assert!(err.contains("controller.gains.lambda"), "{err}");
    assert!(err.contains("-3"), "{err}");
    assert!(err.contains("a1legd.toml"), "{err}");
    std::thread::sleep(Duration::from_millis(300));
    let s = status(&r.socket).unwrap();
    assert_eq!(text(&s["legs"][0], "controller_mode"), "conventional");
    assert_eq!(num(&s, "config_generation"), generation);
    assert_eq!(text(&s, "state"), "run", "{s:#}");
    drop(r.dir);
}

/// (d) A 200 ms blackout: damping within the state timeout + 1 tick, no torque or stiffness
/// while blind after that, the fault latched, and re-arm leads back through Ramp to Run.
#[test]
fn blackout_latches_damping_and_rearm_recovers() {
    let spy = SpyRobot::start([0.0, 0.8, -1.5]);
    // 100 ms like the other tests here: shorter than the blackout, longer than the pauses of
    // this virtual machine (over 20 ms at times), which must not trip the loop before it.
    let timeout_ms = 100;
    let r = rig("blackout", Some(spy.addr), timeout_ms, "");
    wait_status(&r.socket, LONG, "Run", in_run);
    std::thread::sleep(Duration::from_millis(300));
    let before = spy.seen().len();
    spy.silent.store(true, std::sync::atomic::Ordering::Relaxed);
    std::thread::sleep(Duration::from_millis(200));
    spy.silent
        .store(false, std::sync::atomic::Ordering::Relaxed);
    let s = wait_status(&r.socket, LONG, "fault", |s| text(s, "state") == "fault");
    assert_eq!(text(&s, "fault_reason"), "state_timeout");

    let seen = spy.seen();
    let blind: Vec<&SeenCmd> = seen[before..].iter().filter(|c| c.blind).collect();
    assert!(
        blind.len() > 100,
        "only {} commands during the blackout",
        blind.len()
    );
    // Commands still carrying torque after the last state: at most timeout + 1 tick (+1 for
    // the command already in flight when the spy went silent).
    let live = blind.iter().take_while(|c| !c.is_damping()).count();
    assert!(
        live <= timeout_ms as usize + 2,
        "{live} commands before damping"
    );
    for c in &blind[live..] {
        assert!(
            c.is_damping(),
            "a command with torque or stiffness while blind: {c:?}"
        );
    }
    // Latched after the blackout: still damping.
    std::thread::sleep(Duration::from_millis(200));
    let s = status(&r.socket).unwrap();
    assert_eq!(text(&s, "state"), "fault");
    assert!(spy.seen().last().unwrap().is_damping());

    // Re-arm through the status socket.
    let ans = status_request(&r.socket, r#"{"cmd":"rearm"}"#).expect("answer");
    assert_eq!(ans["ok"], true, "{ans}");
    let s = wait_status(&r.socket, LONG, "ramp or run", |s| {
        matches!(text(s, "state"), "ramp" | "run")
    });
    assert_eq!(text(&s, "fault_reason"), "none");
    // The status is published as the command leaves; the spy records it when its thread runs
    // next, which on a loaded machine can be a while.
    let end = std::time::Instant::now() + LONG;
    let ramping = loop {
        let after = spy.seen();
        let ramping = after.len() >= 5
            && after
                .iter()
                .rev()
                .take(5)
                .all(|c| c.has_torque_or_stiffness());
        if ramping || std::time::Instant::now() > end {
            break ramping;
        }
        std::thread::sleep(Duration::from_millis(10));
    };
    assert!(ramping, "no ramp commands after re-arm");
}

/// With the memory locked (`realtime.lock_memory`, the default; needs CAP_IPC_LOCK or a large
/// enough RLIMIT_MEMLOCK, else the test says so and checks nothing), the RT thread takes no
/// page fault from its first tick on: not while it connects and ramps, nor in a reload (a new
/// controller handed over), an e-stop, its damping, a re-arm and the ramp back. Everything
/// it touches was made resident before the first tick (its stack, the telemetry ring, the
/// code of every path) or written when it was built. Counted twice: by the daemon from the
/// start of the loop (`rt.page_faults`) and here from `/proc` between Run and the end.
#[test]
fn the_locked_rt_thread_takes_no_page_fault_through_reload_estop_and_rearm() {
    let r = rig("faults", None, 100, &mode_config("proposed"));
    let s = wait_status(&r.socket, LONG, "Run", in_run);
    if s["rt"]["memory_locked"] != true {
        eprintln!(
            "memory not locked here ({}): nothing to check",
            s["rt"]["degraded_reasons"]
        );
        return;
    }
    let before = rt_thread_page_faults(r.daemon.pid()).expect("the RT thread's counters");
    let base = std::fs::read_to_string(&r.config).unwrap();
    replace_file(
        &r.config,
        &base.replace("mode = \"proposed\"", "mode = \"composite\""),
    );
    wait_status(&r.socket, LONG, "composite", |s| {
        text(&s["legs"][0], "controller_mode") == "composite"
    });
    let ans = status_request(&r.socket, r#"{"cmd":"estop","reason":"test"}"#).expect("answer");
    assert_eq!(ans["ok"], true, "{ans}");
    wait_status(&r.socket, LONG, "fault", |s| text(s, "state") == "fault");
    std::thread::sleep(Duration::from_millis(300));
    let ans = status_request(&r.socket, r#"{"cmd":"rearm"}"#).expect("answer");
    assert_eq!(ans["ok"], true, "{ans}");
    let s = wait_status(&r.socket, LONG, "Run again", in_run);
    let after = rt_thread_page_faults(r.daemon.pid()).expect("the RT thread's counters");
    assert_eq!(
        after - before,
        0,
        "page faults from Run on: {before} -> {after}"
    );
    assert_eq!(
        s["rt"]["page_faults"], 0,
        "since the loop started: {:#}",
        s["rt"]
    );
}

/// (e) A flood of foreign datagrams at the loopback's full rate (the `udp-flood` binary: three
/// threads at nice 19 and SCHED_IDLE, 1 to 1400 bytes, a quarter of exactly the A1 state's
/// length, half of those valid encodings; it ends by itself after 2 s) against the daemon's
/// port, while it runs against mock-motor
/// in lockstep: the loop stays in Run on the robot's states (>= 99 % of the flood's ticks
/// used one), every flood datagram is counted by the daemon or dropped by the kernel (its
/// source filter refuses them before they take room in the socket's queue, so none are
/// counted here in practice), and tracking holds. Deadline misses and the flood's rate are
/// printed, bounded only loosely.
#[test]
fn full_rate_flood_keeps_the_loop_on_the_robots_states() {
    // The emulator on SCHED_FIFO (below the loop's 70), as a robot's controller is never
    // delayed by the PC's load: otherwise other work on a loaded two-core machine makes
    // lockstep answers late, and what would be measured is the machine, not the flood.
    let r = rig("flood", None, 100, "");
    let quiet = wait_status(&r.socket, LONG, "Run", in_run);
    std::thread::sleep(Duration::from_secs(2));
    let base = status(&r.socket).unwrap();
    // The same for the 2 s before the flood, for comparison.
    let quiet_ticks = num(&base, "loop_counters.ticks") - num(&quiet, "loop_counters.ticks");
    let quiet_stale =
        num(&base, "loop_counters.stale_ticks") - num(&quiet, "loop_counters.stale_ticks");
    // The flood comes from another port than the robot's: foreign, or refused as invalid.
    let dropped = |s: &serde_json::Value| {
        num(s, "protocol.received_invalid") + num(s, "protocol.foreign_source")
    };
    let counted0 = dropped(&base);
    let misses0 = num(&base, "timing.deadline_misses");
    let ticks0 = num(&base, "loop_counters.ticks");
    let stale0 = num(&base, "loop_counters.stale_ticks");
    let bound0 = num(&base, "protocol.recv_bound_hits");
    let drops0 = udp_drops(r.local_port);

    let flood_s = 2.0;
    let mut flooder = std::process::Command::new(bin_path("udp-flood"))
        .args([
            "--target".to_string(),
            format!("127.0.0.1:{}", r.local_port),
            "--duration".to_string(),
            flood_s.to_string(),
            "--threads".to_string(),
            "3".to_string(),
        ])
        .stdin(std::process::Stdio::null())
        .stdout(std::process::Stdio::piped())
        .stderr(std::process::Stdio::inherit())
        .spawn()
        .expect("start udp-flood");
    let started = Instant::now();
    let mut worst: f64 = 0.0;
    let mut during = 0;
    let exited = loop {
        if let Some(st) = flooder.try_wait().expect("wait for udp-flood") {
            break st;
        }
        assert!(
            started.elapsed() < LONG,
            "udp-flood still runs after {LONG:?}"
        );
        if let Some(s) = status(&r.socket) {
            assert_eq!(text(&s, "state"), "run", "left Run during the flood: {s:#}");
            worst = worst.max(num(&s, "loop_counters.tracking_error"));
            during += 1;
        }
        std::thread::sleep(Duration::from_millis(50));
    };
    // The flood's ticks: the status right after the flooder ended.
    let end = status(&r.socket).expect("status after the flood");
    assert!(exited.success(), "udp-flood: {exited:?}");
    let mut out = String::new();
    std::io::Read::read_to_string(
        flooder.stdout.as_mut().expect("udp-flood's stdout"),
        &mut out,
    )
    .expect("read udp-flood's output");
    let report: serde_json::Value = serde_json::from_str(out.trim())
        .unwrap_or_else(|e| panic!("udp-flood printed {out:?}: {e}"));
    let sent = num(&report, "sent");
    let rate = num(&report, "rate");
    let ticks = num(&end, "loop_counters.ticks") - ticks0;
    let stale = num(&end, "loop_counters.stale_ticks") - stale0;
    let misses = num(&end, "timing.deadline_misses") - misses0;
    let bound_hits = num(&end, "protocol.recv_bound_hits") - bound0;

    // What was queued when the flooder ended is read within a few ticks.
    let settled = wait_status(&r.socket, LONG, "every flood datagram accounted for", |s| {
        let counted = dropped(s) - counted0;
        counted + (udp_drops(r.local_port) - drops0) as f64 >= sent
    });
    let counted = dropped(&settled) - counted0;
    let kernel_drops = (udp_drops(r.local_port) - drops0) as f64;
    let daemon_kernel_drops =
        num(&settled, "protocol.kernel_drops") - num(&base, "protocol.kernel_drops");
    let used = 1.0 - stale / ticks.max(1.0);
    eprintln!(
        "flood: {sent} datagrams in {:.2} s = {rate:.0}/s ({} state-sized, {} valid states, {} \
         send errors); daemon counted {counted}, kernel dropped {kernel_drops} (the daemon's \
         kernel_drops: {daemon_kernel_drops}); {ticks} ticks, {stale} stale ({:.3} % used the \
         robot's state; before the flood {quiet_stale} of {quiet_ticks}), {bound_hits} \
         read-bound hits, {misses} deadline misses; worst tracking error {worst:.4} rad over \
         {during} looks",
        num(&report, "seconds"),
        num(&report, "state_sized"),
        num(&report, "valid_states"),
        num(&report, "send_errors"),
        100.0 * used,
    );
    assert_eq!(text(&settled, "state"), "run", "{settled:#}");
    assert!(during >= 5, "only {during} status looks during the flood");
    assert!(
        ticks >= 0.5 * flood_s * 1000.0,
        "only {ticks} ticks during a {flood_s} s flood"
    );
    // A flood that did not flood proves nothing (a loopback takes far more than this).
    assert!(
        rate >= 20_000.0,
        "the flood only reached {rate:.0} datagrams/s"
    );
    assert!(
        used >= 0.99,
        "{stale} of {ticks} ticks without a fresh robot state during the flood"
    );
    // Nothing but the flood is foreign: at most all of it counted, the rest dropped by the
    // kernel while the socket's queue was full (a drop may also be one of the robot's states).
    assert!(counted <= sent, "counted {counted} of {sent}");
    assert!(
        counted + kernel_drops >= sent,
        "counted {counted} + kernel drops {kernel_drops} < sent {sent}"
    );
    // The daemon reports the kernel's drops of its socket as /proc/net/udp shows them.
    assert_eq!(daemon_kernel_drops, kernel_drops, "{settled:#}");
    // Generous: on a loaded 2-core machine the flooder, the emulator and the test share the
    // CPUs with the loop; what matters is that the loop keeps running on the robot's states.
    assert!(
        misses <= 0.05 * ticks,
        "{misses} deadline misses in {ticks} ticks"
    );
    assert!(worst < 0.05, "tracking error {worst} rad during the flood");
}

/// Kernel drop counter of the IPv4 UDP socket bound to 127.0.0.1:`port`.
fn udp_drops(port: u16) -> u64 {
    let table = std::fs::read_to_string("/proc/net/udp").expect("read /proc/net/udp");
    let local = format!("0100007F:{port:04X}");
    table
        .lines()
        .skip(1)
        .find_map(|l| {
            let f: Vec<&str> = l.split_whitespace().collect();
            (f.get(1) == Some(&local.as_str())).then(|| f.last().and_then(|d| d.parse().ok()))?
        })
        .unwrap_or_else(|| panic!("no UDP socket on {local} in /proc/net/udp"))
}

/// (f) SIGTERM: the robot sees damping, then stop commands; the daemon exits with 0.
#[test]
fn sigterm_damps_then_stops_and_exits_zero() {
    let spy = SpyRobot::start([0.0, 0.8, -1.5]);
    let mut r = rig("term", Some(spy.addr), 100, "");
    wait_status(&r.socket, LONG, "Run", in_run);
    std::thread::sleep(Duration::from_millis(200));
    let before = spy.seen().len();
    r.daemon.signal(libc::SIGTERM);
    let st = r.daemon.wait(LONG);
    assert_eq!(st.code(), Some(0), "exit status {st:?}");
    std::thread::sleep(Duration::from_millis(100));
    let seen = spy.seen();
    let tail = &seen[before..];
    let first_damping = tail
        .iter()
        .position(|c| c.is_damping())
        .expect("no damping after SIGTERM");
    let first_stop = tail
        .iter()
        .position(|c| c.all_stop)
        .expect("no stop commands after SIGTERM");
    assert!(first_damping < first_stop);
    // Configured: 0.3 s of damping, then 20 stop commands; nothing else after the first stop.
    let damping = tail[first_damping..first_stop]
        .iter()
        .filter(|c| c.is_damping())
        .count();
    assert!(damping >= 250, "only {damping} damping commands");
    assert!(
        tail[first_damping..first_stop]
            .iter()
            .all(|c| c.is_damping())
    );
    assert!(tail[first_stop..].iter().all(|c| c.all_stop));
    assert!(tail[first_stop..].len() >= 20);
    // The orderly stop is the loop's own: the last-gasp watchdog never fired.
    assert!(
        seen.iter().all(|c| c.from.port() == r.local_port),
        "a command from another socket than the loop's"
    );
}

/// The realistic default on the wire: all four legs against mock-motor with the default
/// truth's sensors (0.1 rad/s velocity noise, 2 ms lag, torque noise), every state 2 ms
/// late, 1 % lost, and a 0.5 kg foot payload the controllers do not know. After the
/// transient every leg tracks within 0.01 rad and nothing trips.
#[test]
fn four_legs_track_within_10_mrad_on_realistic_sensors_late_lost_states_and_a_payload() {
    let assets = std::path::Path::new(env!("CARGO_MANIFEST_DIR")).join("../assets");
    let truth_dir = tempfile::tempdir().unwrap();
    let truth = std::fs::read_to_string(assets.join("truth/a1-2022.toml"))
        .unwrap()
        .replace(
            "urdf = \"../urdf/",
            &format!("urdf = \"{}/urdf/", assets.display()),
        )
        .replace("payload_mass = 0.0", "payload_mass = 0.5");
    assert!(truth.contains("payload_mass = 0.5") && truth.contains("velocity_noise_std = 0.1"));
    let truth_path = truth_dir.path().join("payload.toml");
    std::fs::write(&truth_path, truth).unwrap();
    let truth_arg = truth_path.display().to_string();
    // The left legs' hip path mirrored, as config/default.toml has it.
    let mirrored = "[legs.FL.trajectory]\noffset = [0.1, 0.64, -1.7]\namplitude = [-0.3, 1.0, -0.57]\n\
                    [legs.RL.trajectory]\noffset = [0.1, 0.64, -1.7]\namplitude = [-0.3, 1.0, -0.57]\n";
    // Four legs instead of the rig's one.
    let r = rig_edited(
        "wire4",
        None,
        &[
            "--rt-priority",
            "60",
            "--truth",
            &truth_arg,
            "--faults",
            "drop=0.01,delay=2ms",
            "--seed",
            "3",
        ],
        100,
        mirrored,
        |c| c.replace("leg = \"FR\"", "legs = \"all\""),
    );
    wait_status(&r.socket, LONG, "Run on every leg", |s| {
        s["legs"]
            .as_array()
            .is_some_and(|l| l.len() == 4 && l.iter().all(|leg| leg["state"] == "run"))
    });
    // The payload's transient: offline (`a1leg experiment --payload 0.5 --legs all`) the
    // largest joint error falls below 0.03 rad within 4 s and below 0.01 rad from 8 s on.
    std::thread::sleep(Duration::from_secs(10));
    let mut worst = [0.0f64; 4];
    let end = Instant::now() + Duration::from_secs(4);
    let mut samples = 0;
    let mut last = serde_json::Value::Null;
    while Instant::now() < end {
        let s = status(&r.socket).expect("status");
        let legs = s["legs"].as_array().expect("legs").clone();
        for (i, leg) in legs.iter().enumerate() {
            assert_eq!(leg["state"], "run", "leg left Run: {s:#}");
            worst[i] = worst[i].max(num(leg, "tracking_error"));
        }
        samples += 1;
        last = s;
        std::thread::sleep(Duration::from_millis(20));
    }
    assert!(samples > 20, "{samples} status reads");
    eprintln!("worst tracking error per leg, 10-14 s after Run: {worst:?} rad");
    assert!(
        worst.iter().all(|&w| w < 0.01),
        "worst tracking error per leg {worst:?} rad"
    );
    // The faults acted: states were lost (ticks without a fresh state beyond the ones the
    // 2 ms delay shifts) and none was refused as implausible.
    assert!(num(&last, "loop_counters.stale_ticks") > 0.0, "{last:#}");
    assert_eq!(
        last["loop_counters"]["implausible_states"],
        serde_json::json!({}),
        "{last:#}"
    );
}
