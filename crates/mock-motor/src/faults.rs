//! Network and robot faults: the specification (parsed from a string) and the seeded
//! decisions taken for each outgoing state.

use std::fmt;
use std::str::FromStr;
use std::time::Duration;

use a1_proto::{Buttons, Leg};
use rand::{Rng, SeedableRng};
use rand_chacha::ChaCha8Rng;

/// Which faults to inject. Parsed from a comma-separated list of `key=value`, e.g.
/// `drop=0.05,burst=0.01:20,delay=2ms,jitter=1ms,duplicate=0.01,reorder=0.01,corrupt=0.01,
/// truncate=0.01,blackout=1.0s+0.2s,exit=5s,estop_at=3s,estop_buttons=L2+B`. Times are on the emulator's clock
/// (simulated time in lockstep, elapsed wall time in realtime); a bare number is seconds.
#[derive(Debug, Clone, PartialEq)]
pub struct FaultSpec {
    /// Probability that a state is dropped.
    pub drop: f64,
    /// Probability that a burst of drops starts at a state, and the burst length (states).
    pub burst: Option<(f64, u32)>,
    /// Fixed delay of every state.
    pub delay: Duration,
    /// Extra delay, uniform in [0, jitter].
    pub jitter: Duration,
    /// Probability that a state is sent twice.
    pub duplicate: f64,
    /// Probability that a state is swapped with the next one.
    pub reorder: f64,
    /// Probability that a state's CRC is corrupted.
    pub corrupt: f64,
    /// Probability that a state is cut short.
    pub truncate: f64,
    /// A silent window: no states are sent from `start` for `length` (commands still count).
    pub blackout: Option<(Duration, Duration)>,
    /// The emulator stops at this time, as if the robot died.
    pub exit: Option<Duration>,
    /// From this time on the state's wireless remote reports a pressed button (the daemon's
    /// remote e-stop).
    pub estop_at: Option<Duration>,
    /// The buttons reported from `estop_at` on (default L2+B).
    pub estop_buttons: Buttons,
    /// From this time on one leg's three motors report [`OVERHEAT_CELSIUS`] (a fault of one
    /// leg, not of the link).
    pub overheat: Option<(Leg, Duration)>,
}

/// What an overheated leg's motors report, deg C (above every fault threshold a
/// configuration may set).
pub const OVERHEAT_CELSIUS: i8 = 121;

/// Buttons pressed at `estop_at` unless `estop_buttons` says otherwise.
pub const DEFAULT_ESTOP_BUTTONS: Buttons = Buttons(Buttons::L2.0 | Buttons::B.0);

impl Default for FaultSpec {
    fn default() -> FaultSpec {
        FaultSpec {
            drop: 0.0,
            burst: None,
            delay: Duration::ZERO,
            jitter: Duration::ZERO,
            duplicate: 0.0,
            reorder: 0.0,
            corrupt: 0.0,
            truncate: 0.0,
            blackout: None,
            exit: None,
            estop_at: None,
            estop_buttons: DEFAULT_ESTOP_BUTTONS,
            overheat: None,
        }
    }
}

/// A fault specification that could not be parsed.
#[derive(Debug, Clone, PartialEq, thiserror::Error)]
pub enum FaultSpecError {
    #[error(
        "unknown fault {key:?}; expected one of drop, burst, delay, jitter, duplicate, reorder, corrupt, truncate, blackout, exit, estop_at, estop_buttons, overheat"
    )]
    UnknownKey { key: String },
    #[error("fault entry {entry:?} has no value; expected key=value")]
    MissingValue { entry: String },
    #[error("fault {key:?} is given twice")]
    Repeated { key: String },
    #[error("fault {key}={found:?} is not valid: expected {expected}")]
    BadValue {
        key: String,
        found: String,
        expected: &'static str,
    },
}

const PROBABILITY: &str = "a probability between 0 and 1";
const DURATION: &str = "a duration such as 2ms, 500us, 1.5s or 1.5 (seconds)";

impl FromStr for FaultSpec {
    type Err = FaultSpecError;

