//! The safety supervisor: a pure state machine, stepped once per tick, that decides what kind
//! of command goes to the motors. No sockets, clocks or allocation: the tick feeds it the
//! measured state and operator requests and executes the [`Action`] it returns.
//!
//! Connecting (zero torque until `start_states` consecutive fresh states agree and lie inside
//! the joint limits) -> Ramp (quintic, velocity-bounded PD move from the measured pose to the
//! trajectory start) -> Run (the controller) -> Fault (latched damping) -> re-arm -> Ramp.
//! Stop requests lead from any state to Stopping (damping for a configured time) -> Stopped
//! (stop commands). Timeouts are wall time (the tick's clock), not tick counts.

// Joint loops index several parallel fixed-size arrays at once.
#![allow(clippy::needless_range_loop)]

use crate::names::JOINTS;
use crate::names::{FaultReason, SupervisorState};

/// Safety and sequencing parameters, all fixed size (copied into the RT loop).
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct SupervisorParams {
    /// Joint limits (lower, upper), rad.
    pub joint_limits: [(f64, f64); JOINTS],
    /// Distance inside the joint limits that measured positions must keep, rad.
    pub position_band: f64,
    /// Largest measured |dq| per joint, rad/s.
    pub velocity_limit: f64,
    /// Largest measured sum |tau_est * dq| over the leg, W ...
    pub power_limit: f64,
    /// ... for this many consecutive ticks.
    pub power_ticks: u32,
    /// No datagram from the robot for longer than this latches a state-timeout fault, ns.
    pub state_timeout_ns: u64,
    /// States keep arriving but none is fresh (the robot's tick does not advance) for longer
    /// than this: a frozen-state fault, ns.
    pub frozen_timeout_ns: u64,
    /// Consecutive fresh states that must agree before the first ramp (or the first damping).
    pub start_states: u32,
    /// Largest spread of each joint's position over those states, rad.
    pub start_spread: f64,
    /// Largest torque a PD command (ramp, damping) may imply on a motor,
    /// |kp (q_des - q) + kd (dq_des - dq)|, N m.
    pub pd_torque_limit: f64,
    /// |q - q_d| above this on any joint in Run ...
    pub following_error: f64,
    /// ... for longer than this latches a following-error fault, ns.
    pub following_ns: u64,
    /// Motor winding temperatures, deg C: a warning above `temperature_warn`; the torque limit
    /// falls linearly from `temperature_derate` to zero at `temperature_fault`, which trips.
    pub temperature_warn: f64,
    pub temperature_derate: f64,
    pub temperature_fault: f64,
    /// Peak joint speed of the ramp, rad/s.
    pub ramp_max_velocity: f64,
    /// Shortest ramp, ticks.
    pub ramp_min_ticks: u32,
    /// PD gains of the ramp.
    pub ramp_kp: [f64; JOINTS],
    pub ramp_kd: [f64; JOINTS],
    /// Damping gain in Fault and Stopping.
    pub damping_kd: [f64; JOINTS],
    /// Ticks of damping when stopping.
    pub stop_damping_ticks: u32,
    /// Ticks of stop commands before the loop ends.
    pub stop_command_ticks: u32,
    /// Remote buttons (bit mask of the wireless remote) that trigger an e-stop when all are
    /// pressed; 0 disables the remote e-stop.
    pub estop_buttons: u16,
    /// Plausibility ([`crate::plausibility`]): the largest |dq| a motor can report, rad/s;
    pub plausible_velocity: f64,
    /// the largest |tau_est|, N m;
    pub plausible_torque: f64,
    /// the largest disagreement between dq and the change of q over time, rad/s;
    pub plausible_velocity_mismatch: f64,
    /// how far beyond `plausible_velocity` times the time passed a joint may seem to move
    /// (quantization, noise), rad;
    pub plausible_position_margin: f64,
    /// the largest temperature change between two states, deg C;
    pub plausible_temperature_step: f64,
    /// implausible states for longer than this latch a fault, ns.
    pub implausible_fault_ns: u64,
    /// A state older than this by the robot's own clock (relative to the best seen) is not
    /// fresh, ns.
    pub max_state_age_ns: u64,
    /// Period, s.
    pub period: f64,
}

impl Default for SupervisorParams {
    // The A1 joint limits as the URDF writes them (not the nearby multiples of pi).
    #[allow(clippy::approx_constant)]
    fn default() -> Self {
        Self {
            joint_limits: [
                (-0.802851, 0.802851),
                (-1.047198, 4.188790),
                (-2.696534, -0.916298),
            ],
            position_band: 0.087,
            velocity_limit: 20.0,
            power_limit: 300.0,
            power_ticks: 6,
            state_timeout_ns: 20_000_000,
            frozen_timeout_ns: 50_000_000,
            start_states: 10,
            start_spread: 0.05,
            pd_torque_limit: 5.0,
            following_error: 0.5,
            following_ns: 250_000_000,
            temperature_warn: 60.0,
            temperature_derate: 65.0,
            temperature_fault: 80.0,
            ramp_max_velocity: 0.5,
            ramp_min_ticks: 500,
            ramp_kp: [40.0; JOINTS],
            ramp_kd: [1.5; JOINTS],
            damping_kd: [2.0; JOINTS],
            stop_damping_ticks: 500,
            stop_command_ticks: 20,
            estop_buttons: 0,
            plausible_velocity: 30.0,
            plausible_torque: 50.0,
            plausible_velocity_mismatch: 5.0,
            plausible_position_margin: 0.02,
            plausible_temperature_step: 5.0,
            implausible_fault_ns: 20_000_000,
            max_state_age_ns: 20_000_000,
            period: 1e-3,
        }
    }
}

