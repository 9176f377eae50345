//! Runs on a pool of threads, results in index order.

use anyhow::anyhow;
use std::sync::atomic::{AtomicBool, AtomicUsize, Ordering};
use std::sync::{Mutex, MutexGuard, PoisonError};

pub(super) fn lock<T>(m: &Mutex<T>) -> MutexGuard<'_, T> {
    // A panicking worker fails the whole scope anyway; the data behind it is never read then.
    m.lock().unwrap_or_else(PoisonError::into_inner)
}

/// Runs `task(0)` to `task(count - 1)` on `jobs` threads, each taking the next index from a
/// shared counter, and returns their results in index order. After an error no further
/// task starts and the error of the lowest failed index is returned: every lower index had
/// already started and runs to its end, so which error that is does not depend on the
/// scheduling.
pub(super) fn run_tasks<T: Send>(
    count: usize,
    jobs: usize,
    task: impl Fn(usize) -> anyhow::Result<T> + Sync,
) -> anyhow::Result<Vec<T>> {
    let next = AtomicUsize::new(0);
    let stop = AtomicBool::new(false);
    let results: Vec<Mutex<Option<T>>> = (0..count).map(|_| Mutex::new(None)).collect();
    let error: Mutex<Option<(usize, anyhow::Error)>> = Mutex::new(None);
    let worker = || {
        while !stop.load(Ordering::Relaxed) {
            let i = next.fetch_add(1, Ordering::Relaxed);
            if i >= count {
                break;
            }
            match task(i) {
                Ok(r) => *lock(&results[i]) = Some(r),
                Err(e) => {
                    stop.store(true, Ordering::Relaxed);
                    let mut slot = lock(&error);
                    if slot.as_ref().is_none_or(|(j, _)| i < *j) {
                        *slot = Some((i, e));
                    }
                    break;
                }
            }
        }
    };
    std::thread::scope(|s| {
        for _ in 0..jobs.max(1) {
            s.spawn(worker);
        }
    });
    if let Some((_, e)) = error.into_inner().unwrap_or_else(PoisonError::into_inner) {
        return Err(e);
    }
    results
        .into_iter()
        .map(|m| m.into_inner().unwrap_or_else(PoisonError::into_inner))
        .collect::<Option<Vec<_>>>()
        .ok_or_else(|| anyhow!("a task did not report its result"))
}