    fn from_str(text: &str) -> Result<FaultSpec, FaultSpecError> {
        let mut spec = FaultSpec::default();
        let mut seen: Vec<&str> = Vec::new();
        for entry in text.split(',').map(str::trim).filter(|e| !e.is_empty()) {
            let Some((key, value)) = entry.split_once('=') else {
                return Err(FaultSpecError::MissingValue {
                    entry: entry.to_string(),
                });
            };
            let (key, value) = (key.trim(), value.trim());
            if seen.contains(&key) {
                return Err(FaultSpecError::Repeated {
                    key: key.to_string(),
                });
            }
            let bad = |expected: &'static str| FaultSpecError::BadValue {
                key: key.to_string(),
                found: value.to_string(),
                expected,
            };
            let probability = || parse_probability(value).ok_or_else(|| bad(PROBABILITY));
            let duration = || parse_duration(value).ok_or_else(|| bad(DURATION));
            match key {
                "drop" => spec.drop = probability()?,
                "duplicate" => spec.duplicate = probability()?,
                "reorder" => spec.reorder = probability()?,
                "corrupt" => spec.corrupt = probability()?,
                "truncate" => spec.truncate = probability()?,
                "delay" => spec.delay = duration()?,
                "jitter" => spec.jitter = duration()?,
                "exit" => spec.exit = Some(duration()?),
                "estop_at" => spec.estop_at = Some(duration()?),
                "estop_buttons" => {
                    spec.estop_buttons = value
                        .parse()
                        .map_err(|_| bad("button names joined by '+', e.g. L2+B"))?
                }
                "burst" => {
                    const BURST: &str = "PROBABILITY:LENGTH, e.g. 0.01:20 (length >= 1 states)";
                    let (p, n) = value.split_once(':').ok_or_else(|| bad(BURST))?;
                    let p = parse_probability(p).ok_or_else(|| bad(BURST))?;
                    let n: u32 = n.trim().parse().map_err(|_| bad(BURST))?;
                    if n == 0 {
                        return Err(bad(BURST));
                    }
                    spec.burst = Some((p, n));
                }
                "overheat" => {
                    const OVERHEAT: &str = "LEG:TIME, e.g. RL:3s (a leg of FR, FL, RR, RL)";
                    let (leg, t) = value.split_once(':').ok_or_else(|| bad(OVERHEAT))?;
                    let leg: Leg = leg.parse().map_err(|_| bad(OVERHEAT))?;
                    let t = parse_duration(t).ok_or_else(|| bad(OVERHEAT))?;
                    spec.overheat = Some((leg, t));
                }
                "blackout" => {
                    const BLACKOUT: &str = "START+LENGTH durations, e.g. 1.0s+0.2s";
                    let (s, l) = value.split_once('+').ok_or_else(|| bad(BLACKOUT))?;
                    let s = parse_duration(s).ok_or_else(|| bad(BLACKOUT))?;
                    let l = parse_duration(l).ok_or_else(|| bad(BLACKOUT))?;
                    spec.blackout = Some((s, l));
                }
                _ => {
                    return Err(FaultSpecError::UnknownKey {
                        key: key.to_string(),
                    });
                }
            }
            seen.push(key);
        }
        Ok(spec)
    }
}

impl fmt::Display for FaultSpec {
    /// The canonical string form (parses back to the same spec); empty when there are none.
    fn fmt(&self, f: &mut fmt::Formatter<'_>) -> fmt::Result {
        let mut parts: Vec<String> = Vec::new();
        let secs = |d: &Duration| format!("{}s", d.as_secs_f64());
        for (key, p) in [
            ("drop", self.drop),
            ("duplicate", self.duplicate),
            ("reorder", self.reorder),
            ("corrupt", self.corrupt),
            ("truncate", self.truncate),
        ] {
            if p > 0.0 {
                parts.push(format!("{key}={p}"));
            }
        }
        if let Some((p, n)) = self.burst {
            parts.push(format!("burst={p}:{n}"));
        }
        if !self.delay.is_zero() {
            parts.push(format!("delay={}", secs(&self.delay)));
        }
        if !self.jitter.is_zero() {
            parts.push(format!("jitter={}", secs(&self.jitter)));
        }
        if let Some((s, l)) = &self.blackout {
            parts.push(format!("blackout={}+{}", secs(s), secs(l)));
        }
        if let Some(t) = &self.exit {
            parts.push(format!("exit={}", secs(t)));
        }
        if let Some(t) = &self.estop_at {
            parts.push(format!("estop_at={}", secs(t)));
        }
        if self.estop_buttons != DEFAULT_ESTOP_BUTTONS {
            parts.push(format!("estop_buttons={}", self.estop_buttons));
        }
        if let Some((leg, t)) = &self.overheat {
            parts.push(format!("overheat={leg}:{}", secs(t)));
        }
        f.write_str(&parts.join(","))
    }
}

fn parse_probability(text: &str) -> Option<f64> {
    let p: f64 = text.trim().parse().ok()?;
    (0.0..=1.0).contains(&p).then_some(p)
}

fn parse_duration(text: &str) -> Option<Duration> {
    let text = text.trim();
    let (number, scale) = if let Some(n) = text.strip_suffix("ms") {
        (n, 1e-3)
    } else if let Some(n) = text.strip_suffix("us") {
        (n, 1e-6)
    } else if let Some(n) = text.strip_suffix('s') {
        (n, 1.0)
    } else {
        (text, 1.0)
    };
    let value: f64 = number.trim().parse().ok()?;
    let seconds = value * scale;
    (0.0..1e9)
        .contains(&seconds)
        .then(|| Duration::from_secs_f64(seconds))
}

