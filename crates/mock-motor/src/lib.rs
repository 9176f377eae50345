//! An emulated Unitree A1 (or Go1) behind the real low-level UDP protocol: each simulated leg
//! (any of the four) runs its own true-leg plant (leg-plant), the motors of the others hold a
//! standing pose, and seeded network faults can be injected. Every valid command is answered with one state sent to the
//! command's source; malformed datagrams get no answer and are counted.
//!
//! [`spawn`] runs the server on its own thread; the `mock-motor` binary wraps it.

mod embedded;
mod faults;
mod server;
mod stats;

use std::net::SocketAddr;
use std::sync::atomic::{AtomicBool, Ordering};
use std::sync::{Arc, Mutex, PoisonError};
use std::thread::JoinHandle;
use std::time::Duration;

pub use a1_proto::{LegSet, Robot};
pub use embedded::{EmbeddedConfig, EmbeddedConfigError, EmbeddedSettings};
pub use faults::{DEFAULT_ESTOP_BUTTONS, Fate, FaultInjector, FaultSpec, FaultSpecError};
pub use leg_plant::{Leg, Truth, Vec3};
pub use stats::{Malformed, Stats};

/// The pose the nine motors that are not simulated hold, and the simulated leg's default
/// start: (hip, thigh, calf), rad.
pub use leg_plant::STANDING_POSE;

/// How the emulator's physics relates to time.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum EmulatorClock {
    /// Physics advances with the wall clock in fixed periods (absolute deadlines); each
    /// command is answered with the latest state.
    Realtime,
    /// Each valid command advances the physics by exactly one period, then its state is sent:
    /// deterministic, and as fast as the peer sends.
    Lockstep,
}

impl std::fmt::Display for EmulatorClock {
    /// The name the command line and the config take.
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        f.write_str(match self {
            EmulatorClock::Realtime => "realtime",
            EmulatorClock::Lockstep => "lockstep",
        })
    }
}

impl std::str::FromStr for EmulatorClock {
    type Err = MockError;
    fn from_str(s: &str) -> Result<EmulatorClock, MockError> {
        match s.to_ascii_lowercase().as_str() {
            "realtime" => Ok(EmulatorClock::Realtime),
            "lockstep" => Ok(EmulatorClock::Lockstep),
            _ => Err(MockError::Config(format!(
                "unknown clock {s:?}, expected \"realtime\" or \"lockstep\""
            ))),
        }
    }
}

/// Everything the emulator needs.
#[derive(Debug, Clone)]
pub struct MockMotorConfig {
    /// UDP address to serve on (the A1's is port 8007).
    pub listen: SocketAddr,
    pub robot: Robot,
    pub clock: EmulatorClock,
    /// The simulated legs, each its own plant on its three motor slots (the others hold the
    /// standing pose).
    pub legs: LegSet,
    pub truth: Truth,
    pub faults: FaultSpec,
    /// Seeds the sensor noise and the fault decisions.
    pub seed: u64,
    /// Robot-side watchdog (realtime clock only, lockstep time stands still between
    /// commands): no valid command for this long puts the leg's motors in brake until
    /// commands resume.
    pub watchdog: Option<Duration>,
    /// Physics period (a command's worth of time in lockstep).
    pub period: Duration,
    /// Start pose of the simulated leg; `None` is [`STANDING_POSE`].
    pub initial_q: Option<Vec3>,
}

impl Default for MockMotorConfig {
    /// 127.0.0.1:8007, A1, realtime, all four legs, the embedded 2022 truth, no faults, seed 0, no
    /// watchdog, 1 ms.
    fn default() -> MockMotorConfig {
        MockMotorConfig {
            listen: SocketAddr::from(([127, 0, 0, 1], 8007)),
            robot: Robot::A1,
            clock: EmulatorClock::Realtime,
            legs: LegSet::ALL,
            truth: Truth::a1_2022(),
            faults: FaultSpec::default(),
            seed: 0,
            watchdog: None,
            period: Duration::from_millis(1),
            initial_q: None,
        }
    }
}

#[derive(Debug, thiserror::Error)]
pub enum MockError {
    #[error("cannot bind UDP {addr}: {source}")]
    Bind {
        addr: SocketAddr,
        #[source]
        source: std::io::Error,
    },
    #[error("socket error: {0}")]
    Socket(#[from] std::io::Error),
    #[error(transparent)]
    Plant(#[from] leg_plant::PlantError),
    #[error("cannot encode the state: {0}")]
    Encode(#[from] a1_proto::EncodeError),
    #[error("invalid configuration: {0}")]
    Config(String),
    #[error("cannot start the server thread: {0}")]
    Thread(std::io::Error),
}

/// State shared between the server thread and its handle.
#[derive(Debug, Default)]
struct Shared {
    stats: Mutex<Stats>,
    stop: AtomicBool,
    error: Mutex<Option<String>>,
}

impl Shared {
    fn publish(&self, stats: &Stats) {
        *self.stats.lock().unwrap_or_else(PoisonError::into_inner) = *stats;
    }
}

/// A running emulator.
#[derive(Debug)]
pub struct MockMotorHandle {
    local_addr: SocketAddr,
    shared: Arc<Shared>,
    thread: Option<JoinHandle<()>>,
}

/// Binds the socket and starts the server thread.
pub fn spawn(config: MockMotorConfig) -> Result<MockMotorHandle, MockError> {
    let server = server::Server::new(config)?;
    let local_addr = server.local_addr()?;
    let shared = Arc::new(Shared::default());
    let thread_shared = Arc::clone(&shared);
    let thread = std::thread::Builder::new()
        .name("mock-motor".into())
        .spawn(move || {
            let mut server = server;
            if let Err(e) = server.run(&thread_shared) {
                *thread_shared
                    .error
                    .lock()
                    .unwrap_or_else(PoisonError::into_inner) = Some(e.to_string());
            }
        })
        .map_err(MockError::Thread)?;
    Ok(MockMotorHandle {
        local_addr,
        shared,
        thread: Some(thread),
    })
}

impl MockMotorHandle {
    /// The bound address (useful with port 0).
    pub fn local_addr(&self) -> SocketAddr {
        self.local_addr
    }

    /// A live snapshot of the counters.
    pub fn stats(&self) -> Stats {
        *self
            .shared
            .stats
            .lock()
            .unwrap_or_else(PoisonError::into_inner)
    }

    /// The server thread has ended (an `exit` fault, an error, or `stop`).
    pub fn is_finished(&self) -> bool {
        self.thread.as_ref().is_none_or(|t| t.is_finished())
    }

    /// The error that ended the server thread, if one did.
    pub fn error(&self) -> Option<String> {
        self.shared
            .error
            .lock()
            .unwrap_or_else(PoisonError::into_inner)
            .clone()
    }

    /// Stops the server and returns the final counters.
    pub fn stop(mut self) -> Stats {
        self.shutdown();
        self.stats()
    }

    fn shutdown(&mut self) {
        self.shared.stop.store(true, Ordering::SeqCst);
        if let Some(thread) = self.thread.take() {
            // A panic in the server thread leaves the last published counters, which is all
            // the caller can use anyway.
            let _ = thread.join();
        }
    }
}

impl Drop for MockMotorHandle {
    fn drop(&mut self) {
        self.shutdown();
    }
}
