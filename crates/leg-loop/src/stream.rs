//! Streamed setpoints: a planner, an MPC or a policy sends joint targets for any of the
//! driven legs (over ROS 2 or the local datagram socket); the loop turns them into the smooth
//! desired path the controllers need.
//!
//! ```text
//! producer thread   decode, check (SetpointLimits)   -> SetpointSample -> ring (per source)
//! loop, per leg     the leg's source only; continuity -> taken into the generator, or a jump
//! loop, per tick    interpolate at now - delay        -> target (q_r)
//!                   bounded tracker (v, a, jerk)      -> desired q, dq, ddq (C2)
//! ```
//!
//! A point that continues the path (within `jump_position` + `max_velocity` dt of the last
//! one, velocities within `jump_velocity` + `max_acceleration` dt) is followed with no ramp and
//! no filter restart. One beyond is a jump: the caller ramps to it as a reload does. With no
//! new points the path holds the last one, brought to rest by the tracker within its bounds.

// Joint loops index several parallel fixed-size arrays at once.
#![allow(clippy::needless_range_loop)]

use crate::names::{JOINTS, LEGS, PathSource, SetpointRefusal, StreamTimeout};
use std::sync::Arc;
use std::sync::atomic::{AtomicU64, Ordering};

/// Joints of the robot, leg by leg (FR, FL, RR, RL), hip, thigh, calf each.
pub const ROBOT_JOINTS: usize = JOINTS * LEGS;
/// Samples a source's ring holds between two ticks.
pub const SETPOINT_RING: usize = 512;
/// Points a leg's generator holds (the one being left and those still due).
pub const STREAM_POINTS: usize = 128;
/// Furthest ahead a point may be due, ns.
pub const MAX_AHEAD_NS: u64 = 60_000_000_000;
/// A point due this much later than the path's time (beyond the delay) ends a pause.
const MIN_PAUSE_NS: u64 = 5_000_000;
/// Points closer than this are one: the later replaces the earlier.
const MIN_SPACING_NS: u64 = 500_000;
/// Chords further apart than this feed no acceleration forward, s.
const MAX_BENT_SPAN_S: f64 = 0.1;
/// Refusal reasons, for per-reason counters.
pub const SETPOINT_REFUSALS: usize = SetpointRefusal::ALL.len();

/// One point of a stream for one or more legs, checked by its producer.
#[derive(Clone, Copy, Debug, PartialEq)]
pub struct SetpointSample {
    pub source: PathSource,
    /// When the message arrived, ns of the loop's clock (CLOCK_MONOTONIC in the daemon).
    pub arrival_ns: u64,
    /// When the point is due after its arrival (a trajectory's `time_from_start`), ns.
    pub after_ns: u64,
    /// The legs it carries, by [`a1_proto::Leg::index`].
    pub legs: [bool; LEGS],
    /// Positions, rad, in [`ROBOT_JOINTS`] order; only the carried legs' are read.
    pub q: [f64; ROBOT_JOINTS],
    pub dq: Option<[f64; ROBOT_JOINTS]>,
    pub ddq: Option<[f64; ROBOT_JOINTS]>,
}

impl SetpointSample {
    /// Leg `leg`'s part (`leg` by index).
    pub fn point(&self, leg: usize) -> StreamPoint {
        let part = |v: &[f64; ROBOT_JOINTS]| [0, 1, 2].map(|j| v[JOINTS * leg + j]);
        StreamPoint {
            due_ns: self.arrival_ns.saturating_add(self.after_ns),
            q: part(&self.q),
            dq: self.dq.as_ref().map(part),
            ddq: self.ddq.as_ref().map(part),
            ..StreamPoint::default()
        }
    }
}

/// What a streamed point may ask of the legs (the producers check every sample with it).
#[derive(Clone, Debug, PartialEq)]
pub struct SetpointLimits {
    /// The legs the daemon drives, by index.
    pub driven: [bool; LEGS],
    /// Each leg's joint limits (lower, upper), rad.
    pub joint_limits: [[(f64, f64); JOINTS]; LEGS],
    /// Kept clear of each limit, rad.
    pub band: f64,
    /// Largest joint speed and acceleration a point may carry, rad/s, rad/s^2.
    pub max_velocity: f64,
    pub max_acceleration: f64,
}

impl SetpointLimits {
    /// Whether `s` may be offered to the loop; the first thing wrong with it if not.
    pub fn check(&self, s: &SetpointSample) -> Result<(), SetpointRefusal> {
        if !s.legs.iter().any(|&l| l) {
            return Err(SetpointRefusal::JointNames);
        }
        if (0..LEGS).any(|l| s.legs[l] && !self.driven[l]) {
            return Err(SetpointRefusal::NotDriven);
        }
        if s.after_ns > MAX_AHEAD_NS {
            return Err(SetpointRefusal::TooFarAhead);
        }
        for leg in (0..LEGS).filter(|&l| s.legs[l]) {
            let p = s.point(leg);
            let all =
                p.q.iter()
                    .chain(p.dq.iter().flatten())
                    .chain(p.ddq.iter().flatten());
            if !all.clone().all(|v| v.is_finite()) {
                return Err(SetpointRefusal::NonFinite);
            }
            for j in 0..JOINTS {
                let (lo, hi) = self.joint_limits[leg][j];
                if p.q[j] < lo + self.band || p.q[j] > hi - self.band {
                    return Err(SetpointRefusal::PositionLimit);
                }
            }
            if p.dq
                .is_some_and(|v| v.iter().any(|x| x.abs() > self.max_velocity))
            {
                return Err(SetpointRefusal::VelocityLimit);
            }
            if p.ddq
                .is_some_and(|a| a.iter().any(|x| x.abs() > self.max_acceleration))
            {
                return Err(SetpointRefusal::AccelerationLimit);
            }
        }
        Ok(())
    }
}