/// What happens to one outgoing state.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub struct Fate {
    /// Not sent at all (drop, burst or blackout).
    pub dropped: bool,
    /// Dropped because of the blackout window.
    pub blacked_out: bool,
    /// Flip bits of the CRC.
    pub corrupt: bool,
    /// Send only this many bytes.
    pub truncate_to: Option<usize>,
    /// Send it twice.
    pub duplicate: bool,
    /// Hold it back and send it after the next state.
    pub reorder: bool,
    /// Due this many nanoseconds after now.
    pub delay_ns: u64,
}

/// The seeded decisions for a stream of states. Every state draws the same number of random
/// values whatever the spec, so the same seed gives the same decisions for a fault whether or
/// not other faults are enabled.
#[derive(Debug, Clone)]
pub struct FaultInjector {
    spec: FaultSpec,
    rng: ChaCha8Rng,
    burst_left: u32,
}

impl FaultInjector {
    pub fn new(spec: FaultSpec, seed: u64) -> FaultInjector {
        FaultInjector {
            spec,
            // Distinct stream from the plant's sensor noise, which uses the seed itself.
            rng: ChaCha8Rng::seed_from_u64(seed ^ 0x6661_756c_7473_2121),
            burst_left: 0,
        }
    }

    pub fn spec(&self) -> &FaultSpec {
        &self.spec
    }

    /// In the blackout window at `now_ns`.
    pub fn in_blackout(&self, now_ns: u64) -> bool {
        self.spec.blackout.is_some_and(|(start, length)| {
            let start = start.as_nanos() as u64;
            now_ns >= start && now_ns < start.saturating_add(length.as_nanos() as u64)
        })
    }

    /// The robot has died at `now_ns`.
    pub fn exited(&self, now_ns: u64) -> bool {
        self.spec
            .exit
            .is_some_and(|t| now_ns >= t.as_nanos() as u64)
    }

    /// The remote e-stop button is pressed at `now_ns`.
    pub fn estop(&self, now_ns: u64) -> bool {
        self.spec
            .estop_at
            .is_some_and(|t| now_ns >= t.as_nanos() as u64)
    }

    /// The leg that reports overheated motors at `now_ns`, if one does.
    pub fn overheated(&self, now_ns: u64) -> Option<Leg> {
        self.spec
            .overheat
            .filter(|(_, t)| now_ns >= t.as_nanos() as u64)
            .map(|(leg, _)| leg)
    }

