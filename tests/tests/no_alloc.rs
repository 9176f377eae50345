//! (g) The RT loop body allocates nothing: a counting global allocator counts the
//! allocations made on the loop's thread while it runs thousands of ticks against a loopback
//! emulator (lockstep), through Run, a configuration switch, an e-stop and a re-arm.

use a1legd::config::Config;
use a1legd::daemon::{build_controller, loop_params};
use a1legd::rt::{self, Handover, RtLoop, RtShared};
use a1legd::supervisor::OperatorRequest;
use a1legd::telemetry::{ControllerMode, SupervisorState};
use std::alloc::{GlobalAlloc, Layout, System};
use std::cell::Cell;
use std::path::Path;
use std::sync::Arc;
use std::sync::atomic::{AtomicU64, Ordering};
use std::time::Duration;

struct Counting;

static ALLOCATIONS: AtomicU64 = AtomicU64::new(0);

thread_local! {
    static COUNTING: Cell<bool> = const { Cell::new(false) };
}

// SAFETY: forwards to the system allocator; only counts.
unsafe impl GlobalAlloc for Counting {
    unsafe fn alloc(&self, layout: Layout) -> *mut u8 {
        if COUNTING.with(|c| c.get()) {
            ALLOCATIONS.fetch_add(1, Ordering::Relaxed);
        }
        // SAFETY: same layout contract as the caller's.
        unsafe { System.alloc(layout) }
    }
    unsafe fn dealloc(&self, ptr: *mut u8, layout: Layout) {
        if COUNTING.with(|c| c.get()) {
            ALLOCATIONS.fetch_add(1, Ordering::Relaxed);
        }
        // SAFETY: ptr came from System.alloc with this layout.
        unsafe { System.dealloc(ptr, layout) }
    }
    unsafe fn realloc(&self, ptr: *mut u8, layout: Layout, new_size: usize) -> *mut u8 {
        if COUNTING.with(|c| c.get()) {
            ALLOCATIONS.fetch_add(1, Ordering::Relaxed);
        }
        // SAFETY: forwarded unchanged.
        unsafe { System.realloc(ptr, layout, new_size) }
    }
}

#[global_allocator]
static GLOBAL: Counting = Counting;

#[test]
fn the_loop_body_does_not_allocate_after_warm_up() {
    let emulator = mock_motor::spawn(mock_motor::MockMotorConfig {
        listen: "127.0.0.1:0".parse().unwrap(),
        clock: mock_motor::Clock::Lockstep,
        ..mock_motor::MockMotorConfig::default()
    })
    .expect("start the emulator");
    let text = format!(
        "[robot]\nlocal = \"127.0.0.1:0\"\naddress = \"{}\"\n[ramp]\nmin_duration_s = 0.3\nmax_velocity = 1.0\n[timeouts]\nstate_timeout_ms = 200\n",
        emulator.local_addr()
    );
    let cfg = Config::parse(&text, Path::new("/nonexistent/no_alloc.toml")).expect("config");
    let mut switched = cfg.clone();
    switched.controller.mode = adaptive::Mode::Composite;

    let endpoint =
        a1_proto::udp::PcEndpoint::bind(cfg.robot.local, emulator.local_addr(), cfg.robot.variant)
            .expect("bind");
    let shared = Arc::new(RtShared::new());
    let (rt_tel, mut consumer, _events) = a1legd::telemetry::channel(1 << 14, 256);
    let (mut handover_tx, handover_rx) = rt::handover_channel();
    let mut rt_loop = RtLoop::new(
        endpoint,
        loop_params(&cfg, 1),
        build_controller(&cfg).expect("controller"),
        handover_rx,
        rt_tel,
        shared.clone(),
    );
    // The handover is built here, off the loop's thread, like the control plane does.
    let handover = Box::new(Handover {
        params: loop_params(&switched, 2),
        controller: build_controller(&switched).expect("controller"),
        pushed_at_tick: 0,
    });

    let sh = shared.clone();
    let loop_thread = std::thread::spawn(move || {
        let period = Duration::from_micros(300);
        let mut t = 0u64;
        let mut run = |n: usize, rt_loop: &mut RtLoop| {
            for _ in 0..n {
                t += 1_000_000;
                rt_loop.tick(t, t);
                // Give the lockstep emulator time to answer (sleeping does not allocate).
                std::thread::sleep(period);
            }
        };
        // Warm-up: connect, ramp, reach Run (first uses of lazily initialised state).
        run(1500, &mut rt_loop);
        assert_eq!(rt_loop.supervisor().state(), SupervisorState::Run);
        // The counter sees this thread's allocations (and nothing else's).
        COUNTING.with(|c| c.set(true));
        drop(std::hint::black_box(vec![0u8; 16]));
        COUNTING.with(|c| c.set(false));
        assert_eq!(ALLOCATIONS.swap(0, Ordering::Relaxed), 2);
        COUNTING.with(|c| c.set(true));
        run(1500, &mut rt_loop);
        // Mid-run: a configuration switch arrives (pushed by the main thread).
        sh.request(OperatorRequest::None);
        while sh.generation.load(Ordering::Relaxed) != 2 {
            run(1, &mut rt_loop);
        }
        run(500, &mut rt_loop);
        sh.request(OperatorRequest::Estop);
        run(200, &mut rt_loop);
        let faulted = rt_loop.supervisor().state() == SupervisorState::Fault;
        sh.request(OperatorRequest::Rearm);
        run(1500, &mut rt_loop);
        COUNTING.with(|c| c.set(false));
        (faulted, rt_loop.supervisor().state())
    });
    std::thread::sleep(Duration::from_millis(800));
    assert!(handover_tx.tx.push(handover).is_ok());
    // Drain telemetry as the recorder would, so the rings never fill.
    let mut retired = 0;
    while !loop_thread.is_finished() {
        while consumer.samples.pop().is_ok() {}
        while consumer.rt_events.pop().is_ok() {}
        retired += handover_tx.collect_retired();
        std::thread::sleep(Duration::from_millis(5));
    }
    let (faulted, end_state) = loop_thread.join().expect("loop thread");
    assert!(faulted, "the e-stop did not latch a fault");
    assert_eq!(
        end_state,
        SupervisorState::Run,
        "re-arm did not lead back to Run"
    );
    assert_eq!(shared.mode(), ControllerMode::Composite);
    retired += handover_tx.collect_retired();
    assert_eq!(
        retired, 1,
        "the retired controller came back to be dropped here"
    );
    assert_eq!(
        ALLOCATIONS.load(Ordering::Relaxed),
        0,
        "the RT loop allocated or freed memory on its thread"
    );
    emulator.stop();
}
