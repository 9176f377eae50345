//! The systemd notifications against a fake systemd: a Unix datagram socket named by
//! `$NOTIFY_SOCKET`, as systemd sets it for a `Type=notify` service.
//!
//! The notifier reads the process environment, so everything runs in the one test of this
//! binary: no other thread reads or writes the environment meanwhile.

use a1legd::sdnotify::{HeartbeatWatchdog, Notifier, NotifyState, watchdog_interval};
use std::os::unix::net::UnixDatagram;
use std::path::{Path, PathBuf};
use std::time::{Duration, Instant};

fn set_env(key: &str, value: impl AsRef<std::ffi::OsStr>) {
    // SAFETY: the only test of this binary, and it starts no thread of its own.
    unsafe { std::env::set_var(key, value) }
}

fn remove_env(key: &str) {
    // SAFETY: as in `set_env`.
    unsafe { std::env::remove_var(key) }
}

/// A bound datagram socket standing in for systemd's.
struct FakeSystemd {
    path: PathBuf,
    socket: UnixDatagram,
}

impl FakeSystemd {
    fn bind(path: &Path) -> FakeSystemd {
        let socket = UnixDatagram::bind(path).expect("bind the fake systemd socket");
        socket
            .set_read_timeout(Some(Duration::from_secs(10)))
            .expect("read timeout");
        FakeSystemd {
            path: path.to_path_buf(),
            socket,
        }
    }

    fn receive(&self) -> String {
        let mut buf = [0u8; 4096];
        let n = self
            .socket
            .recv(&mut buf)
            .expect("datagram from the notifier");
        String::from_utf8(buf[..n].to_vec()).expect("utf-8 notification")
    }

    fn nothing_waiting(&self) -> bool {
        self.socket.set_nonblocking(true).expect("non-blocking");
        let mut buf = [0u8; 64];
        let empty = self.socket.recv(&mut buf).is_err();
        self.socket.set_nonblocking(false).expect("blocking");
        empty
    }
}

#[test]
fn notifications_reach_a_fake_systemd() {
    // Not started by systemd: nothing is sent, nothing fails.
    remove_env("NOTIFY_SOCKET");
    let notifier = Notifier::from_env().unwrap();
    assert!(!notifier.is_enabled());
    notifier.ready("x").unwrap();
    notifier.watchdog().unwrap();

    // READY, STATUS, WATCHDOG, STOPPING, one datagram per call.
    let dir = tempfile::tempdir().unwrap();
    let systemd = FakeSystemd::bind(&dir.path().join("notify.sock"));
    set_env("NOTIFY_SOCKET", &systemd.path);
    let notifier = Notifier::from_env().unwrap();
    assert!(notifier.is_enabled());
    notifier.ready("tracking, proposed controller").unwrap();
    assert_eq!(
        systemd.receive(),
        "READY=1\nSTATUS=tracking, proposed controller\n"
    );
    notifier.status("connecting").unwrap();
    assert_eq!(systemd.receive(), "STATUS=connecting\n");
    notifier.watchdog().unwrap();
    assert_eq!(systemd.receive(), "WATCHDOG=1\n");
    notifier
        .notify(&[NotifyState::Reloading, NotifyState::Status("reloading")])
        .unwrap();
    assert_eq!(systemd.receive(), "RELOADING=1\nSTATUS=reloading\n");
    notifier.stopping("damping").unwrap();
    assert_eq!(systemd.receive(), "STOPPING=1\nSTATUS=damping\n");

    // The heartbeat policy pings through the notifier, and not while the loop is stalled.
    let mut dog =
        HeartbeatWatchdog::for_interval(Duration::from_millis(100), Duration::from_millis(1));
    let t0 = Instant::now();
    assert!(
        !dog.poll(&notifier, 1, t0).unwrap(),
        "the first poll takes the reference"
    );
    assert!(
        dog.poll(&notifier, 51, t0 + Duration::from_millis(50))
            .unwrap()
    );
    assert_eq!(systemd.receive(), "WATCHDOG=1\n");
    assert!(
        !dog.poll(&notifier, 51, t0 + Duration::from_secs(1))
            .unwrap()
    );
    assert!(systemd.nothing_waiting(), "no ping while stalled");

    // systemd gone: the error names the socket.
    let absent = dir.path().join("absent.sock");
    set_env("NOTIFY_SOCKET", &absent);
    let notifier = Notifier::from_env().unwrap();
    let err = notifier.watchdog().unwrap_err();
    assert!(
        err.to_string().contains(&*absent.to_string_lossy()),
        "{err}"
    );

    // Only absolute paths are usable.
    for socket in ["relative/notify.sock", "@a1legd-abstract"] {
        set_env("NOTIFY_SOCKET", socket);
        let err = Notifier::from_env().unwrap_err();
        assert!(err.to_string().contains(socket), "{err}");
    }
    remove_env("NOTIFY_SOCKET");

    // The watchdog interval follows systemd's variables.
    let own_pid = std::process::id().to_string();
    for (usec, pid, expected) in [
        (Some("3000000"), None, Some(Duration::from_secs(3))),
        (
            Some("3000000"),
            Some(own_pid.as_str()),
            Some(Duration::from_secs(3)),
        ),
        (Some("3000000"), Some("1"), None),
        (Some("0"), None, None),
        (Some("soon"), None, None),
        (None, None, None),
    ] {
        match usec {
            Some(v) => set_env("WATCHDOG_USEC", v),
            None => remove_env("WATCHDOG_USEC"),
        }
        match pid {
            Some(v) => set_env("WATCHDOG_PID", v),
            None => remove_env("WATCHDOG_PID"),
        }
        assert_eq!(watchdog_interval(), expected, "{usec:?} {pid:?}");
    }
    remove_env("WATCHDOG_USEC");
    remove_env("WATCHDOG_PID");
}