    /// Decides the fate of the next state, a datagram of `len` bytes, sent at `now_ns`.
    pub fn next(&mut self, now_ns: u64, len: usize) -> Fate {
        let u: [f64; 8] = std::array::from_fn(|_| self.rng.r#gen::<f64>());
        let mut fate = Fate {
            dropped: false,
            blacked_out: false,
            corrupt: false,
            truncate_to: None,
            duplicate: false,
            reorder: false,
            delay_ns: 0,
        };
        if self.in_blackout(now_ns) {
            fate.dropped = true;
            fate.blacked_out = true;
            return fate;
        }
        if self.burst_left > 0 {
            self.burst_left -= 1;
            fate.dropped = true;
            return fate;
        }
        if let Some((p, length)) = self.spec.burst
            && u[0] < p
        {
            self.burst_left = length - 1;
            fate.dropped = true;
            return fate;
        }
        if u[1] < self.spec.drop {
            fate.dropped = true;
            return fate;
        }
        fate.corrupt = u[2] < self.spec.corrupt;
        if u[3] < self.spec.truncate && len > 1 {
            // Anything from one byte to one byte short.
            let cut = 1 + ((u[7] * (len - 1) as f64) as usize).min(len - 2);
            fate.truncate_to = Some(cut);
        }
        fate.duplicate = u[4] < self.spec.duplicate;
        fate.reorder = u[5] < self.spec.reorder;
        let jitter = (u[6] * self.spec.jitter.as_nanos() as f64) as u64;
        fate.delay_ns = self.spec.delay.as_nanos() as u64 + jitter;
        fate
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn full_example_parses() {
        let s: FaultSpec = "drop=0.05,burst=0.01:20,delay=2ms,jitter=1ms,duplicate=0.01,\
            reorder=0.01,corrupt=0.01,truncate=0.01,blackout=1.0s+0.2s,exit=5s,estop_at=3,\
            estop_buttons=select+A,overheat=rl:2.5s"
            .parse()
            .unwrap();
        assert_eq!(s.overheat, Some((Leg::RL, Duration::from_millis(2500))));
        assert_eq!(s.drop, 0.05);
        assert_eq!(s.burst, Some((0.01, 20)));
        assert_eq!(s.delay, Duration::from_millis(2));
        assert_eq!(s.jitter, Duration::from_millis(1));
        assert_eq!(
            s.blackout,
            Some((Duration::from_secs(1), Duration::from_millis(200)))
        );
        assert_eq!(s.exit, Some(Duration::from_secs(5)));
        assert_eq!(s.estop_at, Some(Duration::from_secs(3)));
        assert_eq!(s.estop_buttons, Buttons::SELECT | Buttons::A);
        assert_eq!(s.to_string().parse::<FaultSpec>().unwrap(), s);
    }

    #[test]
    fn an_overheat_names_its_leg_and_starts_at_its_time() {
        let f = FaultInjector::new("overheat=FL:1s".parse().unwrap(), 0);
        assert_eq!(f.overheated(999_999_999), None);
        assert_eq!(f.overheated(1_000_000_000), Some(Leg::FL));
        let e = "overheat=XX:1s".parse::<FaultSpec>().unwrap_err();
        assert!(e.to_string().contains("LEG:TIME"), "{e}");
    }

    #[test]
    fn empty_spec_is_no_faults() {
        assert_eq!("".parse::<FaultSpec>().unwrap(), FaultSpec::default());
        assert_eq!(FaultSpec::default().to_string(), "");
    }

    #[test]
    fn errors_name_the_offender() {
        let e = "drop=0.1,lose=0.2".parse::<FaultSpec>().unwrap_err();
        assert!(e.to_string().contains("\"lose\""), "{e}");
        let e = "drop=1.5".parse::<FaultSpec>().unwrap_err();
        assert!(e.to_string().contains("drop=\"1.5\"") && e.to_string().contains("probability"));
        let e = "delay=fast".parse::<FaultSpec>().unwrap_err();
        assert!(e.to_string().contains("delay=\"fast\""), "{e}");
        let e = "burst=0.1:0".parse::<FaultSpec>().unwrap_err();
        assert!(e.to_string().contains("burst"), "{e}");
        let e = "blackout=1s".parse::<FaultSpec>().unwrap_err();
        assert!(e.to_string().contains("START+LENGTH"), "{e}");
        let e = "drop".parse::<FaultSpec>().unwrap_err();
        assert!(e.to_string().contains("key=value"), "{e}");
        let e = "drop=0.1,drop=0.2".parse::<FaultSpec>().unwrap_err();
        assert!(e.to_string().contains("twice"), "{e}");
    }

    #[test]
    fn drop_rate_matches_probability_and_is_seeded() {
        let spec: FaultSpec = "drop=0.3".parse().unwrap();
        let count = |seed| {
            let mut f = FaultInjector::new(spec.clone(), seed);
            (0..10_000).filter(|_| f.next(0, 771).dropped).count()
        };
        let n = count(7);
        assert!((2700..3300).contains(&n), "{n} of 10000 dropped");
        assert_eq!(count(7), n);
        assert_ne!(count(8), n);
    }

    #[test]
    fn burst_drops_consecutive_states() {
        let mut f = FaultInjector::new("burst=1.0:5".parse().unwrap(), 1);
        assert!((0..20).all(|_| f.next(0, 771).dropped));
        let mut f = FaultInjector::new("burst=0.01:50".parse().unwrap(), 3);
        let fates: Vec<bool> = (0..20_000).map(|_| f.next(0, 771).dropped).collect();
        // Every run of drops is a whole number of bursts long.
        let mut run = 0;
        for &d in &fates {
            if d {
                run += 1;
            } else {
                assert!(run % 50 == 0, "run of {run}");
                run = 0;
            }
        }
        assert!(fates.iter().any(|&d| d));
    }

    #[test]
    fn blackout_window_and_exit_times() {
        let mut f = FaultInjector::new("blackout=1s+0.5s,exit=3s".parse().unwrap(), 1);
        assert!(!f.next(999_999_999, 771).dropped);
        assert!(f.next(1_000_000_000, 771).blacked_out);
        assert!(f.next(1_499_999_999, 771).blacked_out);
        assert!(!f.next(1_500_000_000, 771).dropped);
        assert!(!f.exited(2_999_999_999));
        assert!(f.exited(3_000_000_000));
    }

    #[test]
    fn truncation_is_shorter_and_delay_within_jitter() {
        let mut f = FaultInjector::new("truncate=1,delay=2ms,jitter=1ms".parse().unwrap(), 5);
        for _ in 0..1000 {
            let fate = f.next(0, 771);
            let cut = fate.truncate_to.unwrap();
            assert!((1..771).contains(&cut), "{cut}");
            assert!(
                (2_000_000..=3_000_000).contains(&fate.delay_ns),
                "{}",
                fate.delay_ns
            );
        }
    }
}