/// How the loop follows a stream (`[setpoints]`).
#[derive(Clone, Copy, Debug, PartialEq)]
pub struct StreamParams {
    /// The path runs this far behind the points' due times, so the newest point is always
    /// ahead to interpolate towards (one sample period of the stream), ns.
    pub delay_ns: u64,
    /// No new point for this long after the last one: `on_timeout`, ns.
    pub timeout_ns: u64,
    pub on_timeout: StreamTimeout,
    /// Largest step from the path a point may make and still continue it, rad (plus what
    /// `max_velocity` allows over the time between them).
    pub jump_position: f64,
    /// Largest velocity step, rad/s (plus what `max_acceleration` allows).
    pub jump_velocity: f64,
    /// Bounds of the desired path, rad/s, rad/s^2, rad/s^3.
    pub max_velocity: f64,
    pub max_acceleration: f64,
    pub max_jerk: f64,
    /// The tracker's position bandwidth, rad/s (its velocity and acceleration loops run 4x
    /// and 16x faster).
    pub bandwidth: f64,
}

impl Default for StreamParams {
    fn default() -> Self {
        StreamParams {
            delay_ns: 20_000_000,
            timeout_ns: 200_000_000,
            on_timeout: StreamTimeout::Hold,
            jump_position: 0.05,
            jump_velocity: 1.0,
            max_velocity: 6.0,
            max_acceleration: 60.0,
            max_jerk: 3000.0,
            bandwidth: 30.0,
        }
    }
}

/// One leg's point of a stream.
#[derive(Clone, Copy, Debug, PartialEq, Default)]
pub struct StreamPoint {
    /// When it is due, ns of the loop's clock: the path passes it `delay` later.
    pub due_ns: u64,
    pub q: [f64; JOINTS],
    pub dq: Option<[f64; JOINTS]>,
    pub ddq: Option<[f64; JOINTS]>,
    /// Of a point of positions only: the velocity of the chord from the point before and
    /// its change from the chord before that, per second (set when it is taken).
    pub chord: [f64; JOINTS],
    pub bend: [f64; JOINTS],
}

/// Position, velocity and acceleration per joint.
#[derive(Clone, Copy, Debug, PartialEq, Default)]
pub struct JointState3 {
    pub q: [f64; JOINTS],
    pub dq: [f64; JOINTS],
    pub ddq: [f64; JOINTS],
}

/// What the generator made of a point.
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
pub enum Offer {
    /// It continues the path.
    Taken,
    /// It leaves the path: the generator now holds it alone; the caller ramps to it.
    Jump,
    Refused(SetpointRefusal),
}

/// Turns one leg's points into a C2 desired path bounded in velocity, acceleration and jerk.
/// Fixed size: no allocation.
#[derive(Clone, Debug)]
pub struct StreamGenerator {
    points: [StreamPoint; STREAM_POINTS],
    first: usize,
    len: usize,
    /// The tracker's state: the desired path.
    state: JointState3,
    /// The interpolated target of the last step (the raw path).
    target: [f64; JOINTS],
    last_step_ns: Option<u64>,
    /// Arrival of the newest point taken, ns.
    last_taken_ns: Option<u64>,
    /// The stream's period as its points keep it, ns.
    beat_ns: Option<f64>,
    /// The newest point held is a hold (the path at rest), not one of the stream's.
    last_is_hold: bool,
}

impl Default for StreamGenerator {
    fn default() -> Self {
        StreamGenerator {
            points: [StreamPoint::default(); STREAM_POINTS],
            first: 0,
            len: 0,
            state: JointState3::default(),
            target: [0.0; JOINTS],
            last_step_ns: None,
            last_taken_ns: None,
            beat_ns: None,
            last_is_hold: false,
        }
    }
}

impl StreamGenerator {
    fn at(&self, i: usize) -> &StreamPoint {
        &self.points[(self.first + i) % STREAM_POINTS]
    }

    fn at_mut(&mut self, i: usize) -> &mut StreamPoint {
        &mut self.points[(self.first + i) % STREAM_POINTS]
    }

    fn push(&mut self, p: StreamPoint) -> bool {
        if self.len == STREAM_POINTS {
            return false;
        }
        let i = self.len;
        self.len += 1;
        *self.at_mut(i) = p;
        true
    }

    fn last(&self) -> Option<&StreamPoint> {
        self.len.checked_sub(1).map(|i| self.at(i))
    }

    /// The interpolated target of the last step (before the tracker).
    pub fn target(&self) -> [f64; JOINTS] {
        self.target
    }

    /// The newest point held (what a ramp goes to), if any.
    pub fn newest(&self) -> Option<[f64; JOINTS]> {
        self.last().map(|p| p.q)
    }

    /// Arrival of the newest point taken since the last [`StreamGenerator::clear`], ns.
    pub fn last_taken_ns(&self) -> Option<u64> {
        self.last_taken_ns
    }

