//! A watch on the machine itself while a scenario runs: one thread per CPU, pinned there at
//! SCHED_FIFO 90 when allowed (above the daemon's loop, the emulator and the tap), sleeping
//! 1 ms at a time and keeping the longest it overslept. A virtual CPU that the host holds back
//! for tens of milliseconds stops every process on it, whatever its priority; the probe on
//! that CPU sees it, so a scenario that trips where it must not can tell such a pause from a
//! fault of the product. It costs a few microseconds a millisecond on each CPU.

use std::sync::Arc;
use std::sync::atomic::{AtomicBool, AtomicU64, Ordering};
use std::thread::JoinHandle;
use std::time::{Duration, Instant};

const PERIOD: Duration = Duration::from_millis(1);
const PRIORITY: i32 = 90;

/// The running probe threads; they stop when it is dropped.
pub struct PauseProbe {
    worst_ns: Arc<AtomicU64>,
    stop: Arc<AtomicBool>,
    threads: Vec<JoinHandle<()>>,
}

impl PauseProbe {
    /// One thread on each CPU this process may run on.
    pub fn start() -> PauseProbe {
        let worst_ns = Arc::new(AtomicU64::new(0));
        let stop = Arc::new(AtomicBool::new(false));
        let threads = allowed_cpus()
            .into_iter()
            .map(|cpu| {
                let (worst_ns, stop) = (worst_ns.clone(), stop.clone());
                std::thread::spawn(move || watch(cpu, &worst_ns, &stop))
            })
            .collect();
        PauseProbe {
            worst_ns,
            stop,
            threads,
        }
    }

    /// The longest any probe woke up late since the start.
    pub fn worst(&self) -> Duration {
        Duration::from_nanos(self.worst_ns.load(Ordering::Relaxed))
    }
}

impl Drop for PauseProbe {
    fn drop(&mut self) {
        self.stop.store(true, Ordering::Relaxed);
        for t in self.threads.drain(..) {
            let _ = t.join();
        }
    }
}

fn watch(cpu: usize, worst_ns: &AtomicU64, stop: &AtomicBool) {
    pin_and_raise(cpu);
    keep_worst_lateness(std::thread::sleep, worst_ns, stop);
}

/// Sleeps a [`PERIOD`] at a time with `sleep` until `stop`, keeping the longest oversleep.
fn keep_worst_lateness(mut sleep: impl FnMut(Duration), worst_ns: &AtomicU64, stop: &AtomicBool) {
    while !stop.load(Ordering::Relaxed) {
        let asleep = Instant::now();
        sleep(PERIOD);
        let late = asleep.elapsed().saturating_sub(PERIOD);
        worst_ns.fetch_max(late.as_nanos() as u64, Ordering::Relaxed);
    }
}

fn allowed_cpus() -> Vec<usize> {
    // SAFETY: a zeroed cpu_set_t is a valid empty set; sched_getaffinity fills it.
    let mut set: libc::cpu_set_t = unsafe { std::mem::zeroed() };
    let size = std::mem::size_of::<libc::cpu_set_t>();
    // SAFETY: the set and its size are valid.
    if unsafe { libc::sched_getaffinity(0, size, &mut set) } != 0 {
        return vec![0];
    }
    // SAFETY: CPU_ISSET reads the set within its size.
    (0..libc::CPU_SETSIZE as usize)
        .filter(|&c| unsafe { libc::CPU_ISSET(c, &set) })
        .collect()
}

/// Pins the calling thread to `cpu` and makes it SCHED_FIFO; without the privilege it stays
/// where and as it is (and then sees the machine's load too: a stricter watch, not a looser).
fn pin_and_raise(cpu: usize) {
    // SAFETY: as in `allowed_cpus`; the call changes only the calling thread.
    unsafe {
        let mut set: libc::cpu_set_t = std::mem::zeroed();
        libc::CPU_SET(cpu, &mut set);
        libc::sched_setaffinity(0, std::mem::size_of::<libc::cpu_set_t>(), &set);
    }
    crate::make_current_thread_fifo(PRIORITY);
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn the_longest_oversleep_is_kept() {
        let (worst_ns, stop) = (AtomicU64::new(0), AtomicBool::new(false));
        let mut naps = 0;
        // The fourth nap is held 30 ms (a paused CPU); the sixth is the last.
        keep_worst_lateness(
            |d| {
                naps += 1;
                std::thread::sleep(if naps == 4 {
                    Duration::from_millis(30)
                } else {
                    d
                });
                if naps == 6 {
                    stop.store(true, Ordering::Relaxed);
                }
            },
            &worst_ns,
            &stop,
        );
        let worst = Duration::from_nanos(worst_ns.load(Ordering::Relaxed));
        assert!(worst >= Duration::from_millis(29), "{worst:?}");
    }

    #[test]
    fn a_probe_watches_every_allowed_cpu_and_stops_when_dropped() {
        let cpus = allowed_cpus();
        assert!(!cpus.is_empty());
        let probe = PauseProbe::start();
        assert_eq!(probe.threads.len(), cpus.len());
        drop(probe);
    }
}