/// A valid state as the supervisor sees it.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct Measured {
    pub q: [f64; JOINTS],
    pub dq: [f64; JOINTS],
    pub tau_est: [f64; JOINTS],
    /// Motor winding temperature, deg C.
    pub temperature: [f64; JOINTS],
    /// Wireless-remote buttons (bit mask).
    pub buttons: u16,
}

/// What the operator asked for this tick.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Default)]
pub enum OperatorRequest {
    #[default]
    None,
    Rearm,
    Estop,
}

/// Inputs of one tick.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct TickInput {
    /// The tick's time (the loop's clock), ns.
    pub now_ns: u64,
    /// A new valid state arrived this tick (the robot's tick advanced).
    pub fresh: Option<Measured>,
    /// A valid datagram from the robot arrived this tick, fresh or not.
    pub arrived: bool,
    pub operator: OperatorRequest,
    /// SIGTERM / SIGINT / end of a bounded run.
    pub stop: bool,
    /// A state arrived this tick, new by the robot's tick but older than the state age
    /// allows (not fresh).
    pub late: bool,
    /// How long every fresh state has been implausible, ns (0: the last one was plausible),
    /// and the fault that latches if it lasts (with its joint).
    pub implausible_for_ns: u64,
    pub implausible_fault: Option<(FaultReason, usize)>,
}

/// What to send this tick.
#[derive(Debug, Clone, Copy, PartialEq)]
pub enum Action {
    /// Servo mode, no gains, zero torque (nothing known about the leg yet).
    ZeroTorque,
    /// Velocity damping with these gains, no feed-forward torque.
    Damping { kd: [f64; JOINTS] },
    /// PD toward a ramp set-point.
    Ramp {
        q: [f64; JOINTS],
        dq: [f64; JOINTS],
        kp: [f64; JOINTS],
        kd: [f64; JOINTS],
    },
    /// Run the controller. `start` is true on the first Run tick (reset the controller, the
    /// reference model and the trajectory clock); `t` is the trajectory time, s.
    Control { start: bool, t: f64 },
    /// Motor stop mode.
    Stop,
    /// Stop commands sent: end the loop.
    Exit,
}

/// A state change worth an event.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub struct Transition {
    pub from: SupervisorState,
    pub to: SupervisorState,
    pub reason: FaultReason,
    /// Joint that tripped (for position, velocity, non-finite), if any.
    pub joint: Option<usize>,
}

/// Outcome of a re-arm request.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum RearmRefusal {
    NotInFault,
    NoFreshState,
    /// The condition persists (e.g. outside the band, moving too fast).
    StillUnsafe(FaultReason),
}

/// The states seen while waiting for a trustworthy start: consecutive, finite, inside the
/// joint limits, and within `start_spread` of each other.
#[derive(Debug, Clone, Copy, PartialEq, Default)]
struct StartWindow {
    count: u32,
    min: [f64; JOINTS],
    max: [f64; JOINTS],
}

impl StartWindow {
    /// Takes one fresh state; true once `start_states` of them agree.
    fn admit(&mut self, m: &Measured, p: &SupervisorParams) -> bool {
        let valid = (0..JOINTS).all(|j| {
            let (lo, hi) = p.joint_limits[j];
            m.q[j].is_finite() && m.dq[j].is_finite() && m.q[j] >= lo && m.q[j] <= hi
        });
        if !valid {
            self.count = 0;
            return false;
        }
        let spread_ok = self.count > 0
            && (0..JOINTS)
                .all(|j| m.q[j].max(self.max[j]) - m.q[j].min(self.min[j]) <= p.start_spread);
        if spread_ok {
            for j in 0..JOINTS {
                self.min[j] = self.min[j].min(m.q[j]);
                self.max[j] = self.max[j].max(m.q[j]);
            }
            self.count += 1;
        } else {
            // A glitch or a jump: the window starts again at this state.
            self.count = 1;
            self.min = m.q;
            self.max = m.q;
        }
        self.count >= p.start_states.max(1)
    }
}

#[derive(Debug, Clone, Copy, PartialEq)]
struct RampPlan {
    from: [f64; JOINTS],
    to: [f64; JOINTS],
    ticks: u32,
}

impl RampPlan {
    fn new(from: [f64; JOINTS], to: [f64; JOINTS], p: &SupervisorParams) -> Self {
        // Quintic smoothstep: peak speed 15/8 * distance / duration.
        let mut dist: f64 = 0.0;
        for j in 0..JOINTS {
            dist = dist.max((to[j] - from[j]).abs());
        }
        let duration = 1.875 * dist / p.ramp_max_velocity.max(1e-6);
        let ticks = ((duration / p.period).ceil() as u32)
            .max(p.ramp_min_ticks)
            .max(1);
        Self { from, to, ticks }
    }

    /// Set-point and its velocity `k` ticks into the ramp.
    fn at(&self, k: u32, period: f64) -> ([f64; JOINTS], [f64; JOINTS]) {
        let tau = (f64::from(k) / f64::from(self.ticks)).clamp(0.0, 1.0);
        let s = tau * tau * tau * (10.0 - 15.0 * tau + 6.0 * tau * tau);
        let ds = 30.0 * tau * tau * (1.0 - tau) * (1.0 - tau) / (f64::from(self.ticks) * period);
        let mut q = [0.0; JOINTS];
        let mut dq = [0.0; JOINTS];
        for j in 0..JOINTS {
            let d = self.to[j] - self.from[j];
            q[j] = self.from[j] + d * s;
            dq[j] = d * ds;
        }
        (q, dq)
    }
}