    /// Forgets every point and the stream's timing (a new source).
    pub fn clear(&mut self) {
        self.first = 0;
        self.len = 0;
        self.last_taken_ns = None;
        self.beat_ns = None;
    }

    /// Starts the desired path at `state` (the measured pose at the start of Run, or the
    /// path being left at a switch), keeping the points held. With none, it holds
    /// `state.q` from `now_ns`.
    pub fn restart(&mut self, state: JointState3, now_ns: u64, params: &StreamParams) {
        let v = params.max_velocity;
        let a = params.max_acceleration;
        self.state = JointState3 {
            q: state.q,
            dq: state.dq.map(|x| x.clamp(-v, v)),
            ddq: state.ddq.map(|x| x.clamp(-a, a)),
        };
        self.target = state.q;
        self.last_step_ns = Some(now_ns);
        if self.len == 0 {
            let t = now_ns.saturating_sub(params.delay_ns);
            self.push(held(t, state.q));
            self.last_is_hold = true;
        }
    }

    /// Offers leg's point `p` at `now_ns`. `hold` is where the path is when the generator
    /// holds no point (the ramp's target before Run).
    pub fn offer(
        &mut self,
        p: StreamPoint,
        arrival_ns: u64,
        now_ns: u64,
        params: &StreamParams,
        hold: [f64; JOINTS],
    ) -> Offer {
        let mut p = p;
        let t_now = now_ns.saturating_sub(params.delay_ns);
        self.drop_passed(t_now);
        if !self.keep_the_beat(&mut p) {
            self.drop_overtaken(p.due_ns);
            self.start_beat(p.due_ns);
        }
        if self.len == 0 {
            self.push(held(t_now, hold));
            self.beat_ns = None;
            self.last_is_hold = true;
        }
        let Some(last) = self.last().copied() else {
            return Offer::Refused(SetpointRefusal::Overflow);
        };
        let from = self.leave_pause(last, t_now, params);
        if p.due_ns <= from.due_ns {
            p.due_ns = from.due_ns + 1;
        }
        self.last_taken_ns = Some(arrival_ns);
        if !continues(&from, &p, params) {
            self.start_alone(p);
            return Offer::Jump;
        }
        if p.dq.is_none() {
            feed_chord_forward(&mut p, &from, params);
        }
        if !self.push(p) {
            return Offer::Refused(SetpointRefusal::Overflow);
        }
        self.last_is_hold = false;
        Offer::Taken
    }

    /// A point due no later than ones held replaces them (a new trajectory replaces the rest
    /// of the old one), and so does one due hardly after the last (a burst of late points): a
    /// chord over microseconds is no velocity.
    fn drop_overtaken(&mut self, due_ns: u64) {
        while self.len > 1
            && self
                .last()
                .is_some_and(|l| l.due_ns.saturating_add(MIN_SPACING_NS) > due_ns)
        {
            self.len -= 1;
        }
    }

    /// The beat a point due at `due_ns` starts after the newest point held. A beat is two
    /// points of the stream apart, not a point and a hold.
    fn start_beat(&mut self, due_ns: u64) {
        self.beat_ns = self.last().filter(|_| !self.last_is_hold).and_then(|l| {
            let gap = due_ns.saturating_sub(l.due_ns);
            (gap > 0).then_some(gap as f64)
        });
    }

    /// The point the path goes on from: `last`, or, when the stream paused (a late point is
    /// not a pause), `last` held until `t_now`: the path has been holding that point, and
    /// leaves it from now on, at rest.
    fn leave_pause(&mut self, last: StreamPoint, t_now: u64, params: &StreamParams) -> StreamPoint {
        if last
            .due_ns
            .saturating_add(params.delay_ns.max(MIN_PAUSE_NS))
            >= t_now
        {
            return last;
        }
        let from = held(t_now, last.q);
        *self.at_mut(self.len - 1) = from;
        self.beat_ns = None;
        self.last_is_hold = true;
        from
    }

    /// Holds the point alone: the leg ramps to it, and the points after it continue from it.
    fn start_alone(&mut self, p: StreamPoint) {
        self.first = 0;
        self.len = 0;
        self.push(p);
        self.beat_ns = None;
        self.last_is_hold = false;
    }

    /// Puts a point of a steady stream on the stream's own beat: its due time is its arrival,
    /// and arrivals jitter (a thread hop, DDS, the sender's sleep), which a chord of 2 ms
    /// turns into velocity noise. A point within three quarters of a beat of the next beat is
    /// placed on it,
    /// moved a quarter of the way towards its arrival, the beat a sixteenth (a second-order
    /// loop that follows the sender's clock); true is returned. Any other (the first, after a
    /// pause, a trajectory's own times) keeps its time, and the caller starts a new beat.
    fn keep_the_beat(&mut self, p: &mut StreamPoint) -> bool {
        let (Some(beat), Some(last)) = (self.beat_ns, self.last()) else {
            return false;
        };
        let error = p.due_ns as f64 - (last.due_ns as f64 + beat);
        if error.abs() >= 0.75 * beat {
            return false;
        }
        p.due_ns = last.due_ns + (beat + error / 4.0).round().max(1.0) as u64;
        self.beat_ns = Some(beat + error / 16.0);
        true
    }

