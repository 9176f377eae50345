//! The daemon's real-time pieces around the loop: the set-up of the RT thread (memory lock,
//! CPU pin, SCHED_FIFO or 1 ns timer slack) and CLOCK_MONOTONIC as the loop's [`Clock`].

use leg_loop::Clock;

/// CLOCK_MONOTONIC, ns.
pub fn monotonic_ns() -> u64 {
    let mut ts = libc::timespec {
        tv_sec: 0,
        tv_nsec: 0,
    };
    // SAFETY: clock_gettime writes into the valid timespec we pass.
    unsafe {
        libc::clock_gettime(libc::CLOCK_MONOTONIC, &mut ts);
    }
    ts.tv_sec as u64 * 1_000_000_000 + ts.tv_nsec as u64
}

/// The loop's clock on the robot PC: CLOCK_MONOTONIC, absolute-deadline sleeps
/// (clock_nanosleep TIMER_ABSTIME, restarted after a signal).
#[derive(Debug, Clone, Copy, Default)]
pub struct MonotonicClock;

impl Clock for MonotonicClock {
    fn now_ns(&self) -> u64 {
        monotonic_ns()
    }

    fn sleep_until_ns(&mut self, deadline_ns: u64) {
        let ts = libc::timespec {
            tv_sec: (deadline_ns / 1_000_000_000) as libc::time_t,
            tv_nsec: (deadline_ns % 1_000_000_000) as libc::c_long,
        };
        loop {
            // SAFETY: a valid timespec; a null remainder is allowed with TIMER_ABSTIME.
            let r = unsafe {
                libc::clock_nanosleep(
                    libc::CLOCK_MONOTONIC,
                    libc::TIMER_ABSTIME,
                    &ts,
                    std::ptr::null_mut(),
                )
            };
            if r != libc::EINTR {
                break;
            }
        }
    }
}

/// Stack of the daemon's service threads (last gasp, recorder). mlockall (MCL_CURRENT |
/// MCL_FUTURE) makes every thread's whole stack resident, so the default 2 MiB each would be
/// 2 MiB of locked memory per thread; they use under 32 KiB in a normal run (smaps of an
/// unlocked run). An overflow would abort the process that holds the leg, and error paths
/// (the recorder's write errors, finishing a file) were not measured: 1 MiB keeps a wide
/// margin. The RT thread keeps the default 2 MiB.
pub const SERVICE_THREAD_STACK: usize = 1024 * 1024;

/// Stack of the status socket's threads (the server and one per client).
pub const STATUS_THREAD_STACK: usize = 256 * 1024;

// ---- real-time set-up of the current thread ----

/// What the real-time set-up achieved.
pub use a1legd_api::status::RtStatus;

fn errno_text() -> String {
    std::io::Error::last_os_error().to_string()
}

/// The process's PM QoS request on the CPUs' wake-up latency, held open for its life (the
/// kernel drops the request when the file is closed).
static CPU_LATENCY_REQUEST: std::sync::OnceLock<std::fs::File> = std::sync::OnceLock::new();

/// Asks the kernel to keep every CPU out of idle states slower than `us` to leave
/// (`/dev/cpu_dma_latency`): waking from a deep idle state, or on a virtual machine from a
/// halted virtual CPU, costs tens to hundreds of microseconds of the loop's wake-up.
/// cyclictest makes the same request (0 us) before it measures.
fn request_cpu_latency(us: u32) -> Result<(), String> {
    use std::io::Write;
    let path = "/dev/cpu_dma_latency";
    let value = i32::try_from(us).map_err(|_| format!("{us} us is out of range"))?;
    let mut file = std::fs::OpenOptions::new()
        .write(true)
        .open(path)
        .map_err(|e| format!("cannot open {path}: {e}"))?;
    file.write_all(&value.to_ne_bytes())
        .map_err(|e| format!("cannot write {path}: {e}"))?;
    // A second set-up in the same process keeps the first request.
    let _ = CPU_LATENCY_REQUEST.set(file);
    Ok(())
}

/// Locks memory, pins the thread, asks for SCHED_FIFO (falling back to 1 ns timer slack) and
/// for CPUs that wake within `cpu_latency_us` (None: no request). Call on the RT thread
/// before the loop.
pub fn setup_current_thread(
    cpu: Option<usize>,
    priority: i32,
    lock_memory: bool,
    cpu_latency_us: Option<u32>,
) -> RtStatus {
    let mut st = RtStatus {
        priority,
        cpu,
        ..RtStatus::default()
    };
    if let Some(us) = cpu_latency_us
        && let Err(why) = request_cpu_latency(us)
    {
        st.degraded_reasons
            .push(format!("CPU wake-up latency request refused: {why}"));
    }
    if lock_memory {
        // SAFETY: plain syscall with flag arguments.
        let r = unsafe { libc::mlockall(libc::MCL_CURRENT | libc::MCL_FUTURE) };
        if r == 0 {
            st.memory_locked = true;
        } else {
            st.degraded_reasons
                .push(format!("mlockall refused: {}", errno_text()));
        }
    } else {
        st.degraded_reasons
            .push("memory locking disabled by configuration".into());
    }
    match cpu {
        Some(cpu) => {
            // SAFETY: cpu_set_t is plain data; CPU_SET writes inside it; 0 = this thread.
            let r = unsafe {
                let mut set: libc::cpu_set_t = std::mem::zeroed();
                libc::CPU_SET(cpu, &mut set);
                libc::sched_setaffinity(0, std::mem::size_of::<libc::cpu_set_t>(), &set)
            };
            if r == 0 {
                st.pinned = true;
            } else {
                st.degraded_reasons
                    .push(format!("cannot pin to CPU {cpu}: {}", errno_text()));
            }
        }
        None => st
            .degraded_reasons
            .push("no CPU configured: not pinned".into()),
    }
    let param = libc::sched_param {
        sched_priority: priority,
    };
    // SAFETY: valid sched_param; 0 = this thread.
    let r = unsafe { libc::sched_setscheduler(0, libc::SCHED_FIFO, &param) };
    if r == 0 {
        st.sched_fifo = true;
    } else {
        st.degraded_reasons.push(format!(
            "SCHED_FIFO priority {priority} refused: {}",
            errno_text()
        ));
        // SAFETY: prctl with integer arguments.
        let r = unsafe { libc::prctl(libc::PR_SET_TIMERSLACK, 1 as libc::c_ulong, 0, 0, 0) };
        if r == 0 {
            st.timer_slack_1ns = true;
        } else {
            st.degraded_reasons
                .push(format!("timer slack 1 ns refused: {}", errno_text()));
        }
    }
    st.realtime = st.sched_fifo && st.memory_locked && (cpu.is_none() || st.pinned);
    st
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn the_monotonic_clock_sleeps_until_the_deadline() {
        let mut c = MonotonicClock;
        let t0 = c.now_ns();
        c.sleep_until_ns(t0 + 2_000_000);
        assert!(c.now_ns() >= t0 + 2_000_000);
        // A deadline in the past returns at once.
        c.sleep_until_ns(t0);
        assert!(c.now_ns() >= t0);
    }
}