/// The supervisor.
#[derive(Debug, Clone)]
pub struct Supervisor {
    params: SupervisorParams,
    /// Where the trajectory starts (the ramp's target).
    start: [f64; JOINTS],
    state: SupervisorState,
    fault: FaultReason,
    fault_joint: Option<usize>,
    ticks_in_state: u32,
    /// When the last fresh state and the last datagram of any kind arrived, ns.
    last_fresh_ns: Option<u64>,
    last_arrival_ns: Option<u64>,
    /// When the last late state arrived, ns.
    last_late_ns: Option<u64>,
    /// The states are implausible now.
    implausible: bool,
    /// A valid start was seen: damping (not zero torque) from then on.
    ever_connected: bool,
    start_window: StartWindow,
    /// Since when the following error has been over its limit, ns.
    following_since_ns: Option<u64>,
    last: Option<Measured>,
    ramp: RampPlan,
    /// Joints that have been inside the band since the ramp began (a joint that starts
    /// outside is checked once the ramp has brought it in).
    band_armed: [bool; JOINTS],
    power_over: u32,
    run_ticks: u64,
    last_rearm_refusal: Option<RearmRefusal>,
}

impl Supervisor {
    pub fn new(params: SupervisorParams, trajectory_start: [f64; JOINTS]) -> Self {
        Self {
            params,
            start: trajectory_start,
            state: SupervisorState::Connecting,
            fault: FaultReason::None,
            fault_joint: None,
            ticks_in_state: 0,
            last_fresh_ns: None,
            last_arrival_ns: None,
            last_late_ns: None,
            implausible: false,
            ever_connected: false,
            start_window: StartWindow::default(),
            following_since_ns: None,
            last: None,
            ramp: RampPlan {
                from: trajectory_start,
                to: trajectory_start,
                ticks: 1,
            },
            band_armed: [false; JOINTS],
            power_over: 0,
            run_ticks: 0,
            last_rearm_refusal: None,
        }
    }

    pub fn state(&self) -> SupervisorState {
        self.state
    }

    pub fn fault(&self) -> FaultReason {
        self.fault
    }

    pub fn fault_joint(&self) -> Option<usize> {
        self.fault_joint
    }

    pub fn params(&self) -> &SupervisorParams {
        &self.params
    }

    /// Whether a valid state has ever arrived.
    pub fn connected(&self) -> bool {
        self.ever_connected
    }

    pub fn last_rearm_refusal(&self) -> Option<RearmRefusal> {
        self.last_rearm_refusal
    }

    /// New limits and sequencing (from a reloaded config); takes effect at once. A new
    /// trajectory start applies at the next ramp.
    pub fn set_params(&mut self, params: SupervisorParams, trajectory_start: [f64; JOINTS]) {
        self.params = params;
        self.start = trajectory_start;
    }

    /// Where the next ramp goes (a streamed path's newest point).
    pub fn set_start(&mut self, trajectory_start: [f64; JOINTS]) {
        self.start = trajectory_start;
    }

    /// Where the next ramp goes.
    pub fn start(&self) -> [f64; JOINTS] {
        self.start
    }

    /// The latest valid state.
    pub fn last_measured(&self) -> Option<&Measured> {
        self.last.as_ref()
    }

    /// Tells the supervisor the controller could not produce a finite torque: latches a
    /// fault from Run.
    pub fn controller_failed(&mut self, reason: FaultReason) -> Option<Transition> {
        if self.state == SupervisorState::Run {
            Some(self.trip(reason, None))
        } else {
            None
        }
    }

    fn enter(&mut self, to: SupervisorState) -> Transition {
        let from = self.state;
        self.state = to;
        self.ticks_in_state = 0;
        Transition {
            from,
            to,
            reason: self.fault,
            joint: self.fault_joint,
        }
    }

    fn trip(&mut self, reason: FaultReason, joint: Option<usize>) -> Transition {
        self.fault = reason;
        self.fault_joint = joint;
        self.enter(SupervisorState::Fault)
    }

    fn begin_ramp(&mut self, from: [f64; JOINTS]) -> Transition {
        self.ramp = RampPlan::new(from, self.start, &self.params);
        for j in 0..JOINTS {
            self.band_armed[j] = self.inside_band(j, from[j]);
        }
        self.power_over = 0;
        self.fault = FaultReason::None;
        self.fault_joint = None;
        self.enter(SupervisorState::Ramp)
    }

    fn inside_band(&self, j: usize, q: f64) -> bool {
        let (lo, hi) = self.params.joint_limits[j];
        q >= lo + self.params.position_band && q <= hi - self.params.position_band
    }

    /// Checks a measured state; returns the reason and joint of the first violation.
    fn check(&mut self, m: &Measured, band_all: bool) -> Option<(FaultReason, Option<usize>)> {
        for j in 0..JOINTS {
            if !(m.q[j].is_finite() && m.dq[j].is_finite() && m.tau_est[j].is_finite()) {
                return Some((FaultReason::NonFinite, Some(j)));
            }
        }
        if self.params.estop_buttons != 0
            && m.buttons & self.params.estop_buttons == self.params.estop_buttons
        {
            return Some((FaultReason::RemoteEstop, None));
        }
        for j in 0..JOINTS {
            let inside = self.inside_band(j, m.q[j]);
            if inside {
                self.band_armed[j] = true;
            } else if band_all || self.band_armed[j] {
                return Some((FaultReason::PositionBand, Some(j)));
            }
        }
        for j in 0..JOINTS {
            if m.dq[j].abs() > self.params.velocity_limit {
                return Some((FaultReason::Velocity, Some(j)));
            }
        }
        for j in 0..JOINTS {
            if m.temperature[j] >= self.params.temperature_fault {
                return Some((FaultReason::Overheat, Some(j)));
            }
        }
        let power: f64 = (0..JOINTS).map(|j| (m.tau_est[j] * m.dq[j]).abs()).sum();
        if power > self.params.power_limit {
            self.power_over += 1;
            if self.power_over >= self.params.power_ticks {
                return Some((FaultReason::Power, None));
            }
        } else {
            self.power_over = 0;
        }
        None
    }