    /// Forgets the points the path has passed by `t` (keeping the one it is leaving).
    fn drop_passed(&mut self, t: u64) {
        while self.len > 1 && self.at(1).due_ns <= t {
            self.first = (self.first + 1) % STREAM_POINTS;
            self.len -= 1;
        }
    }

    /// The desired path at `now_ns`: the points interpolated at `now_ns - delay`, followed
    /// by the bounded tracker.
    pub fn step(&mut self, now_ns: u64, params: &StreamParams) -> JointState3 {
        let t = now_ns.saturating_sub(params.delay_ns);
        self.drop_passed(t);
        let target = match self.len {
            0 => JointState3 {
                q: self.target,
                ..JointState3::default()
            },
            1 => JointState3 {
                q: self.at(0).q,
                ..JointState3::default()
            },
            _ => interpolate(self.at(0), self.at(1), t),
        };
        self.target = target.q;
        let dt_ns = self
            .last_step_ns
            .map_or(0, |last| now_ns.saturating_sub(last));
        self.last_step_ns = Some(now_ns);
        let dt = (dt_ns as f64 * 1e-9).min(0.01);
        for j in 0..JOINTS {
            track(&mut self.state, j, &target, dt, params);
        }
        self.state
    }
}

/// A point held at rest from `due_ns`.
fn held(due_ns: u64, q: [f64; JOINTS]) -> StreamPoint {
    StreamPoint {
        due_ns,
        q,
        dq: Some([0.0; JOINTS]),
        ddq: Some([0.0; JOINTS]),
        ..StreamPoint::default()
    }
}

/// Whether `p` continues the path that is at `from`.
fn continues(from: &StreamPoint, p: &StreamPoint, params: &StreamParams) -> bool {
    let dt = p.due_ns.saturating_sub(from.due_ns) as f64 * 1e-9;
    let reach = params.jump_position + params.max_velocity * dt;
    let speed_step = params.jump_velocity + params.max_acceleration * dt;
    (0..JOINTS).all(|j| {
        let velocity_ok = match (from.dq, p.dq) {
            (Some(a), Some(b)) => (b[j] - a[j]).abs() <= speed_step,
            _ => true,
        };
        (p.q[j] - from.q[j]).abs() <= reach && velocity_ok
    })
}

/// For a point of positions only: the chord from `from`, and how much it turned from the
/// last chord (the path's acceleration, fed forward to the tracker). Both within the bounds,
/// and no turn over a long span (a slow stream's chords say little of its acceleration): the
/// parabola stays within A span^2 / 8 of the chord.
fn feed_chord_forward(p: &mut StreamPoint, from: &StreamPoint, params: &StreamParams) {
    let (v, a) = (params.max_velocity, params.max_acceleration);
    let dt = p.due_ns.saturating_sub(from.due_ns).max(MIN_SPACING_NS) as f64 * 1e-9;
    p.chord = [0, 1, 2].map(|j| ((p.q[j] - from.q[j]) / dt).clamp(-v, v));
    let before = from.dq.unwrap_or(from.chord);
    p.bend = if dt <= MAX_BENT_SPAN_S {
        [0, 1, 2].map(|j| ((p.chord[j] - before[j]) / dt).clamp(-a, a))
    } else {
        [0.0; JOINTS]
    };
}

/// The path between `a` and `b` at `t`: quintic Hermite where both give velocities and
/// accelerations, cubic where both give velocities, else the parabola through both whose
/// curvature is the turn of the chord from the last one.
fn interpolate(a: &StreamPoint, b: &StreamPoint, t: u64) -> JointState3 {
    let span = b.due_ns.saturating_sub(a.due_ns).max(1) as f64 * 1e-9;
    let s = (t.saturating_sub(a.due_ns) as f64 * 1e-9 / span).clamp(0.0, 1.0);
    let mut out = JointState3::default();
    for j in 0..JOINTS {
        let (q0, q1) = (a.q[j], b.q[j]);
        let (x, dx, ddx) = match (a.dq.zip(b.dq), a.ddq.zip(b.ddq)) {
            (Some((v0, v1)), Some((a0, a1))) => quintic(
                [q0, v0[j] * span, a0[j] * span * span],
                [q1, v1[j] * span, a1[j] * span * span],
                s,
            ),
            (Some((v0, v1)), None) => cubic([q0, v0[j] * span], [q1, v1[j] * span], s),
            _ => {
                // The parabola through both points with the chord's turn as its curvature:
                // its velocity meets the next one's where the path's acceleration is steady.
                let k = b.bend[j] * span * span;
                (
                    q0 + (q1 - q0) * s + 0.5 * k * s * (s - 1.0),
                    q1 - q0 + k * (s - 0.5),
                    k,
                )
            }
        };
        out.q[j] = x;
        out.dq[j] = dx / span;
        out.ddq[j] = ddx / (span * span);
    }
    out
}

