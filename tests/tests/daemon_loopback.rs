//! Loopback hardware-in-the-loop tests of `a1legd` as a real process over real UDP, against
//! the `mock-motor` binary (lockstep physics) or a spying robot peer. Checks are on states
//! and counters, with generous bounds, so a loaded machine does not make them flaky.

use hil_tests::*;
use std::net::{SocketAddr, UdpSocket};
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

fn rig(tag: &str, robot: Option<SocketAddr>, timeout_ms: u32, extra: &str) -> Rig {
    let serial = SERIAL
        .lock()
        .unwrap_or_else(std::sync::PoisonError::into_inner);
    let dir = tempfile::Builder::new().prefix(tag).tempdir().unwrap();
    let (robot, mock) = match robot {
        Some(a) => (a, None),
        None => {
            let port = free_udp_port();
            let m = spawn_mock_motor(port, &[]);
            (SocketAddr::from(([127, 0, 0, 1], port)), Some(m))
        }
    };
    let local_port = free_udp_port();
    let config = dir.path().join("a1legd.toml");
    std::fs::write(
        &config,
        daemon_config(dir.path(), local_port, robot, timeout_ms, extra),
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
        text(s, "controller_mode") == "composite"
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
    assert_eq!(text(&s, "controller_mode"), "composite");

    // SIGHUP after an in-place write (no rename event needed).
    std::fs::write(
        &r.config,
        base.replace("mode = \"proposed\"", "mode = \"conventional\""),
    )
    .unwrap();
    r.daemon.signal(libc::SIGHUP);
    let s = wait_status(&r.socket, LONG, "conventional", |s| {
        text(s, "controller_mode") == "conventional"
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
    assert_eq!(text(&s, "controller_mode"), "conventional");
    assert_eq!(num(&s, "config_generation"), generation);
    assert_eq!(text(&s, "state"), "run", "{s:#}");
    drop(r.dir);
}

/// (d) A 200 ms blackout: damping within the state timeout + 1 tick, no torque or stiffness
/// while blind after that, the fault latched, and re-arm leads back through Ramp to Run.
#[test]
fn blackout_latches_damping_and_rearm_recovers() {
    let spy = SpyRobot::start([0.0, 0.8, -1.5]);
    let timeout_ms = 20;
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

/// (e) Garbage datagrams at >= 20,000/s from another loopback socket: all counted and
/// dropped; deadline misses and tracking unchanged.
#[test]
fn garbage_flood_is_counted_and_dropped_without_disturbing_the_loop() {
    let r = rig("flood", None, 100, "");
    wait_status(&r.socket, LONG, "Run", in_run);
    std::thread::sleep(Duration::from_secs(2));
    let base = status(&r.socket).unwrap();
    let invalid0 = num(&base, "protocol.received_invalid");
    let misses0 = num(&base, "timing.deadline_misses");
    let ticks0 = num(&base, "loop_counters.ticks");
    let drops0 = udp_drops(r.local_port);

    let target = SocketAddr::from(([127, 0, 0, 1], r.local_port));
    let flood = std::thread::spawn(move || {
        let sock = UdpSocket::bind("127.0.0.1:0").unwrap();
        let start = Instant::now();
        let mut sent = 0u64;
        let mut buf = [0u8; 771];
        let mut x: u32 = 12345;
        while start.elapsed() < Duration::from_secs(2) {
            // Paced at 25,000/s: enough to prove the point, not a test of the kernel's buffer.
            let due = (start.elapsed().as_secs_f64() * 25_000.0) as u64;
            if sent >= due {
                std::thread::sleep(Duration::from_micros(200));
                continue;
            }
            for _ in 0..(due - sent).min(100) {
                x = x.wrapping_mul(1664525).wrapping_add(1013904223);
                let len = 1 + (x as usize % buf.len());
                buf[0] = x as u8;
                buf[len - 1] = (x >> 8) as u8;
                if sock.send_to(&buf[..len], target).is_ok() {
                    sent += 1;
                }
            }
        }
        (sent, start.elapsed())
    });
    let mut worst: f64 = 0.0;
    while !flood.is_finished() {
        if let Some(s) = status(&r.socket) {
            worst = worst.max(num(&s, "loop_counters.tracking_error"));
            assert_eq!(text(&s, "state"), "run", "{s:#}");
        }
        std::thread::sleep(Duration::from_millis(50));
    }
    let (sent, took) = flood.join().unwrap();
    let rate = sent as f64 / took.as_secs_f64();
    assert!(rate >= 20_000.0, "flood only reached {rate:.0} datagrams/s");
    std::thread::sleep(Duration::from_millis(300));
    let s = status(&r.socket).unwrap();
    let counted = num(&s, "protocol.received_invalid") - invalid0;
    // Every datagram is either counted by the daemon or dropped by the kernel: its source
    // filter refuses foreign datagrams before they are queued (visible in /proc/net/udp).
    let kernel_drops = udp_drops(r.local_port) - drops0;
    assert!(counted <= sent as f64, "counted {counted} of {sent}");
    assert!(
        counted + kernel_drops as f64 >= sent as f64,
        "counted {counted} + kernel drops {kernel_drops} < sent {sent}"
    );
    let ticks = num(&s, "loop_counters.ticks") - ticks0;
    let misses = num(&s, "timing.deadline_misses") - misses0;
    // Generous: on a loaded 2-core machine the flooder, the emulator and the test share the
    // CPUs with the loop; what matters is that the loop keeps running and tracking.
    assert!(
        misses <= 0.05 * ticks,
        "{misses} deadline misses in {ticks} ticks"
    );
    assert!(worst < 0.05, "tracking error {worst} rad during the flood");
    assert_eq!(text(&s, "state"), "run");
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
