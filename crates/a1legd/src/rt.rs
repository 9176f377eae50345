//! The daemon's real-time pieces around the loop: the set-up of the RT thread (memory lock,
//! CPU pin, SCHED_FIFO or 1 ns timer slack) and CLOCK_MONOTONIC as the loop's [`Clock`].

use leg_loop::Clock;
use std::sync::{Arc, OnceLock};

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

/// Stack of the daemon's service threads (last gasp, recorder). They use under 32 KiB in a
/// normal run (smaps of an unlocked run); an overflow would abort the process that holds the
/// leg, and error paths (the recorder's write errors, finishing a file) were not measured:
/// 1 MiB keeps a wide margin. Pages of it that are never touched cost no memory (see
/// [`lock_process_memory`]).
pub const SERVICE_THREAD_STACK: usize = 1024 * 1024;

/// Stack of the RT thread (Rust's default, stated). Only [`RT_STACK_PREFAULT`] of it is made
/// resident before the loop runs; a deeper call would cost a page fault, never an overflow.
pub const RT_THREAD_STACK: usize = 2 * 1024 * 1024;

/// How deep the RT thread's stack is made resident and locked before the first tick: the
/// loop with four legs, through an e-stop, a re-arm and a reload, touched 60 KiB of it (a
/// debug build without this prefault, smaps), so 512 KiB leaves eight times that.
pub const RT_STACK_PREFAULT: usize = 512 * 1024;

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
static CPU_LATENCY_REQUEST: OnceLock<std::fs::File> = OnceLock::new();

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

/// Locks the process's memory for the RT loop (mlockall), called once everything the loop
/// uses is built and before the RT thread starts:
/// - MCL_CURRENT makes everything mapped now resident and locked: the code of the binary
///   and its libraries (every path of the loop, also the rarely run ones, is in memory before
///   the first tick), the loop, its controllers and the telemetry ring.
/// - MCL_FUTURE | MCL_ONFAULT locks every page mapped later when it is first touched: it is
///   never paged out, but what is reserved and never used (most of every thread's stack, a
///   malloc arena's reserve) costs no memory. What the loop touches later is written when it
///   is built (a reload's controllers) or made resident on purpose (the RT thread's stack,
///   [`setup_current_thread`]).
///
/// A kernel without MCL_ONFAULT (before Linux 4.4) gets MCL_CURRENT | MCL_FUTURE.
pub fn lock_process_memory() -> Result<(), String> {
    // SAFETY: plain syscalls with flag arguments.
    if unsafe { libc::mlockall(libc::MCL_CURRENT) } != 0 {
        return Err(format!("mlockall refused: {}", errno_text()));
    }
    // SAFETY: as above.
    if unsafe { libc::mlockall(libc::MCL_FUTURE | libc::MCL_ONFAULT) } == 0 {
        return Ok(());
    }
    // SAFETY: as above.
    if unsafe { libc::mlockall(libc::MCL_CURRENT | libc::MCL_FUTURE) } != 0 {
        return Err(format!("mlockall refused: {}", errno_text()));
    }
    Ok(())
}

/// Makes the top [`RT_STACK_PREFAULT`] bytes of the calling thread's stack resident (and,
/// with the memory locked, locked): the frame's zeroing touches every page of it.
#[inline(never)]
fn prefault_stack() {
    let mut depth = [0u8; RT_STACK_PREFAULT];
    std::hint::black_box(&mut depth);
}

/// A thread's page faults (minor + major) so far, from `/proc/self/task/TID/stat`.
fn task_page_faults(tid: libc::pid_t) -> Option<u64> {
    use std::io::Read;
    let mut file = std::fs::File::open(format!("/proc/self/task/{tid}/stat")).ok()?;
    // One read into the stack (procfs writes the whole line at once), and no allocation after
    // it: on the RT thread one could touch a fresh page of its malloc arena, a fault the
    // baseline would miss.
    let mut line = [0u8; 1024];
    let n = file.read(&mut line).ok()?;
    page_faults_in_stat(std::str::from_utf8(&line[..n]).ok()?)
}

/// The page faults (minor + major) in a `/proc/.../stat` line; None if it is not one.
pub fn page_faults_in_stat(stat: &str) -> Option<u64> {
    // After the ")" that closes the thread's name: state is field 3, minflt 10, majflt 12.
    let mut fields = stat[stat.rfind(')')? + 1..].split_whitespace();
    let minor: u64 = fields.nth(7)?.parse().ok()?;
    let major: u64 = fields.nth(1)?.parse().ok()?;
    Some(minor + major)
}

/// Counts one thread's page faults from a baseline, readable from any thread.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub struct PageFaultCounter {
    tid: libc::pid_t,
    baseline: u64,
}

impl PageFaultCounter {
    /// Counts the calling thread's faults from now; None without /proc.
    pub fn of_current_thread() -> Option<Self> {
        // SAFETY: gettid has no arguments and cannot fail.
        let tid = unsafe { libc::gettid() };
        Some(Self {
            tid,
            baseline: task_page_faults(tid)?,
        })
    }