    /// What a leg that is not to move gets: damping once a valid state has been seen, zero
    /// torque before.
    pub fn damping_or_zero(&self) -> Action {
        // Never a gain before a valid state.
        if self.ever_connected {
            Action::Damping {
                kd: self.params.damping_kd,
            }
        } else {
            Action::ZeroTorque
        }
    }

    /// One tick. Returns the action and, if the state changed, the transition.
    pub fn step(&mut self, input: &TickInput) -> (Action, Option<Transition>) {
        self.observe(input);
        let requested = self.stop_or_estop(input);
        let (action, transition) = match self.state {
            SupervisorState::Connecting => self.step_connecting(input),
            SupervisorState::Ramp | SupervisorState::Run => self.step_driven(input),
            SupervisorState::Fault => self.step_fault(input),
            SupervisorState::Stopping => self.step_stopping(),
            SupervisorState::Stopped => self.step_stopped(),
        };
        (action, transition.or(requested))
    }

    /// Takes in what the tick saw: the arrivals, a late state, a fresh one.
    fn observe(&mut self, input: &TickInput) {
        self.ticks_in_state = self.ticks_in_state.saturating_add(1);
        if input.arrived || input.fresh.is_some() {
            self.last_arrival_ns = Some(input.now_ns);
        }
        if input.late {
            self.last_late_ns = Some(input.now_ns);
        }
        self.implausible = input.implausible_for_ns > 0 || input.implausible_fault.is_some();
        if let Some(m) = input.fresh {
            self.last = Some(m);
            self.last_fresh_ns = Some(input.now_ns);
            if !self.ever_connected && self.start_window.admit(&m, &self.params) {
                self.ever_connected = true;
            }
        }
    }

    /// A stop request, then an operator's e-stop, move every state but the ending ones (an
    /// e-stop is not latched twice).
    fn stop_or_estop(&mut self, input: &TickInput) -> Option<Transition> {
        let ending = matches!(
            self.state,
            SupervisorState::Stopping | SupervisorState::Stopped
        );
        let mut transition = None;
        if input.stop && !ending {
            transition = Some(self.enter(SupervisorState::Stopping));
        }
        let estopped =
            self.state == SupervisorState::Fault && self.fault == FaultReason::OperatorEstop;
        if input.operator == OperatorRequest::Estop && !ending && !estopped {
            transition = Some(self.trip(FaultReason::OperatorEstop, None));
        }
        transition
    }

    fn step_connecting(&mut self, input: &TickInput) -> (Action, Option<Transition>) {
        match input.fresh {
            Some(m) if self.ever_connected => {
                let t = self.begin_ramp(m.q);
                (self.ramp_action(), Some(t))
            }
            _ => (Action::ZeroTorque, None),
        }
    }

    /// Ramp and Run: a lost, lasting implausible or out-of-bounds state trips; the ramp ends
    /// in Run; Run controls.
    fn step_driven(&mut self, input: &TickInput) -> (Action, Option<Transition>) {
        if let Some(trip) = self.driven_trip(input) {
            return (self.damping_or_zero(), Some(trip));
        }
        let mut transition = None;
        if self.state == SupervisorState::Ramp {
            if self.ticks_in_state <= self.ramp.ticks {
                return (self.ramp_action(), None);
            }
            transition = Some(self.enter(SupervisorState::Run));
            self.run_ticks = 0;
        }
        let start = self.run_ticks == 0;
        let t = self.run_ticks as f64 * self.params.period;
        self.run_ticks += 1;
        (Action::Control { start, t }, transition)
    }

    fn driven_trip(&mut self, input: &TickInput) -> Option<Transition> {
        if let Some(reason) = self.timed_out(input.now_ns) {
            return Some(self.trip(reason, None));
        }
        if input.implausible_for_ns > self.params.implausible_fault_ns
            && let Some((reason, joint)) = input.implausible_fault
        {
            return Some(self.trip(reason, Some(joint)));
        }
        let m = input.fresh?;
        let band_all = self.state == SupervisorState::Run;
        let (reason, joint) = self.check(&m, band_all)?;
        Some(self.trip(reason, joint))
    }

    /// Fault damps until a re-arm that passes its checks ramps back.
    fn step_fault(&mut self, input: &TickInput) -> (Action, Option<Transition>) {
        if input.operator == OperatorRequest::Rearm {
            match self.rearm_check(input.now_ns) {
                Ok(q) => {
                    self.last_rearm_refusal = None;
                    let t = self.begin_ramp(q);
                    return (self.ramp_action(), Some(t));
                }
                Err(refusal) => self.last_rearm_refusal = Some(refusal),
            }
        }
        (self.damping_or_zero(), None)
    }

    fn step_stopping(&mut self) -> (Action, Option<Transition>) {
        if self.ticks_in_state >= self.params.stop_damping_ticks {
            let t = self.enter(SupervisorState::Stopped);
            return (Action::Stop, Some(t));
        }
        (self.damping_or_zero(), None)
    }