/// Cubic Hermite on [0, 1] from (position, derivative) to (position, derivative): the value
/// and its first two derivatives in s.
fn cubic(a: [f64; 2], b: [f64; 2], s: f64) -> (f64, f64, f64) {
    let (s2, s3) = (s * s, s * s * s);
    let h = [
        2.0 * s3 - 3.0 * s2 + 1.0,
        s3 - 2.0 * s2 + s,
        -2.0 * s3 + 3.0 * s2,
        s3 - s2,
    ];
    let dh = [
        6.0 * s2 - 6.0 * s,
        3.0 * s2 - 4.0 * s + 1.0,
        -6.0 * s2 + 6.0 * s,
        3.0 * s2 - 2.0 * s,
    ];
    let ddh = [
        12.0 * s - 6.0,
        6.0 * s - 4.0,
        -12.0 * s + 6.0,
        6.0 * s - 2.0,
    ];
    let c = [a[0], a[1], b[0], b[1]];
    let dot = |w: [f64; 4]| (0..4).map(|i| w[i] * c[i]).sum::<f64>();
    (dot(h), dot(dh), dot(ddh))
}

/// Quintic Hermite on [0, 1] from (position, first, second derivative) to the same.
fn quintic(a: [f64; 3], b: [f64; 3], s: f64) -> (f64, f64, f64) {
    // The polynomial's coefficients from the six end conditions.
    let (p0, v0, a0) = (a[0], a[1], a[2]);
    let (p1, v1, a1) = (b[0], b[1], b[2]);
    let c0 = p0;
    let c1 = v0;
    let c2 = a0 / 2.0;
    let c3 = 10.0 * (p1 - p0) - 6.0 * v0 - 4.0 * v1 - 1.5 * a0 + 0.5 * a1;
    let c4 = -15.0 * (p1 - p0) + 8.0 * v0 + 7.0 * v1 + 1.5 * a0 - a1;
    let c5 = 6.0 * (p1 - p0) - 3.0 * (v0 + v1) - 0.5 * a0 + 0.5 * a1;
    let x = c0 + s * (c1 + s * (c2 + s * (c3 + s * (c4 + s * c5))));
    let dx = c1 + s * (2.0 * c2 + s * (3.0 * c3 + s * (4.0 * c4 + s * 5.0 * c5)));
    let ddx = 2.0 * c2 + s * (6.0 * c3 + s * (12.0 * c4 + s * 20.0 * c5));
    (x, dx, ddx)
}

/// One tracker step of joint `j` over `dt`: nested saturations (velocity, acceleration,
/// jerk) around a cascade of position, velocity and acceleration loops with the target's
/// velocity and acceleration fed forward; exact integration of the constant jerk.
fn track(s: &mut JointState3, j: usize, target: &JointState3, dt: f64, params: &StreamParams) {
    if dt <= 0.0 {
        return;
    }
    let (vmax, amax, jmax) = (
        params.max_velocity,
        params.max_acceleration,
        params.max_jerk,
    );
    let w = params.bandwidth;
    // The state the step would end in without jerk is what meets the target at its end.
    let q_ahead = s.q[j] + s.dq[j] * dt + s.ddq[j] * dt * dt / 2.0;
    let v_ahead = s.dq[j] + s.ddq[j] * dt;
    // Far from the target, each loop asks no more than it can take back in time: the speed
    // towards it is what half the acceleration bound can brake over the distance left (and the
    // acceleration what half the jerk bound can take back), so large steps do not overshoot.
    let v_want = (target.dq[j] + braked(target.q[j] - q_ahead, w, amax)).clamp(-vmax, vmax);
    let a_want = (target.ddq[j] + braked(v_want - v_ahead, 4.0 * w, jmax)).clamp(-amax, amax);
    // The acceleration loop is not asked to move faster than one step allows.
    let rate = (16.0 * w).min(1.0 / dt);
    let jerk = (rate * (a_want - s.ddq[j])).clamp(-jmax, jmax);
    s.q[j] += s.dq[j] * dt + s.ddq[j] * dt * dt / 2.0 + jerk * dt * dt * dt / 6.0;
    s.dq[j] = (s.dq[j] + s.ddq[j] * dt + jerk * dt * dt / 2.0).clamp(-vmax, vmax);
    s.ddq[j] = (s.ddq[j] + jerk * dt).clamp(-amax, amax);
}

/// The correction of a loop of gain `gain` for an error `e`, capped at the rate that half of
/// `bound` (the next derivative's) brings to zero over `e`: sign(e) min(gain |e|,
/// sqrt(bound |e|)).
fn braked(e: f64, gain: f64, bound: f64) -> f64 {
    let m = e.abs();
    (gain * m).min((bound * m).sqrt()).copysign(e)
}

/// A source's counters, shared between its producer and the status.
#[derive(Debug, Default)]
pub struct StreamCounters {
    /// Samples handed to the loop.
    pub offered: AtomicU64,
    /// Samples the loop's ring had no room for.
    pub ring_full: AtomicU64,
}

/// The producer's end of a source's ring.
pub struct SetpointSender {
    tx: rtrb::Producer<SetpointSample>,
    counters: Arc<StreamCounters>,
}

/// The loop's end.
pub struct SetpointReceiver {
    pub(crate) rx: rtrb::Consumer<SetpointSample>,
}

impl SetpointReceiver {
    /// The oldest sample not yet taken (the loop's tick drains the ring itself; this is for
    /// a producer's tests).
    pub fn pop(&mut self) -> Option<SetpointSample> {
        self.rx.pop().ok()
    }
}

/// A ring from one source's producer to the loop.
pub fn setpoint_channel() -> (SetpointSender, SetpointReceiver) {
    let (tx, rx) = rtrb::RingBuffer::new(SETPOINT_RING);
    let counters = Arc::new(StreamCounters::default());
    (SetpointSender { tx, counters }, SetpointReceiver { rx })
}