    /// Faults since the baseline; None once the thread is gone.
    pub fn since_start(&self) -> Option<u64> {
        Some(task_page_faults(self.tid)?.saturating_sub(self.baseline))
    }
}

/// What the RT thread's set-up achieved, and its page faults from the start of its loop.
#[derive(Debug, Clone, Default, PartialEq)]
pub struct RtSetup {
    pub status: RtStatus,
    /// Set by [`RtSetup::start_counting`] on the RT thread.
    faults: Arc<OnceLock<PageFaultCounter>>,
    /// The count when the thread's loop ended (its /proc entry goes with the thread).
    at_end: Arc<OnceLock<u64>>,
}

impl RtSetup {
    pub fn new(status: RtStatus) -> Self {
        Self {
            status,
            ..Self::default()
        }
    }

    /// The set-up's status with the page faults taken since the loop started (up to its end
    /// once it ended).
    pub fn status_now(&self) -> RtStatus {
        RtStatus {
            page_faults: self
                .at_end
                .get()
                .copied()
                .or_else(|| self.faults.get().and_then(PageFaultCounter::since_start)),
            ..self.status.clone()
        }
    }

    /// Counts the calling thread's page faults from now: call on the RT thread right before
    /// its loop (after the set-up's own allocations and messages).
    pub fn start_counting(&self) {
        if let Some(counter) = PageFaultCounter::of_current_thread() {
            let _ = self.faults.set(counter);
        }
    }

    /// Keeps the count for [`RtSetup::status_now`]; call on the thread once its loop ended.
    pub fn record_end(&self) {
        if let Some(n) = self.faults.get().and_then(PageFaultCounter::since_start) {
            let _ = self.at_end.set(n);
        }
    }
}

/// Records the memory lock's outcome (`memory`: None = disabled by configuration) and makes
/// the thread's stack resident, pins the thread, asks for SCHED_FIFO (falling back to 1 ns
/// timer slack) and for CPUs that wake within `cpu_latency_us` (None: no request). Call on
/// the RT thread before the loop, after [`lock_process_memory`].
pub fn setup_current_thread(
    cpu: Option<usize>,
    priority: i32,
    memory: Option<Result<(), String>>,
    cpu_latency_us: Option<u32>,
) -> RtSetup {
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
    prefault_stack();
    match memory {
        Some(Ok(())) => st.memory_locked = true,
        Some(Err(why)) => st.degraded_reasons.push(why),
        None => st
            .degraded_reasons
            .push("memory locking disabled by configuration".into()),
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
    RtSetup::new(st)
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn the_page_fault_counter_counts_a_threads_first_touches_only() {
        const LEN: usize = 64 * 4096;
        std::thread::spawn(|| {
            // Fresh pages straight from the kernel (an allocator could hand back touched
            // ones): a fault on each first write, none on the second pass.
            // SAFETY: an anonymous private mapping, unmapped below; nothing else uses it.
            let base = unsafe {
                libc::mmap(
                    std::ptr::null_mut(),
                    LEN,
                    libc::PROT_READ | libc::PROT_WRITE,
                    libc::MAP_PRIVATE | libc::MAP_ANONYMOUS,
                    -1,
                    0,
                )
            };
            assert_ne!(base, libc::MAP_FAILED);
            // Small pages, one fault each (a transparent huge page would serve many at once);
            // a kernel without THP refuses the advice, and has only small pages anyway.
            // SAFETY: advice on the mapping just made.
            let _ = unsafe { libc::madvise(base, LEN, libc::MADV_NOHUGEPAGE) };
            // SAFETY: LEN writable bytes at base, ours alone until the munmap.
            let pages = unsafe { std::slice::from_raw_parts_mut(base.cast::<u8>(), LEN) };
            let counter = PageFaultCounter::of_current_thread().expect("/proc");
            let after_nothing = counter.since_start().unwrap();
            pages.iter_mut().step_by(4096).for_each(|b| *b = 1);
            let after_touch = counter.since_start().unwrap();
            pages.iter_mut().step_by(4096).for_each(|b| *b = 2);
            let after_again = counter.since_start().unwrap();
            // SAFETY: the mapping made above, no reference to it left after this.
            unsafe { libc::munmap(base, LEN) };
            assert!(
                after_touch >= after_nothing + 64,
                "{after_nothing} -> {after_touch}"
            );
            assert!(
                after_again <= after_touch + 2,
                "{after_touch} -> {after_again}"
            );
        })
        .join()
        .unwrap();
    }

    #[test]
    fn page_faults_are_read_after_the_last_parenthesis_of_the_name() {
        // A thread name may hold spaces and ")": fields count from the last ")".
        let stat = "42 (a b) c) S 1 42 42 0 -1 4194560 17 0 5 0 1 2";
        assert_eq!(page_faults_in_stat(stat), Some(22));
        assert_eq!(page_faults_in_stat("42 (x) S 1 2"), None);
        assert_eq!(page_faults_in_stat("no name here"), None);
    }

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