    fn step_stopped(&self) -> (Action, Option<Transition>) {
        if self.ticks_in_state >= self.params.stop_command_ticks {
            (Action::Exit, None)
        } else {
            (Action::Stop, None)
        }
    }

    fn ramp_action(&self) -> Action {
        let (q, dq) = self.ramp.at(self.ticks_in_state, self.params.period);
        Action::Ramp {
            q,
            dq,
            kp: self.params.ramp_kp,
            kd: self.params.ramp_kd,
        }
    }

    /// Silence (no datagram for the state timeout) or a frozen stream (datagrams, none
    /// fresh, for the frozen timeout), in wall time.
    fn timed_out(&self, now_ns: u64) -> Option<FaultReason> {
        let since = |t: Option<u64>| t.map_or(0, |t| now_ns.saturating_sub(t));
        if since(self.last_arrival_ns) > self.params.state_timeout_ns {
            Some(FaultReason::StateTimeout)
        } else if since(self.last_fresh_ns) > self.params.frozen_timeout_ns {
            // States that came, new but late, are a lag, not a frozen robot.
            let lagging = self.last_late_ns > self.last_fresh_ns;
            Some(if lagging {
                FaultReason::StateLate
            } else {
                FaultReason::FrozenState
            })
        } else {
            None
        }
    }

    /// The share of the torque limit hot motors leave: 1 below `temperature_derate`, falling
    /// linearly to 0 at `temperature_fault` (the hottest joint decides).
    pub fn torque_derating(&self) -> f64 {
        let Some(m) = self.last else {
            return 1.0;
        };
        let hottest = m.temperature.iter().copied().fold(f64::MIN, f64::max);
        let (start, end) = (
            self.params.temperature_derate,
            self.params.temperature_fault,
        );
        if hottest <= start || !hottest.is_finite() {
            return 1.0;
        }
        ((end - hottest) / (end - start).max(1e-9)).clamp(0.0, 1.0)
    }

    /// Reports the largest |q - q_d| of a Run tick at `now_ns`: over the limit for longer
    /// than `following_ns` latches a fault.
    pub fn following(&mut self, error: f64, now_ns: u64) -> Option<Transition> {
        if self.state != SupervisorState::Run
            || error.is_nan()
            || error <= self.params.following_error
        {
            self.following_since_ns = None;
            return None;
        }
        let since = *self.following_since_ns.get_or_insert(now_ns);
        if now_ns.saturating_sub(since) > self.params.following_ns {
            self.following_since_ns = None;
            return Some(self.trip(FaultReason::FollowingError, None));
        }
        None
    }

    /// The desired path moved (a reload): from Ramp or Run, ramp again from the measured pose
    /// to the new trajectory's start; the controller restarts when Run begins.
    pub fn reramp(&mut self) -> Option<Transition> {
        if !matches!(self.state, SupervisorState::Ramp | SupervisorState::Run) {
            return None;
        }
        let q = self.last?.q;
        Some(self.begin_ramp(q))
    }

    /// Another leg faulted and the fault scope is the robot: latches [`FaultReason::OtherLeg`]
    /// unless this leg is already faulted or stopping.
    pub fn trip_for_other_leg(&mut self) -> Option<Transition> {
        match self.state {
            SupervisorState::Connecting | SupervisorState::Ramp | SupervisorState::Run => {
                Some(self.trip(FaultReason::OtherLeg, None))
            }
            _ => None,
        }
    }

    /// Why a re-arm at `now_ns` would be refused, if it would (a leg in Fault only).
    pub fn rearm_refusal(&self, now_ns: u64) -> Option<RearmRefusal> {
        match self.state {
            SupervisorState::Fault => self.rearm_check(now_ns).err(),
            _ => None,
        }
    }

    /// Records a re-arm refused for the robot's sake (another leg could not re-arm).
    pub fn refuse_rearm(&mut self, refusal: RearmRefusal) {
        self.last_rearm_refusal = Some(refusal);
    }

    fn rearm_check(&self, now_ns: u64) -> Result<[f64; JOINTS], RearmRefusal> {
        if self.timed_out(now_ns).is_some() || self.implausible {
            return Err(RearmRefusal::NoFreshState);
        }
        let Some(m) = self.last else {
            return Err(RearmRefusal::NoFreshState);
        };
        for j in 0..JOINTS {
            if !(m.q[j].is_finite() && m.dq[j].is_finite() && m.tau_est[j].is_finite()) {
                return Err(RearmRefusal::StillUnsafe(FaultReason::NonFinite));
            }
            if m.dq[j].abs() > self.params.velocity_limit {
                return Err(RearmRefusal::StillUnsafe(FaultReason::Velocity));
            }
        }
        if self.params.estop_buttons != 0
            && m.buttons & self.params.estop_buttons == self.params.estop_buttons
        {
            return Err(RearmRefusal::StillUnsafe(FaultReason::RemoteEstop));
        }
        Ok(m.q)
    }