impl SetpointSender {
    /// Hands `s` to the loop without waiting; false (and counted) if its ring is full.
    pub fn offer(&mut self, s: SetpointSample) -> bool {
        match self.tx.push(s) {
            Ok(()) => {
                self.counters.offered.fetch_add(1, Ordering::Relaxed);
                true
            }
            Err(_) => {
                self.counters.ring_full.fetch_add(1, Ordering::Relaxed);
                false
            }
        }
    }

    /// Room for this many more samples now.
    pub fn room(&self) -> usize {
        self.tx.slots()
    }

    pub fn counters(&self) -> Arc<StreamCounters> {
        self.counters.clone()
    }
}

/// A point a leg took, as the recording keeps it: enough to run the generator again.
#[derive(Clone, Copy, Debug, PartialEq, serde::Serialize, serde::Deserialize)]
pub struct SetpointRecord {
    /// The tick that took it.
    pub tick: u64,
    pub leg: a1_proto::Leg,
    pub source: PathSource,
    /// When it arrived and when it is due (before the delay), ns of the loop's clock.
    pub arrival_ns: u64,
    pub due_ns: u64,
    pub q: [f64; JOINTS],
    pub dq: Option<[f64; JOINTS]>,
    pub ddq: Option<[f64; JOINTS]>,
    /// It left the path: the leg ramped to it.
    pub jump: bool,
    /// From its arrival to the command of the tick that took it, ns.
    pub latency_ns: u64,
}

#[cfg(test)]
mod tests {
    use super::*;

    const MS: u64 = 1_000_000;

    fn point(due_ms: u64, q: [f64; 3]) -> StreamPoint {
        StreamPoint {
            due_ns: due_ms * MS,
            q,
            ..StreamPoint::default()
        }
    }

    /// Runs a generator at 1 kHz over a stream of `q(t)` sampled every `every_ms`; the largest
    /// |desired - q(t - delay)| after the first 300 ms (the start from rest) and the largest speed, acceleration
    /// and jerk of the desired path.
    fn follow(every_ms: u64, params: &StreamParams, q: impl Fn(f64) -> [f64; 3]) -> [f64; 4] {
        let mut g = StreamGenerator::default();
        g.restart(
            JointState3 {
                q: q(0.0),
                ..JointState3::default()
            },
            0,
            params,
        );
        let (mut worst, mut vmax, mut amax, mut jmax) = (0.0f64, 0.0f64, 0.0f64, 0.0f64);
        let mut last_a = [0.0; 3];
        for ms in 1..3000u64 {
            if ms % every_ms == 0 {
                let p = point(ms, q(ms as f64 * 1e-3));
                assert_eq!(g.offer(p, ms * MS, ms * MS, params, q(0.0)), Offer::Taken);
            }
            let d = g.step(ms * MS, params);
            let behind = q((ms * MS).saturating_sub(params.delay_ns) as f64 * 1e-9);
            for j in 0..3 {
                if ms > 300 {
                    worst = worst.max((d.q[j] - behind[j]).abs());
                }
                vmax = vmax.max(d.dq[j].abs());
                amax = amax.max(d.ddq[j].abs());
                jmax = jmax.max((d.ddq[j] - last_a[j]).abs() / 1e-3);
            }
            last_a = d.ddq;
        }
        [worst, vmax, amax, jmax]
    }

    fn wave(t: f64) -> [f64; 3] {
        let w = std::f64::consts::TAU * 0.8;
        [
            0.2 * (w * t).sin(),
            0.6 + 0.5 * (w * t).cos(),
            -1.5 + 0.3 * (w * t).sin(),
        ]
    }

    #[test]
    fn a_50_hz_stream_is_interpolated_one_period_behind_within_the_bounds() {
        let params = StreamParams::default();
        let [worst, v, a, j] = follow(20, &params, wave);
        // Parabolas through 20 ms of a 0.8 Hz wave, curved by the last turn.
        assert!(worst < 2e-4, "{worst} rad from the path");
        assert!(v <= params.max_velocity + 1e-9, "{v}");
        assert!(a <= params.max_acceleration + 1e-9, "{a}");
        assert!(j <= params.max_jerk * (1.0 + 1e-9), "{j}");
    }

    #[test]
    fn a_500_hz_stream_is_followed_closer() {
        let params = StreamParams {
            delay_ns: 2 * MS,
            ..StreamParams::default()
        };
        let [worst, ..] = follow(2, &params, wave);
        assert!(worst < 5e-5, "{worst} rad from the path");
    }

    #[test]
    fn a_path_too_fast_for_the_bounds_is_followed_within_them() {
        let params = StreamParams {
            max_velocity: 1.0,
            max_acceleration: 5.0,
            max_jerk: 100.0,
            jump_position: 10.0,
            ..StreamParams::default()
        };
        let fast = |t: f64| [2.0 * (std::f64::consts::TAU * 2.0 * t).sin(); 3];
        let [_, v, a, j] = follow(20, &params, fast);
        assert!(
            v <= 1.0 + 1e-9 && a <= 5.0 + 1e-9 && j <= 100.0 * (1.0 + 1e-9),
            "{v} {a} {j}"
        );
    }

