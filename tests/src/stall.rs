//! Stall injection, for tests of the last-gasp path only: the test binary `a1legd-stalling`
//! (the daemon with its RT clock wrapped; the shipped `a1legd` has none of this) reads
//! `A1LEGD_STALL_AFTER_TICKS=N`, which makes the RT thread sleep for ever after N ticks, or
//! `A1LEGD_PANIC_AFTER_TICKS=N`, which makes it panic there. Neither the loop crate nor the
//! daemon knows of it: the daemon runs its loop on whatever clock the wrapper makes.

use leg_loop::Clock;

pub const STALL_VAR: &str = "A1LEGD_STALL_AFTER_TICKS";
pub const PANIC_VAR: &str = "A1LEGD_PANIC_AFTER_TICKS";

/// What to do after `after_ticks` ticks.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum Stall {
    SleepForever { after_ticks: u64 },
    Panic { after_ticks: u64 },
}

#[derive(Debug, thiserror::Error, PartialEq, Eq)]
pub enum StallError {
    #[error("{var}={value:?}: expected a number of ticks")]
    NotANumber { var: &'static str, value: String },
    #[error("{STALL_VAR} and {PANIC_VAR} are both set; set one")]
    Both,
}

impl Stall {
    /// The stall the environment asks for, if any.
    pub fn from_env() -> Result<Option<Stall>, StallError> {
        let read = |var: &'static str| std::env::var(var).ok().map(|v| (var, v));
        Self::parse(read(STALL_VAR), read(PANIC_VAR))
    }

    fn parse(
        stall: Option<(&'static str, String)>,
        panic: Option<(&'static str, String)>,
    ) -> Result<Option<Stall>, StallError> {
        let ticks = |(var, value): (&'static str, String)| {
            value
                .trim()
                .parse::<u64>()
                .map_err(|_| StallError::NotANumber { var, value })
        };
        match (stall, panic) {
            (Some(_), Some(_)) => Err(StallError::Both),
            (Some(s), None) => Ok(Some(Stall::SleepForever {
                after_ticks: ticks(s)?,
            })),
            (None, Some(p)) => Ok(Some(Stall::Panic {
                after_ticks: ticks(p)?,
            })),
            (None, None) => Ok(None),
        }
    }
}

/// The loop's clock, stalling the thread in the sleep after the configured tick: `run`
/// sleeps once before every tick, so the sleep that follows tick N never returns.
#[derive(Debug)]
pub struct StallClock<C> {
    inner: C,
    stall: Option<Stall>,
    sleeps: u64,
}

impl<C: Clock> StallClock<C> {
    pub fn new(inner: C, stall: Option<Stall>) -> Self {
        StallClock {
            inner,
            stall,
            sleeps: 0,
        }
    }
}

impl<C: Clock> Clock for StallClock<C> {
    fn now_ns(&self) -> u64 {
        self.inner.now_ns()
    }

    fn sleep_until_ns(&mut self, deadline_ns: u64) {
        match self.stall {
            Some(Stall::SleepForever { after_ticks }) if self.sleeps == after_ticks => loop {
                std::thread::sleep(std::time::Duration::from_secs(3600));
            },
            Some(Stall::Panic { after_ticks }) if self.sleeps == after_ticks => {
                panic!("stall injection: {PANIC_VAR}={after_ticks} reached")
            }
            _ => {}
        }
        self.sleeps += 1;
        self.inner.sleep_until_ns(deadline_ns);
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use leg_loop::ManualClock;

    fn var(v: &str) -> Option<(&'static str, String)> {
        Some((STALL_VAR, v.to_string()))
    }

    #[test]
    fn the_environment_is_read_strictly() {
        assert_eq!(Stall::parse(None, None), Ok(None));
        assert_eq!(
            Stall::parse(var(" 1500 "), None),
            Ok(Some(Stall::SleepForever { after_ticks: 1500 }))
        );
        assert_eq!(
            Stall::parse(None, Some((PANIC_VAR, "7".into()))),
            Ok(Some(Stall::Panic { after_ticks: 7 }))
        );
        assert_eq!(
            Stall::parse(var("soon"), None),
            Err(StallError::NotANumber {
                var: STALL_VAR,
                value: "soon".into()
            })
        );
        assert_eq!(
            Stall::parse(var("1"), Some((PANIC_VAR, "1".into()))),
            Err(StallError::Both)
        );
    }

    #[test]
    fn panics_in_the_sleep_after_the_configured_tick() {
        let mut c = StallClock::new(ManualClock::new(0), Some(Stall::Panic { after_ticks: 3 }));
        for t in 1..=3 {
            c.sleep_until_ns(t);
        }
        assert_eq!(c.now_ns(), 3);
        let r = std::panic::catch_unwind(std::panic::AssertUnwindSafe(|| c.sleep_until_ns(4)));
        assert!(r.is_err(), "the fourth sleep panics");
    }

    #[test]
    fn without_a_stall_it_is_the_inner_clock() {
        let mut c = StallClock::new(ManualClock::new(0), None);
        for t in 1..=10_000 {
            c.sleep_until_ns(t);
        }
        assert_eq!(c.now_ns(), 10_000);
    }
}