    /// A re-arm request when not in Fault is refused; this reports it without stepping.
    pub fn refuse_if_not_fault(&mut self) -> bool {
        if self.state != SupervisorState::Fault {
            self.last_rearm_refusal = Some(RearmRefusal::NotInFault);
            true
        } else {
            false
        }
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    const START: [f64; 3] = [-0.1, 0.64, -1.6];
    const POSE: [f64; 3] = [0.0, 0.8, -1.5];

    fn measured(q: [f64; 3]) -> Measured {
        Measured {
            q,
            dq: [0.0; 3],
            tau_est: [0.0; 3],
            temperature: [30.0; 3],
            buttons: 0,
        }
    }

    const MS: u64 = 1_000_000;

    thread_local! {
        /// The test's clock: every input is one millisecond after the previous one.
        static NOW: std::cell::Cell<u64> = const { std::cell::Cell::new(0) };
    }

    fn input(fresh: Option<Measured>, operator: OperatorRequest, stop: bool) -> TickInput {
        let now_ns = NOW.with(|n| {
            n.set(n.get() + MS);
            n.get()
        });
        TickInput {
            now_ns,
            fresh,
            arrived: fresh.is_some(),
            operator,
            stop,
            late: false,
            implausible_for_ns: 0,
            implausible_fault: None,
        }
    }

    fn tick(s: &mut Supervisor, fresh: Option<Measured>) -> (Action, Option<Transition>) {
        s.step(&input(fresh, OperatorRequest::None, false))
    }

    fn request(s: &mut Supervisor, m: Measured, operator: OperatorRequest) -> Action {
        s.step(&input(Some(m), operator, false)).0
    }

    fn params() -> SupervisorParams {
        SupervisorParams {
            ramp_min_ticks: 10,
            ramp_max_velocity: 1.0,
            start_states: 1,
            ..SupervisorParams::default()
        }
    }

    fn timeout_ticks(p: &SupervisorParams) -> u32 {
        (p.state_timeout_ns / MS) as u32
    }

    /// Drives a fresh supervisor to Run at the trajectory start.
    fn running() -> Supervisor {
        let mut s = Supervisor::new(params(), START);
        for _ in 0..10_000 {
            tick(&mut s, Some(measured(START)));
            if s.state() == SupervisorState::Run {
                return s;
            }
        }
        panic!("never reached Run");
    }

    #[test]
    fn connecting_sends_only_zero_torque_until_a_valid_state() {
        let mut s = Supervisor::new(params(), START);
        for _ in 0..100 {
            assert_eq!(tick(&mut s, None).0, Action::ZeroTorque);
        }
        // A non-finite first state is not valid: still zero torque, still connecting.
        let (a, _) = tick(&mut s, Some(measured([f64::NAN, 0.0, 0.0])));
        assert_eq!(a, Action::ZeroTorque);
        assert_eq!(s.state(), SupervisorState::Connecting);
        assert!(!s.connected());
        // No timeout while connecting.
        assert_eq!(s.state(), SupervisorState::Connecting);
        let (a, t) = tick(&mut s, Some(measured(POSE)));
        assert!(matches!(a, Action::Ramp { .. }));
        assert_eq!(t.map(|t| t.to), Some(SupervisorState::Ramp));
    }

    #[test]
    fn operator_estop_before_connection_keeps_zero_torque() {
        let mut s = Supervisor::new(params(), START);
        let (a, t) = s.step(&input(None, OperatorRequest::Estop, false));
        assert_eq!(s.state(), SupervisorState::Fault);
        assert_eq!(t.map(|t| t.reason), Some(FaultReason::OperatorEstop));
        assert_eq!(a, Action::ZeroTorque);
    }

    #[test]
    fn ramp_is_smooth_velocity_bounded_and_ends_at_the_trajectory_start() {
        let p = params();
        let mut s = Supervisor::new(p, START);
        let mut prev: Option<[f64; 3]> = None;
        let mut first = true;
        let mut last_q = POSE;
        loop {
            let (a, _) = tick(&mut s, Some(measured(POSE)));
            match a {
                Action::Ramp { q, dq, .. } => {
                    if first {
                        // Starts at the measured pose.
                        for j in 0..3 {
                            assert!((q[j] - POSE[j]).abs() < 1e-3, "{q:?}");
                        }
                        first = false;
                    }
                    for j in 0..3 {
                        assert!(dq[j].abs() <= p.ramp_max_velocity * 1.0001, "{dq:?}");
                        if let Some(pq) = prev {
                            assert!((q[j] - pq[j]).abs() <= p.ramp_max_velocity * p.period * 1.01);
                        }
                    }
                    prev = Some(q);
                    last_q = q;
                }
                Action::Control { start, t } => {
                    assert!(start);
                    assert_eq!(t, 0.0);
                    break;
                }
                other => panic!("unexpected {other:?}"),
            }
        }
        for j in 0..3 {
            assert!((last_q[j] - START[j]).abs() < 1e-9);
        }
        assert_eq!(s.state(), SupervisorState::Run);
        assert!(matches!(
            tick(&mut s, Some(measured(START))).0,
            Action::Control { start: false, .. }
        ));
    }

    #[test]
    fn state_timeout_latches_damping_after_the_configured_ticks() {
        let mut s = running();
        let timeout = timeout_ticks(s.params());
        for _ in 0..timeout {
            assert!(matches!(tick(&mut s, None).0, Action::Control { .. }));
        }
        let (a, t) = tick(&mut s, None);
        assert!(matches!(a, Action::Damping { .. }));
        assert_eq!(t.map(|t| t.reason), Some(FaultReason::StateTimeout));
        // Latched: a state arriving again does not resume control.
        for _ in 0..50 {
            assert!(matches!(
                tick(&mut s, Some(measured(START))).0,
                Action::Damping { .. }
            ));
        }
        assert_eq!(s.fault(), FaultReason::StateTimeout);
    }

    #[test]
    fn each_trip_reason_is_detected_in_run() {
        let cases: [(Measured, FaultReason); 5] = [
            (measured([-0.1, 0.64, -0.95]), FaultReason::PositionBand),
            (
                Measured {
                    dq: [0.0, 25.0, 0.0],
                    ..measured(START)
                },
                FaultReason::Velocity,
            ),
            (
                Measured {
                    dq: [0.0, 0.0, f64::INFINITY],
                    ..measured(START)
                },
                FaultReason::NonFinite,
            ),
            (
                Measured {
                    dq: [10.0, 10.0, 10.0],
                    tau_est: [20.0, 20.0, 20.0],
                    ..measured(START)
                },
                FaultReason::Power,
            ),
            (
                Measured {
                    buttons: 0b11,
                    ..measured(START)
                },
                FaultReason::RemoteEstop,
            ),
        ];
        for (m, reason) in cases {
            let mut s = running();
            let mut p = *s.params();
            p.estop_buttons = 0b11;
            s.set_params(p, START);
            let mut tripped = None;
            for _ in 0..p.power_ticks + 1 {
                let (a, t) = tick(&mut s, Some(m));
                if let Some(t) = t {
                    tripped = Some(t);
                    assert!(matches!(a, Action::Damping { .. }));
                    break;
                }
            }
            assert_eq!(tripped.map(|t| t.reason), Some(reason), "{m:?}");
            assert_eq!(s.state(), SupervisorState::Fault);
        }
    }

    #[test]
    fn power_needs_consecutive_ticks_over_the_limit() {
        let mut s = running();
        let hot = Measured {
            dq: [10.0, 10.0, 10.0],
            tau_est: [20.0, 20.0, 20.0],
            ..measured(START)
        };
        let n = s.params().power_ticks;
        for _ in 0..n - 1 {
            tick(&mut s, Some(hot));
        }
        tick(&mut s, Some(measured(START)));
        for _ in 0..n - 1 {
            tick(&mut s, Some(hot));
        }
        assert_eq!(s.state(), SupervisorState::Run);
    }

    #[test]
    fn rearm_ramps_again_only_with_a_fresh_safe_state() {
        let mut s = running();
        let timeout = timeout_ticks(s.params());
        for _ in 0..=timeout {
            tick(&mut s, None);
        }
        assert_eq!(s.state(), SupervisorState::Fault);
        // Still blind: refused.
        let a = s.step(&input(None, OperatorRequest::Rearm, false)).0;
        assert!(matches!(a, Action::Damping { .. }));
        assert_eq!(s.last_rearm_refusal(), Some(RearmRefusal::NoFreshState));
        // Moving too fast: refused.
        let fast = Measured {
            dq: [0.0, 30.0, 0.0],
            ..measured(POSE)
        };
        request(&mut s, fast, OperatorRequest::Rearm);
        assert_eq!(
            s.last_rearm_refusal(),
            Some(RearmRefusal::StillUnsafe(FaultReason::Velocity))
        );
        assert_eq!(s.state(), SupervisorState::Fault);
        // Safe: ramps from where the leg is.
        let a = request(&mut s, measured(POSE), OperatorRequest::Rearm);
        match a {
            Action::Ramp { q, .. } => assert!((q[1] - POSE[1]).abs() < 1e-3),
            other => panic!("expected a ramp, got {other:?}"),
        }
        assert_eq!(s.state(), SupervisorState::Ramp);
        assert_eq!(s.fault(), FaultReason::None);
    }

    #[test]
    fn a_joint_starting_outside_the_band_is_ramped_in_not_tripped() {
        let mut s = Supervisor::new(params(), START);
        // Calf folded into the band, inside its range (upper limit -0.916, band 0.087).
        let outside = [0.0, 0.8, -0.95];
        tick(&mut s, Some(measured(outside)));
        for _ in 0..5 {
            tick(&mut s, Some(measured(outside)));
        }
        assert_eq!(s.state(), SupervisorState::Ramp);
        // Once inside, leaving the band again trips.
        tick(&mut s, Some(measured([0.0, 0.8, -1.2])));
        let (_, t) = tick(&mut s, Some(measured(outside)));
        assert_eq!(t.map(|t| t.reason), Some(FaultReason::PositionBand));
        assert_eq!(t.and_then(|t| t.joint), Some(2));
    }

    #[test]
    fn stop_damps_for_the_configured_time_then_sends_stop_then_exits() {
        let mut s = running();
        let p = *s.params();
        let (a, t) = s.step(&input(Some(measured(START)), OperatorRequest::None, true));
        assert_eq!(t.map(|t| t.to), Some(SupervisorState::Stopping));
        assert!(matches!(a, Action::Damping { .. }));
        let mut damping = 1;
        let mut stops = 0;
        loop {
            match tick(&mut s, None).0 {
                Action::Damping { .. } => damping += 1,
                Action::Stop => stops += 1,
                Action::Exit => break,
                other => panic!("unexpected {other:?}"),
            }
            assert!(damping + stops < 100_000);
        }
        assert_eq!(damping, p.stop_damping_ticks);
        assert_eq!(stops, p.stop_command_ticks);
        // A stop during a fault also damps and then stops (no timeout trips while stopping).
        assert_eq!(s.state(), SupervisorState::Stopped);
    }

    #[test]
    fn stop_before_connection_never_sends_a_gain() {
        let mut s = Supervisor::new(params(), START);
        let (a, _) = s.step(&input(None, OperatorRequest::None, true));
        assert_eq!(a, Action::ZeroTorque);
        loop {
            match tick(&mut s, None).0 {
                Action::ZeroTorque | Action::Stop => {}
                Action::Exit => break,
                other => panic!("unexpected {other:?}"),
            }
        }
    }

    #[test]
    fn the_start_waits_for_agreeing_states_inside_the_joint_limits() {
        let p = SupervisorParams {
            start_states: 5,
            ..params()
        };
        let mut s = Supervisor::new(p, START);
        // A glitched calf (outside its range) restarts the window every time.
        for _ in 0..20 {
            assert_eq!(
                tick(&mut s, Some(measured([0.0, 0.8, -0.3]))).0,
                Action::ZeroTorque
            );
        }
        assert!(!s.connected());
        // Jumping states never agree.
        for k in 0..20 {
            let q = [0.0, 0.8 + 0.1 * (k % 2) as f64, -1.5];
            assert_eq!(tick(&mut s, Some(measured(q))).0, Action::ZeroTorque);
        }
        // Five in a row within the spread: the ramp starts from the last one.
        for _ in 0..4 {
            assert_eq!(tick(&mut s, Some(measured(POSE))).0, Action::ZeroTorque);
        }
        assert_eq!(s.state(), SupervisorState::Connecting);
        let (a, t) = tick(&mut s, Some(measured(POSE)));
        assert!(matches!(a, Action::Ramp { .. }), "{a:?}");
        assert_eq!(t.map(|t| t.to), Some(SupervisorState::Ramp));
    }

    #[test]
    fn an_operator_estop_before_the_start_still_damps_once_the_leg_is_seen() {
        let mut s = Supervisor::new(params(), START);
        s.step(&input(None, OperatorRequest::Estop, false));
        assert_eq!(s.state(), SupervisorState::Fault);
        assert_eq!(tick(&mut s, None).0, Action::ZeroTorque);
        // A valid state arrives while in Fault: from now on faults and stops damp.
        assert!(matches!(
            tick(&mut s, Some(measured(POSE))).0,
            Action::Damping { .. }
        ));
        let (a, _) = s.step(&input(Some(measured(POSE)), OperatorRequest::None, true));
        assert!(matches!(a, Action::Damping { .. }), "{a:?}");
    }

    #[test]
    fn timeouts_are_wall_time_and_a_frozen_stream_is_its_own_fault() {
        // Skipped deadlines: 5 ms between ticks. The 20 ms timeout trips on the fifth silent
        // tick, not the twenty-first.
        let mut s = running();
        let mut silent = 0;
        while s.state() == SupervisorState::Run {
            NOW.with(|n| n.set(n.get() + 4 * MS));
            tick(&mut s, None);
            silent += 1;
            assert!(silent < 10);
        }
        assert_eq!(silent, 5);
        assert_eq!(s.fault(), FaultReason::StateTimeout);

        // Datagrams arrive every tick but none is fresh: a frozen state, after 50 ms.
        let mut s = running();
        let mut frozen = 0;
        while s.state() == SupervisorState::Run {
            let mut i = input(None, OperatorRequest::None, false);
            i.arrived = true;
            s.step(&i);
            frozen += 1;
            assert!(frozen < 1000);
        }
        assert_eq!(s.fault(), FaultReason::FrozenState);
        assert_eq!(frozen, (s.params().frozen_timeout_ns / MS) as u32 + 1);
    }

    #[test]
    fn a_following_error_trips_only_when_it_lasts() {
        let mut s = running();
        let p = *s.params();
        let limit_ticks = p.following_ns / MS;
        // Short excursions over the limit do not trip.
        for _ in 0..3 {
            for _ in 0..limit_ticks / 2 {
                tick(&mut s, Some(measured(START)));
                assert_eq!(
                    s.following(p.following_error * 2.0, NOW.with(|n| n.get())),
                    None
                );
            }
            tick(&mut s, Some(measured(START)));
            assert_eq!(s.following(0.0, NOW.with(|n| n.get())), None);
        }
        // A lasting one does.
        let mut tripped = None;
        for _ in 0..2 * limit_ticks {
            tick(&mut s, Some(measured(START)));
            if let Some(t) = s.following(p.following_error * 2.0, NOW.with(|n| n.get())) {
                tripped = Some(t);
                break;
            }
        }
        assert_eq!(tripped.map(|t| t.reason), Some(FaultReason::FollowingError));
        assert_eq!(s.state(), SupervisorState::Fault);
    }

    #[test]
    fn a_reramp_from_run_starts_at_the_measured_pose() {
        let mut s = running();
        tick(&mut s, Some(measured(POSE)));
        let t = s.reramp();
        assert_eq!(
            t.map(|t| (t.from, t.to)),
            Some((SupervisorState::Run, SupervisorState::Ramp))
        );
        match tick(&mut s, Some(measured(POSE))).0 {
            Action::Ramp { q, .. } => assert!((q[1] - POSE[1]).abs() < 1e-3, "{q:?}"),
            other => panic!("expected a ramp, got {other:?}"),
        }
        // Outside Ramp and Run there is nothing to re-ramp.
        s.step(&input(None, OperatorRequest::Estop, false));
        assert_eq!(s.reramp(), None);
    }

    #[test]
    fn hot_motors_derate_the_torque_then_trip() {
        let mut s = running();
        let p = *s.params();
        let at = |t: f64| Measured {
            temperature: [30.0, t, 30.0],
            ..measured(START)
        };
        tick(&mut s, Some(at(p.temperature_derate - 1.0)));
        assert_eq!(s.torque_derating(), 1.0);
        let mid = 0.5 * (p.temperature_derate + p.temperature_fault);
        tick(&mut s, Some(at(mid)));
        assert!((s.torque_derating() - 0.5).abs() < 1e-12);
        assert_eq!(s.state(), SupervisorState::Run);
        let (a, t) = tick(&mut s, Some(at(p.temperature_fault)));
        assert!(matches!(a, Action::Damping { .. }));
        assert_eq!(
            t.map(|t| (t.reason, t.joint)),
            Some((FaultReason::Overheat, Some(1)))
        );
    }
}