    #[test]
    fn a_stream_that_stops_comes_to_rest_at_its_last_point() {
        let params = StreamParams::default();
        let mut g = StreamGenerator::default();
        g.restart(JointState3::default(), 0, &params);
        // A ramp in position at 1 rad/s for 200 ms, then nothing.
        for ms in (10..=200).step_by(10) {
            let q = [ms as f64 * 1e-3; 3];
            assert_eq!(
                g.offer(point(ms, q), ms * MS, ms * MS, &params, [0.0; 3]),
                Offer::Taken
            );
            for k in 0..10 {
                g.step((ms + k) * MS, &params);
            }
        }
        let mut d = JointState3::default();
        for ms in 210..1500 {
            d = g.step(ms * MS, &params);
        }
        for j in 0..3 {
            assert!((d.q[j] - 0.2).abs() < 1e-6, "{:?}", d.q);
            assert!(d.dq[j].abs() < 1e-6 && d.ddq[j].abs() < 1e-4, "{d:?}");
        }
    }

    #[test]
    fn a_point_beyond_the_continuity_bounds_is_a_jump_held_alone() {
        let params = StreamParams::default();
        let mut g = StreamGenerator::default();
        g.restart(JointState3::default(), 0, &params);
        assert_eq!(
            g.offer(point(10, [0.01; 3]), 10 * MS, 10 * MS, &params, [0.0; 3]),
            Offer::Taken
        );
        // 0.3 rad in 10 ms: beyond 0.05 + 6 * 0.01.
        let jump = point(20, [0.01, 0.31, 0.01]);
        assert_eq!(
            g.offer(jump, 20 * MS, 20 * MS, &params, [0.0; 3]),
            Offer::Jump
        );
        assert_eq!(g.newest(), Some([0.01, 0.31, 0.01]));
        assert_eq!(g.len, 1);
        // The stream goes on from the jumped point: the next one continues it.
        let mut on = point(30, [0.01, 0.32, 0.01]);
        on.dq = Some([0.0; 3]);
        assert_eq!(
            g.offer(on, 30 * MS, 30 * MS, &params, [0.0; 3]),
            Offer::Taken
        );
        // A velocity step beyond the bounds is a jump too, and its velocity is what the next
        // point is held to.
        let mut fast = point(40, [0.01, 0.33, 0.01]);
        fast.dq = Some([0.0, 3.0, 0.0]);
        assert_eq!(
            g.offer(fast, 40 * MS, 40 * MS, &params, [0.0; 3]),
            Offer::Jump
        );
        let mut steady = point(50, [0.01, 0.36, 0.01]);
        steady.dq = Some([0.0, 3.0, 0.0]);
        assert_eq!(
            g.offer(steady, 50 * MS, 50 * MS, &params, [0.0; 3]),
            Offer::Taken
        );
    }

    #[test]
    fn a_jittered_stream_is_put_on_its_beat() {
        let params = StreamParams::default();
        let mut g = StreamGenerator::default();
        g.restart(JointState3::default(), 0, &params);
        // 500 Hz with +-400 us of jitter on the arrivals.
        let jitter = |k: u64| [0i64, 400, -300, 250, -400, 100][(k % 6) as usize] * 1000;
        let mut dues = Vec::new();
        for k in 1..400u64 {
            let arrival = (k * 2 * MS) as i64 + jitter(k);
            let p = point(0, [k as f64 * 1e-4; 3]);
            let p = StreamPoint {
                due_ns: arrival as u64,
                ..p
            };
            assert_eq!(
                g.offer(p, arrival as u64, arrival as u64, &params, [0.0; 3]),
                Offer::Taken
            );
            dues.push(g.last().unwrap().due_ns);
        }
        eprintln!("{:?}", &dues[..12]);
        // The spacing the chords see varies by far less than the arrivals. 800 us.
        let spacing: Vec<i64> = dues.windows(2).map(|w| w[1] as i64 - w[0] as i64).collect();
        let (lo, hi) = (
            spacing[100..].iter().min().unwrap(),
            spacing[100..].iter().max().unwrap(),
        );
        assert!(hi - lo < 250_000, "spacing {lo}..{hi} ns");
        // And stays with the arrivals: never more than the jitter away.
        for (k, d) in dues.iter().enumerate().skip(100) {
            let arrival = ((k as u64 + 1) * 2 * MS) as i64 + jitter(k as u64 + 1);
            assert!(
                (*d as i64 - arrival).abs() < 800_000,
                "point {k}: {d} vs {arrival}"
            );
        }
    }

    #[test]
    fn points_bunched_in_time_feed_no_speed_or_turn_beyond_the_bounds() {
        let params = StreamParams::default();
        let mut g = StreamGenerator::default();
        g.restart(JointState3::default(), 0, &params);
        let at = |ms: u64, us: u64| ms * MS + us * 1000;
        // A steady 500 Hz stream, then a burst: two points 1 us apart, then on again.
        for (k, t) in [at(2, 0), at(4, 0), at(6, 0), at(6, 1), at(8, 0), at(10, 0)]
            .into_iter()
            .enumerate()
        {
            let q = [0.005 * k as f64; 3];
            let p = StreamPoint {
                due_ns: t,
                ..point(0, q)
            };
            assert_eq!(g.offer(p, t, t, &params, [0.0; 3]), Offer::Taken);
        }
        // The point 1 us after another replaced it.
        assert_eq!(g.len, 6, "the hold and five points");
        for i in 0..g.len {
            let p = g.at(i);
            for j in 0..3 {
                assert!(p.chord[j].abs() <= params.max_velocity, "{p:?}");
                assert!(p.bend[j].abs() <= params.max_acceleration, "{p:?}");
            }
        }
        // A slow stream's chords (2 Hz, a delay of one period) feed no turn forward: its
        // parabola is its chord.
        let slow_params = StreamParams {
            delay_ns: 500 * MS,
            ..params
        };
        let mut slow = StreamGenerator::default();
        slow.restart(JointState3::default(), 0, &slow_params);
        for (k, ms) in [500u64, 1000, 1500].into_iter().enumerate() {
            let p = point(ms, [0.1 * (k % 2) as f64; 3]);
            slow.offer(p, ms * MS, ms * MS, &slow_params, [0.0; 3]);
        }
        assert_eq!(slow.last().unwrap().bend, [0.0; 3]);
    }

