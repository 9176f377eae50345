//! The offline experiment runs the daemon's loop: a real `a1legd` process drives its embedded
//! emulator over loopback UDP and records every tick; the states it received are replayed,
//! tick by tick, into the loop `a1leg experiment` builds (`experiment_loop`), and every
//! command it computes equals, bit for bit, the command the daemon sent. Timing only decides
//! which ticks got a fresh state, and that is in the recording too.

use a1leg::cli::experiment::runner::experiment_loop;
use a1legd_api::config::Config;
use a1legd_api::recording::read_recording;
use hil_tests::*;
use leg_loop::links::{ScriptedLink, leg_state};
use leg_loop::{Clock, ManualClock, SupervisorState};
use std::time::Duration;

/// Runs the daemon for 3 s and returns its recording, from a run in which every fresh state
/// was the robot's next tick. The replay numbers the states one robot tick apart, as the
/// lockstep emulator sends them; the recording does not carry the robot's tick, so a run in
/// which a loaded machine made the daemon read two states in one tick (one superseded) or
/// refuse a late one cannot be replayed exactly, and is run again (at most three times).
fn replayable_run(dir: &std::path::Path, config: &std::path::Path) -> std::path::PathBuf {
    for attempt in 1..=3 {
        let run = dir.join(format!("run{attempt}"));
        std::fs::create_dir_all(&run).expect("a run directory");
        let text = std::fs::read_to_string(config).expect("read the config");
        let config = run.join("a1legd.toml");
        std::fs::write(
            &config,
            text.replace(&dir.display().to_string(), &run.display().to_string()),
        )
        .expect("write the run's config");
        let summary = run.join("summary.json");
        let summary_arg = summary.display().to_string();
        let mut daemon = spawn_daemon(
            &config,
            &["--duration", "3", "--summary-json", &summary_arg],
        );
        assert!(daemon.wait(Duration::from_secs(60)).success());
        let s: serde_json::Value =
            serde_json::from_slice(&std::fs::read(&summary).expect("the daemon wrote its summary"))
                .expect("the summary is JSON");
        let skipped = num(&s, "protocol.superseded")
            + num(&s, "loop_counters.late_states")
            + num(&s, "loop_counters.reordered_states")
            + num(&s, "loop_counters.duplicate_states");
        if skipped > 0.0 {
            eprintln!(
                "attempt {attempt}: {skipped} states superseded, late or out of order: again"
            );
            continue;
        }
        return std::fs::read_dir(&run)
            .expect("list the run directory")
            .filter_map(Result::ok)
            .map(|e| e.path())
            .find(|p| p.extension().is_some_and(|x| x == "mcap"))
            .expect("the daemon wrote a recording");
    }
    panic!("no run in three without a superseded, late or out-of-order state (a loaded machine)");
}

#[test]
fn the_experiments_loop_sends_what_the_daemon_sent_for_the_same_states() {
    let dir = tempfile::Builder::new()
        .prefix("replay")
        .tempdir()
        .expect("a temporary directory");
    let config = dir.path().join("a1legd.toml");
    std::fs::write(
        &config,
        format!(
            r#"[robot]
local = "127.0.0.1:0"
[ramp]
min_duration_s = 0.3
max_velocity = 1.0
[timeouts]
state_timeout_ms = 200
[realtime]
priority = 70
[recording]
enabled = true
dir = "{dir}"
[telemetry]
status_line = false
[status]
socket = "{dir}/status.sock"
[emulator]
enabled = true
clock = "lockstep"
seed = 7
initial_q = [0.0, 0.9, -1.8]
"#,
            dir = dir.path().display()
        ),
    )
    .expect("write the config");
    let file = replayable_run(dir.path(), &config);
    let rec = read_recording(&file).expect("read the recording");
    assert_eq!(rec.states.len(), rec.commands.len());
    for (k, (s, c)) in rec.states.iter().zip(&rec.commands).enumerate() {
        assert_eq!((s.tick, c.tick), (k as u64, k as u64), "a tick is missing");
    }
    let run_ticks = rec
        .states
        .iter()
        .filter(|s| s.state == SupervisorState::Run)
        .count();
    assert!(run_ticks > 1000, "only {run_ticks} ticks in Run");

    let cfg = Config::load(&config).expect("the daemon's config");
    let nominal = leg_dynamics::LegModel::a1_nominal(leg_dynamics::Leg::FR);
    let mut replay =
        experiment_loop(ScriptedLink::new(), &cfg, &nominal).expect("the experiment's loop");
    let motors = cfg.first_leg().motors();
    let mut clock = ManualClock::new(0);
    let mut compared = 0;
    let mut robot_tick = 0u32;
    for (s, c) in rec.states.iter().zip(&rec.commands) {
        if s.fresh_state {
            // The recording keeps the states the daemon used; each had a newer robot tick.
            let mut state = leg_state(cfg.robot.variant, motors, s.q, s.dq, s.tau_est);
            robot_tick += 1;
            state.tick = robot_tick;
            replay.link_mut().push_state(state);
        } else {
            replay.link_mut().push_silence(1);
        }
        if s.state == SupervisorState::Stopping && !replay.shared().stop_requested() {
            // The daemon saw the end of its bounded run at this tick.
            replay.shared().request_stop();
        }
        clock.advance(cfg.realtime.period_ns);
        let out = *replay.tick(&clock, clock.now_ns()).sample();
        assert_eq!(out.state, s.state, "tick {}", s.tick);
        assert_eq!(
            (out.tau_cmd, out.kp_cmd, out.kd_cmd),
            (c.tau_cmd, c.kp_cmd, c.kd_cmd),
            "tick {} ({})",
            s.tick,
            s.state
        );
        compared += 1;
    }
    assert_eq!(compared, rec.states.len());
}
