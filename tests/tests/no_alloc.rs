//! (g) The RT loop body allocates nothing: a counting global allocator (allocation-counter)
//! counts the allocations and frees made on the loop's thread while the daemon's tick runs
//! thousands of times over UDP against a loopback emulator (lockstep), through Run, a
//! configuration switch, an e-stop and a re-arm, with all four legs driven by a setpoint
//! stream (the local source) that another thread feeds at about 200 Hz.

use a1legd::udp_link::UdpLink;
use a1legd_api::config::Config;
use leg_loop::names::PathSource;
use leg_loop::stream::{ROBOT_JOINTS, SetpointSample, setpoint_channel};
use leg_loop::supervisor::OperatorRequest;
use leg_loop::{ControlLoop, ControllerMode, Handover, ManualClock, SupervisorState};
use std::path::Path;
use std::sync::Arc;
use std::sync::atomic::{AtomicU64, Ordering};
use std::time::Duration;

#[test]
fn the_loop_body_does_not_allocate_after_warm_up() {
    let emulator = mock_motor::spawn(mock_motor::MockMotorConfig {
        listen: "127.0.0.1:0".parse().unwrap(),
        clock: mock_motor::EmulatorClock::Lockstep,
        ..mock_motor::MockMotorConfig::default()
    })
    .expect("start the emulator");
    let text = format!(
        "[robot]\nlegs = \"all\"\nlocal = \"127.0.0.1:0\"\naddress = \"{}\"\n[ramp]\nmin_duration_s = 0.3\nmax_velocity = 1.0\n[timeouts]\nstate_timeout_ms = 200\n[setpoints]\nlocal = true\nsource = \"local\"\n",
        emulator.local_addr()
    );
    let cfg = Config::parse(&text, Path::new("/nonexistent/no_alloc.toml")).expect("config");
    let mut switched = cfg.clone();
    switched.controller.mode = adaptive::Mode::Composite;

    let endpoint =
        a1_proto::udp::PcEndpoint::bind(cfg.robot.local, emulator.local_addr(), cfg.robot.variant)
            .expect("bind");
    let (rt_tel, mut consumer, _events) = leg_loop::telemetry::channel(1 << 14, 256);
    let (mut handover_tx, handover_rx) = leg_loop::handover_channel();
    let (status_tx, status) = leg_loop::status_channel();
    let (mut setpoints, setpoints_rx) = setpoint_channel();
    let mut rt_loop = ControlLoop::new(
        UdpLink::new(endpoint),
        cfg.loop_params(1),
        cfg.build_controllers().expect("controllers"),
    )
    .expect("loop")
    .with_handover(handover_rx)
    .with_telemetry(rt_tel)
    .with_status(status_tx)
    .with_setpoints(setpoints_rx);
    // Each leg's path start: the stream moves a little around it.
    let mut start = [0.0; ROBOT_JOINTS];
    for p in cfg.loop_params(1).driven() {
        let q = p.trajectory.at(0.0).q;
        for j in 0..3 {
            start[3 * p.leg.index() + j] = q[j];
        }
    }
    // The loop's (manual) clock, for the stream's arrival times.
    let loop_now = Arc::new(AtomicU64::new(0));
    let shared = rt_loop.shared().clone();
    // The handover is built here, off the loop's thread, like the control plane does.
    let handover = Box::new(Handover {
        params: switched.loop_params(2),
        controllers: switched.build_controllers().expect("controllers"),
        pushed_at_tick: 0,
    });

    let sh = shared.clone();
    let now = loop_now.clone();
    let loop_thread = std::thread::spawn(move || {
        let mut clock = ManualClock::new(0);
        let mut run = |n: usize, rt_loop: &mut ControlLoop<UdpLink>| {
            for _ in 0..n {
                clock.advance(1_000_000);
                now.store(leg_loop::Clock::now_ns(&clock), Ordering::Relaxed);
                rt_loop.tick(&clock, leg_loop::Clock::now_ns(&clock));
                // Give the lockstep emulator time to answer (sleeping does not allocate).
                std::thread::sleep(Duration::from_micros(300));
            }
        };
        // Warm-up: connect, ramp, reach Run (first uses of lazily initialised state).
        run(1500, &mut rt_loop);
        assert_eq!(rt_loop.supervisor().state(), SupervisorState::Run);
        // The counter sees this thread's allocations and frees.
        let seen = allocation_counter::measure(|| {
            drop(std::hint::black_box(vec![0u8; 16]));
        });
        assert_eq!((seen.count_total, seen.count_current), (1, 0));
        let mut faulted = false;
        let info = allocation_counter::measure(|| {
            run(1500, &mut rt_loop);
            // Mid-run: a configuration switch arrives (pushed by the main thread).
            while rt_loop.params().generation != 2 {
                run(1, &mut rt_loop);
            }
            run(500, &mut rt_loop);
            sh.request(OperatorRequest::Estop);
            run(200, &mut rt_loop);
            faulted = rt_loop.supervisor().state() == SupervisorState::Fault;
            sh.request(OperatorRequest::Rearm);
            run(1500, &mut rt_loop);
        });
        let legs = a1_proto::Leg::ALL.map(|l| rt_loop.leg_supervisor(l).map(|s| s.state()));
        assert_eq!(
            legs,
            [Some(SupervisorState::Run); 4],
            "every leg is driven and runs"
        );
        (
            faulted,
            rt_loop.supervisor().state(),
            info,
            rt_loop.status_counts(),
        )
    });
    std::thread::sleep(Duration::from_millis(800));
    assert!(handover_tx.tx.push(handover).is_ok());
    // Drain telemetry as the recorder would, so the rings never fill.
    let mut retired = 0;
    let mut k = 0.0f64;
    while !loop_thread.is_finished() {
        while consumer.samples.pop().is_ok() {}
        while consumer.rt_events.pop().is_ok() {}
        while consumer.setpoints.pop().is_ok() {}
        retired += handover_tx.collect_retired();
        let mut q = start;
        for v in q.iter_mut() {
            *v += 0.01 * (k * 0.02).sin();
        }
        k += 1.0;
        setpoints.offer(SetpointSample {
            source: PathSource::Local,
            arrival_ns: loop_now.load(Ordering::Relaxed),
            after_ns: 0,
            legs: [true; 4],
            q,
            dq: None,
            ddq: None,
        });
        std::thread::sleep(Duration::from_millis(5));
    }
    let (faulted, end_state, info, counts) = loop_thread.join().expect("loop thread");
    assert!(
        counts.setpoints_taken > 1000,
        "the stream drove the legs: {counts:?}"
    );
    assert!(faulted, "the e-stop did not latch a fault");
    assert_eq!(
        end_state,
        SupervisorState::Run,
        "re-arm did not lead back to Run"
    );
    for l in status.latest().driven() {
        assert_eq!(
            l.sample.mode,
            ControllerMode::Composite,
            "{:?}",
            l.sample.leg
        );
    }
    retired += handover_tx.collect_retired();
    assert_eq!(
        retired, 1,
        "the retired controller came back to be dropped here"
    );
    assert_eq!(
        (info.count_total, info.count_current),
        (0, 0),
        "the RT loop allocated or freed memory on its thread: {info:?}"
    );
    emulator.stop();
}