    #[test]
    fn a_trajectory_replaces_the_points_still_due_of_the_last_one() {
        let params = StreamParams::default();
        let mut g = StreamGenerator::default();
        g.restart(JointState3::default(), 0, &params);
        for (ms, q) in [(100, 0.02), (200, 0.04), (300, 0.06)] {
            assert_eq!(
                g.offer(point(ms, [q; 3]), 0, 0, &params, [0.0; 3]),
                Offer::Taken
            );
        }
        assert_eq!(g.len, 4);
        // A new trajectory from 150 ms on: the points at 200 and 300 ms go.
        assert_eq!(
            g.offer(point(150, [0.0; 3]), 1, 1, &params, [0.0; 3]),
            Offer::Taken
        );
        assert_eq!(g.len, 3);
        assert_eq!(g.newest(), Some([0.0; 3]));
    }

    #[test]
    fn velocities_and_accelerations_given_are_interpolated_exactly() {
        // A cubic q = t^3 is met exactly by the quintic through its samples' q, dq, ddq.
        let f = |t: f64| (t * t * t, 3.0 * t * t, 6.0 * t);
        let p = |ms: u64| {
            let t = ms as f64 * 1e-3;
            let (q, dq, ddq) = f(t);
            StreamPoint {
                due_ns: ms * MS,
                q: [q; 3],
                dq: Some([dq; 3]),
                ddq: Some([ddq; 3]),
                ..StreamPoint::default()
            }
        };
        let (a, b) = (p(100), p(140));
        for ms in [100u64, 110, 125, 139] {
            let got = interpolate(&a, &b, ms * MS);
            let (q, dq, ddq) = f(ms as f64 * 1e-3);
            assert!((got.q[0] - q).abs() < 1e-12, "{ms}");
            assert!((got.dq[0] - dq).abs() < 1e-9, "{ms}");
            assert!((got.ddq[0] - ddq).abs() < 1e-6, "{ms}");
        }
        // Without accelerations, the cubic Hermite meets a quadratic exactly.
        let (mut a2, mut b2) = (a, b);
        let g = |t: f64| (t * t, 2.0 * t);
        for (pt, ms) in [(&mut a2, 100u64), (&mut b2, 140)] {
            let (q, dq) = g(ms as f64 * 1e-3);
            pt.q = [q; 3];
            pt.dq = Some([dq; 3]);
            pt.ddq = None;
        }
        let got = interpolate(&a2, &b2, 120 * MS);
        assert!((got.q[0] - g(0.12).0).abs() < 1e-12);
        assert!((got.dq[0] - g(0.12).1).abs() < 1e-9);
    }

    #[test]
    fn the_limits_refuse_what_a_leg_cannot_be_asked() {
        let limits = SetpointLimits {
            driven: [true, false, false, false],
            joint_limits: [[(-0.8, 0.8), (-1.0, 4.2), (-2.7, -0.9)]; LEGS],
            band: 0.05,
            max_velocity: 6.0,
            max_acceleration: 60.0,
        };
        let mut s = SetpointSample {
            source: PathSource::Local,
            arrival_ns: 0,
            after_ns: 0,
            legs: [true, false, false, false],
            q: [0.0; ROBOT_JOINTS],
            dq: None,
            ddq: None,
        };
        s.q[..3].copy_from_slice(&[0.0, 0.7, -1.5]);
        assert_eq!(limits.check(&s), Ok(()));
        let refused = |f: &dyn Fn(&mut SetpointSample)| {
            let mut t = s;
            f(&mut t);
            limits.check(&t).unwrap_err()
        };
        use SetpointRefusal::*;
        assert_eq!(refused(&|t| t.legs = [false; 4]), JointNames);
        assert_eq!(refused(&|t| t.legs[1] = true), NotDriven);
        assert_eq!(refused(&|t| t.q[2] = f64::NAN), NonFinite);
        assert_eq!(refused(&|t| t.q[2] = -0.92), PositionLimit);
        assert_eq!(
            refused(&|t| t.dq = Some([7.0; ROBOT_JOINTS])),
            VelocityLimit
        );
        assert_eq!(
            refused(&|t| t.ddq = Some([61.0; ROBOT_JOINTS])),
            AccelerationLimit
        );
        assert_eq!(refused(&|t| t.after_ns = MAX_AHEAD_NS + 1), TooFarAhead);
        // The other legs' values are not read.
        assert_eq!(
            limits.check(&{
                let mut t = s;
                t.q[5] = f64::NAN;
                t
            }),
            Ok(())
        );
    }
}
