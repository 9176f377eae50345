//! A smooth reference through given points: one C2 cubic spline per joint, for paths read
//! from a CSV file or received as a joint trajectory.
//!
//! The spline is solved once, at construction (allocating); [`SplinePath::at`] only looks up
//! the segment and evaluates a cubic, so it can run in the control loop. Its extremes
//! (position range, peak velocity and acceleration) are exact, found from each segment's
//! polynomial rather than by sampling, so [`SplinePath::check_limits`] can refuse a path whose
//! overshoot between two knots would leave the joint limits.

use crate::point::TrajectoryPoint;
use nalgebra::Vector3;
use serde::{Deserialize, Serialize};

/// Joint names, in column order, for messages.
const JOINTS: [&str; 3] = ["hip", "thigh", "calf"];

/// How far apart (rad) the first and last positions of a looping path may be.
pub const LOOP_CLOSURE_TOLERANCE: f64 = 1e-9;

/// What the path does at its ends.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Hash, Default, Serialize, Deserialize)]
#[serde(rename_all = "lowercase")]
pub enum PathEnd {
    /// Starts and ends at rest (zero velocity, clamped spline); before the first knot it holds
    /// the first point, after the last knot the last point.
    #[default]
    Hold,
    /// Repeats: time wraps modulo the duration and the spline is periodic, C2 across the
    /// seam. The first and last positions must agree within [`LOOP_CLOSURE_TOLERANCE`].
    Loop,
}

/// Where a bad point is: a 1-based point index ("row") or a 1-based line of a CSV text.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum Location {
    Row(usize),
    Line(usize),
}

impl std::fmt::Display for Location {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        match self {
            Location::Row(n) => write!(f, "row {n}"),
            Location::Line(n) => write!(f, "line {n}"),
        }
    }
}

/// What is wrong with one point (or CSV line).
#[derive(Debug, Clone, PartialEq, thiserror::Error)]
pub enum PointProblem {
    #[error("expected 4 columns (time,hip,thigh,calf), found {found}")]
    Columns { found: usize },
    #[error("{column} `{text}` is not a number")]
    NotANumber { column: &'static str, text: String },
    #[error("{column} is not finite ({value})")]
    NonFinite { column: &'static str, value: f64 },
    #[error("time {time:?} s does not come after the previous point's {previous:?} s")]
    TimeNotIncreasing { time: f64, previous: f64 },
    #[error(
        "a looping path must end where it starts: {joint} is {last:.9} rad here but \
         {first:.9} rad at {first_at}"
    )]
    LoopNotClosed {
        joint: &'static str,
        first: f64,
        last: f64,
        first_at: Location,
    },
}

/// A path that cannot be built, or that leaves the limits.
#[derive(Debug, Clone, PartialEq, thiserror::Error)]
pub enum SplineError {
    #[error("{at}: {problem}")]
    Point { at: Location, problem: PointProblem },
    #[error("too few rows: a path needs at least 2 points, {found} given")]
    TooFewPoints { found: usize },
    #[error("{times} times but {positions} positions")]
    LengthMismatch { times: usize, positions: usize },
    #[error(
        "rows {}-{}: {joint} position {value:.3} rad is outside [{lower:.3}, {upper:.3}] rad \
         (joint limits less the {band:.3} rad band)",
        rows.0, rows.1
    )]
    Position {
        rows: (usize, usize),
        joint: &'static str,
        value: f64,
        /// The allowed interval (limits less the band).
        lower: f64,
        upper: f64,
        band: f64,
    },
    #[error(
        "rows {}-{}: {joint} velocity {value:.3} rad/s exceeds the limit {limit:.3} rad/s",
        rows.0, rows.1
    )]
    Velocity {
        rows: (usize, usize),
        joint: &'static str,
        value: f64,
        limit: f64,
    },
    #[error(
        "rows {}-{}: {joint} acceleration {value:.3} rad/s^2 exceeds the limit \
         {limit:.3} rad/s^2",
        rows.0, rows.1
    )]
    Acceleration {
        rows: (usize, usize),
        joint: &'static str,
        value: f64,
        limit: f64,
    },
}

/// One joint's cubic on one segment, in the local time u = t - t_k in [0, h]:
/// q = a + b u + c u^2 + e u^3.
#[derive(Debug, Clone, Copy, PartialEq)]
struct Cubic {
    a: f64,
    b: f64,
    c: f64,
    e: f64,
}

impl Cubic {
    /// The cubic with end positions q0, q1 and end second derivatives m0, m1 over length h.
    fn new(h: f64, q0: f64, q1: f64, m0: f64, m1: f64) -> Cubic {
        Cubic {
            a: q0,
            b: (q1 - q0) / h - h * (2.0 * m0 + m1) / 6.0,
            c: m0 / 2.0,
            e: (m1 - m0) / (6.0 * h),
        }
    }

    fn q(&self, u: f64) -> f64 {
        self.a + u * (self.b + u * (self.c + u * self.e))
    }

    fn dq(&self, u: f64) -> f64 {
        self.b + u * (2.0 * self.c + 3.0 * u * self.e)
    }

    fn ddq(&self, u: f64) -> f64 {
        2.0 * self.c + 6.0 * self.e * u
    }

    /// Smallest and largest position on [0, h]: at the ends or where the velocity (a
    /// quadratic) vanishes inside.
    fn position_extremes(&self, h: f64) -> (f64, f64) {
        let (mut lo, mut hi) = min_max(self.q(0.0), self.q(h));
        for u in quadratic_roots(3.0 * self.e, 2.0 * self.c, self.b)
            .into_iter()
            .flatten()
        {
            if u > 0.0 && u < h {
                let q = self.q(u);
                lo = lo.min(q);
                hi = hi.max(q);
            }
        }
        (lo, hi)
    }

    /// The velocity of largest magnitude on [0, h] (signed): at the ends or at the vertex of
    /// the velocity parabola.
    fn peak_velocity(&self, h: f64) -> f64 {
        let mut peak = larger_magnitude(self.dq(0.0), self.dq(h));
        if self.e != 0.0 {
            let u = -self.c / (3.0 * self.e);
            if u > 0.0 && u < h {
                peak = larger_magnitude(peak, self.dq(u));
            }
        }
        peak
    }

    /// The acceleration of largest magnitude on [0, h] (signed): it is linear, so at an end.
    fn peak_acceleration(&self, h: f64) -> f64 {
        larger_magnitude(self.ddq(0.0), self.ddq(h))
    }
}

fn min_max(x: f64, y: f64) -> (f64, f64) {
    (x.min(y), x.max(y))
}

fn larger_magnitude(x: f64, y: f64) -> f64 {
    if y.abs() > x.abs() { y } else { x }
}

/// Real roots of a x^2 + b x + c = 0 (a linear equation when a = 0), computed without the
/// cancellation of the textbook formula.
fn quadratic_roots(a: f64, b: f64, c: f64) -> [Option<f64>; 2] {
    if a == 0.0 {
        return [(b != 0.0).then(|| -c / b), None];
    }
    let disc = b * b - 4.0 * a * c;
    if disc < 0.0 {
        return [None, None];
    }
    let q = -0.5 * (b + b.signum() * disc.sqrt());
    if q == 0.0 {
        // b = 0 and c = 0: a double root at 0.
        return [Some(0.0), None];
    }
    [Some(q / a), Some(c / q)]
}

/// Solves a tridiagonal system by the Thomas algorithm: `sub[i]` multiplies x[i-1] in row i
/// (`sub[0]` unused), `sup[i]` multiplies x[i+1] (last unused). The spline systems are
/// strictly diagonally dominant, so no pivoting is needed.
fn solve_tridiagonal(sub: &[f64], diag: &[f64], sup: &[f64], rhs: &[f64]) -> Vec<f64> {
    let n = diag.len();
    let mut c = vec![0.0; n];
    let mut x = vec![0.0; n];
    let mut pivot = diag[0];
    c[0] = sup[0] / pivot;
    x[0] = rhs[0] / pivot;
    for i in 1..n {
        pivot = diag[i] - sub[i] * c[i - 1];
        c[i] = sup[i] / pivot;
        x[i] = (rhs[i] - sub[i] * x[i - 1]) / pivot;
    }
    for i in (0..n - 1).rev() {
        x[i] -= c[i] * x[i + 1];
    }
    x
}

/// Solves a cyclic tridiagonal system (corners `top_right` at row 0, column n-1 and
/// `bottom_left` at row n-1, column 0), n >= 2, by Sherman-Morrison: two Thomas solves of the
/// tridiagonal part with a modified diagonal, then a rank-one correction.
fn solve_cyclic(
    sub: &[f64],
    diag: &[f64],
    sup: &[f64],
    top_right: f64,
    bottom_left: f64,
    rhs: &[f64],
) -> Vec<f64> {
    let n = diag.len();
    // gamma = -diag[0] keeps the modified diagonal dominant.
    let gamma = -diag[0];
    let mut modified = diag.to_vec();
    modified[0] -= gamma;
    modified[n - 1] -= bottom_left * top_right / gamma;
    let mut x = solve_tridiagonal(sub, &modified, sup, rhs);
    let mut u = vec![0.0; n];
    u[0] = gamma;
    u[n - 1] = bottom_left;
    let z = solve_tridiagonal(sub, &modified, sup, &u);
    let factor =
        (x[0] + top_right * x[n - 1] / gamma) / (1.0 + z[0] + top_right * z[n - 1] / gamma);
    for (xi, zi) in x.iter_mut().zip(&z) {
        *xi -= factor * zi;
    }
    x
}

/// A C2 cubic spline through knots (t_k, q_k) for the three joints.
#[derive(Debug, Clone, PartialEq)]
pub struct SplinePath {
    /// Knot times, strictly increasing, at least two.
    times: Vec<f64>,
    /// Knot positions (hip, thigh, calf), rad. For a loop the last equals the first exactly.
    positions: Vec<[f64; 3]>,
    /// Second derivative of each joint at each knot, rad/s^2.
    second: Vec<[f64; 3]>,
    end: PathEnd,
}

impl SplinePath {
    /// The spline through `positions` (rad) at `times` (s, strictly increasing). A looping
    /// path's last position is set to its first (they may differ by at most
    /// [`LOOP_CLOSURE_TOLERANCE`]) so that the seam is exact. Errors name the 1-based row.
    pub fn from_points(
        times: &[f64],
        positions: &[[f64; 3]],
        end: PathEnd,
    ) -> Result<SplinePath, SplineError> {
        Self::from_located(times, positions, end, Location::Row)
    }

    /// A path from CSV text: columns `time,hip,thigh,calf` (s, rad), an optional header line
    /// (its first field not a number), blank lines and lines starting with `#` ignored.
    /// Errors name the 1-based line.
    pub fn from_csv(text: &str, end: PathEnd) -> Result<SplinePath, SplineError> {
        let mut times = Vec::new();
        let mut positions = Vec::new();
        // The line of each point, for errors found once all points are read.
        let mut lines = Vec::new();
        let mut first_content = true;
        for (index, line) in text.lines().enumerate() {
            let number = index + 1;
            let line = line.trim();
            if line.is_empty() || line.starts_with('#') {
                continue;
            }
            let is_header = first_content && !first_field_is_number(line);
            first_content = false;
            if is_header {
                continue;
            }
            let row = parse_csv_row(line).map_err(|p| located(Location::Line(number), p))?;
            times.push(row[0]);
            positions.push([row[1], row[2], row[3]]);
            lines.push(number);
        }
        Self::from_located(&times, &positions, end, |row| {
            Location::Line(lines.get(row - 1).copied().unwrap_or(row))
        })
    }

    /// Validates the points and solves the spline; `locate` turns a 1-based point index into
    /// the location named in errors.
    fn from_located(
        times: &[f64],
        positions: &[[f64; 3]],
        end: PathEnd,
        locate: impl Fn(usize) -> Location,
    ) -> Result<SplinePath, SplineError> {
        if times.len() != positions.len() {
            return Err(SplineError::LengthMismatch {
                times: times.len(),
                positions: positions.len(),
            });
        }
        for (i, (&t, q)) in times.iter().zip(positions).enumerate() {
            check_point(i, t, q, times).map_err(|problem| located(locate(i + 1), problem))?;
        }
        if times.len() < 2 {
            return Err(SplineError::TooFewPoints { found: times.len() });
        }
        let mut positions = positions.to_vec();
        if end == PathEnd::Loop {
            let last = positions.len() - 1;
            close_loop(&mut positions, locate(1))
                .map_err(|problem| located(locate(last + 1), problem))?;
        }
        let second = solve_second_derivatives(times, &positions, end);
        Ok(SplinePath {
            times: times.to_vec(),
            positions,
            second,
            end,
        })
    }

    /// Position, velocity and acceleration at time `t` (s, the knots' clock). Allocates
    /// nothing: a binary search for the segment and one cubic per joint. A held path's
    /// acceleration steps to zero outside [t_0, t_last] (the clamped spline fixes the end
    /// velocity, not the end acceleration); a NaN time gives NaN.
    pub fn at(&self, t: f64) -> TrajectoryPoint {
        let t = match self.end {
            PathEnd::Hold => {
                if t < self.times[0] {
                    return at_rest(&self.positions[0]);
                }
                if t > self.times[self.times.len() - 1] {
                    return at_rest(&self.positions[self.positions.len() - 1]);
                }
                t
            }
            PathEnd::Loop => self.times[0] + (t - self.times[0]).rem_euclid(self.duration()),
        };
        let k = self.segment_of(t);
        let u = t - self.times[k];
        let mut p = at_rest(&[0.0; 3]);
        for j in 0..3 {
            let cubic = self.cubic(k, j);
            p.q[j] = cubic.q(u);
            p.dq[j] = cubic.dq(u);
            p.ddq[j] = cubic.ddq(u);
        }
        p
    }

    /// Time from the first knot to the last, s.
    pub fn duration(&self) -> f64 {
        self.times[self.times.len() - 1] - self.times[0]
    }

    /// Time of the first knot, s.
    pub fn start_time(&self) -> f64 {
        self.times[0]
    }

    pub fn end(&self) -> PathEnd {
        self.end
    }

    /// Smallest and largest position each joint reaches anywhere on the path (between knots
    /// too: the cubic may overshoot its knots).
    pub fn range(&self) -> [(f64, f64); 3] {
        [0, 1, 2].map(|j| {
            (0..self.segments()).fold((f64::INFINITY, f64::NEG_INFINITY), |(lo, hi), k| {
                let (a, b) = self.cubic(k, j).position_extremes(self.width(k));
                (lo.min(a), hi.max(b))
            })
        })
    }

    /// Largest |velocity| of each joint on the path, rad/s.
    pub fn peak_velocity(&self) -> [f64; 3] {
        [0, 1, 2].map(|j| {
            (0..self.segments())
                .map(|k| self.cubic(k, j).peak_velocity(self.width(k)).abs())
                .fold(0.0, f64::max)
        })
    }

    /// Largest |acceleration| of each joint on the path, rad/s^2 (at a knot: the acceleration
    /// is linear on each segment).
    pub fn peak_acceleration(&self) -> [f64; 3] {
        [0, 1, 2].map(|j| self.second.iter().map(|m| m[j].abs()).fold(0.0, f64::max))
    }

    /// Checks that the whole path, between knots too, stays inside [lower + band,
    /// upper - band] (rad) and within the velocity (rad/s) and acceleration (rad/s^2) limits.
    /// The first violation in time order is reported, with the segment as the 1-based knot
    /// rows it lies between (for a CSV path, the data rows, not the file's lines). A NaN
    /// limit refuses every path; an infinite one is no limit.
    pub fn check_limits(
        &self,
        lower: [f64; 3],
        upper: [f64; 3],
        band: f64,
        velocity: [f64; 3],
        acceleration: [f64; 3],
    ) -> Result<(), SplineError> {
        for k in 0..self.segments() {
            let rows = (k + 1, k + 2);
            let h = self.width(k);
            for (j, &joint) in JOINTS.iter().enumerate() {
                let cubic = self.cubic(k, j);
                let (lo, hi) = (lower[j] + band, upper[j] - band);
                let (q_min, q_max) = cubic.position_extremes(h);
                for value in [q_min, q_max] {
                    if !inside(value, lo, hi) {
                        return Err(SplineError::Position {
                            rows,
                            joint,
                            value,
                            lower: lo,
                            upper: hi,
                            band,
                        });
                    }
                }
                let v = cubic.peak_velocity(h);
                if !inside(v.abs(), 0.0, velocity[j]) {
                    return Err(SplineError::Velocity {
                        rows,
                        joint,
                        value: v,
                        limit: velocity[j],
                    });
                }
                let a = cubic.peak_acceleration(h);
                if !inside(a.abs(), 0.0, acceleration[j]) {
                    return Err(SplineError::Acceleration {
                        rows,
                        joint,
                        value: a,
                        limit: acceleration[j],
                    });
                }
            }
        }
        Ok(())
    }

    fn segments(&self) -> usize {
        self.times.len() - 1
    }

    fn width(&self, k: usize) -> f64 {
        self.times[k + 1] - self.times[k]
    }

    /// The segment [t_k, t_k+1] holding `t`, clamped to the first and last segment.
    fn segment_of(&self, t: f64) -> usize {
        let interior = &self.times[1..self.times.len() - 1];
        interior.partition_point(|&knot| knot <= t)
    }

    fn cubic(&self, k: usize, j: usize) -> Cubic {
        Cubic::new(
            self.width(k),
            self.positions[k][j],
            self.positions[k + 1][j],
            self.second[k][j],
            self.second[k + 1][j],
        )
    }
}

/// Whether `value` lies in [lo, hi]; false whenever a NaN is involved, so that a NaN limit
/// refuses rather than passes.
fn inside(value: f64, lo: f64, hi: f64) -> bool {
    value >= lo && value <= hi
}

fn at_rest(q: &[f64; 3]) -> TrajectoryPoint {
    TrajectoryPoint {
        q: Vector3::new(q[0], q[1], q[2]),
        dq: Vector3::zeros(),
        ddq: Vector3::zeros(),
    }
}

fn located(at: Location, problem: PointProblem) -> SplineError {
    SplineError::Point { at, problem }
}

/// Point `i`: finite values, and a time after the previous point's.
fn check_point(i: usize, t: f64, q: &[f64; 3], times: &[f64]) -> Result<(), PointProblem> {
    for (column, value) in COLUMNS.into_iter().zip([t, q[0], q[1], q[2]]) {
        if !value.is_finite() {
            return Err(PointProblem::NonFinite { column, value });
        }
    }
    if i > 0 {
        let previous = times[i - 1];
        // The width must be positive and finite (two finite times can be too far apart).
        let h = t - previous;
        if !(h > 0.0 && h.is_finite()) {
            return Err(PointProblem::TimeNotIncreasing { time: t, previous });
        }
    }
    Ok(())
}

/// Makes a loop's last position exactly its first, if they agree within the tolerance.
fn close_loop(positions: &mut [[f64; 3]], first_at: Location) -> Result<(), PointProblem> {
    let last = positions.len() - 1;
    let first = positions[0];
    for (j, &joint) in JOINTS.iter().enumerate() {
        let gap = (positions[last][j] - first[j]).abs();
        if !inside(gap, 0.0, LOOP_CLOSURE_TOLERANCE) {
            return Err(PointProblem::LoopNotClosed {
                joint,
                first: first[j],
                last: positions[last][j],
                first_at,
            });
        }
    }
    positions[last] = first;
    Ok(())
}

/// Second derivatives at the knots from the C2 conditions at interior knots plus the ends'
/// conditions, per joint.
fn solve_second_derivatives(times: &[f64], positions: &[[f64; 3]], end: PathEnd) -> Vec<[f64; 3]> {
    let n = times.len();
    let h: Vec<f64> = times.windows(2).map(|w| w[1] - w[0]).collect();
    let mut second = vec![[0.0; 3]; n];
    for j in 0..3 {
        let slope: Vec<f64> = (0..n - 1)
            .map(|k| (positions[k + 1][j] - positions[k][j]) / h[k])
            .collect();
        let m = match end {
            PathEnd::Hold => clamped(&h, &slope),
            PathEnd::Loop => periodic(&h, &slope),
        };
        for (knot, value) in second.iter_mut().zip(m) {
            knot[j] = value;
        }
    }
    second
}

/// Zero velocity at both ends: 2 h0 M0 + h0 M1 = 6 d0 and h M_{n-2} + 2 h M_{n-1} = -6 d_last;
/// interior rows h_{i-1} M_{i-1} + 2 (h_{i-1} + h_i) M_i + h_i M_{i+1} = 6 (d_i - d_{i-1}).
fn clamped(h: &[f64], slope: &[f64]) -> Vec<f64> {
    let n = h.len() + 1;
    let mut sub = vec![0.0; n];
    let mut diag = vec![0.0; n];
    let mut sup = vec![0.0; n];
    let mut rhs = vec![0.0; n];
    diag[0] = 2.0 * h[0];
    sup[0] = h[0];
    rhs[0] = 6.0 * slope[0];
    for i in 1..n - 1 {
        sub[i] = h[i - 1];
        diag[i] = 2.0 * (h[i - 1] + h[i]);
        sup[i] = h[i];
        rhs[i] = 6.0 * (slope[i] - slope[i - 1]);
    }
    sub[n - 1] = h[n - 2];
    diag[n - 1] = 2.0 * h[n - 2];
    rhs[n - 1] = -6.0 * slope[n - 2];
    solve_tridiagonal(&sub, &diag, &sup, &rhs)
}

/// Periodic: the unknowns are M_0 .. M_{n-2} with M_{n-1} = M_0, the interior rows wrap
/// around (knot 0 is an interior knot of the loop), a cyclic system.
fn periodic(h: &[f64], slope: &[f64]) -> Vec<f64> {
    let m = h.len();
    if m == 1 {
        // One segment from a point back to itself: the path stands still.
        return vec![0.0; 2];
    }
    let previous = |i: usize| (i + m - 1) % m;
    let mut sub = vec![0.0; m];
    let mut diag = vec![0.0; m];
    let mut sup = vec![0.0; m];
    let mut rhs = vec![0.0; m];
    for i in 0..m {
        let p = previous(i);
        sub[i] = h[p];
        diag[i] = 2.0 * (h[p] + h[i]);
        sup[i] = h[i];
        rhs[i] = 6.0 * (slope[i] - slope[p]);
    }
    // Row 0's h[m-1] M_{m-1} and row m-1's h[m-1] M_0 are the corners (the tridiagonal
    // solver ignores sub[0] and sup[m-1]).
    let corner = h[m - 1];
    let mut x = solve_cyclic(&sub, &diag, &sup, corner, corner, &rhs);
    x.push(x[0]);
    x
}

const COLUMNS: [&str; 4] = ["time", "hip", "thigh", "calf"];

fn first_field_is_number(line: &str) -> bool {
    line.split(',')
        .next()
        .is_some_and(|field| field.trim().parse::<f64>().is_ok())
}

/// Four numbers from one non-blank, non-comment line (finiteness is checked with the point).
fn parse_csv_row(line: &str) -> Result<[f64; 4], PointProblem> {
    let found = line.split(',').count();
    if found != COLUMNS.len() {
        return Err(PointProblem::Columns { found });
    }
    let mut row = [0.0; 4];
    for ((field, value), column) in line.split(',').zip(row.iter_mut()).zip(COLUMNS) {
        let field = field.trim();
        *value = field.parse().map_err(|_| PointProblem::NotANumber {
            column,
            text: field.to_string(),
        })?;
    }
    Ok(row)
}

#[cfg(test)]
mod tests {
    use super::*;

    const TIMES: [f64; 6] = [0.0, 0.5, 1.1, 1.6, 2.4, 3.0];
    /// Closed (first = last), so usable both held and looped.
    const POSITIONS: [[f64; 3]; 6] = [
        [0.0, 0.7, -1.6],
        [0.3, 1.2, -2.0],
        [-0.2, 0.5, -1.3],
        [0.25, 1.0, -1.9],
        [-0.1, 0.9, -1.5],
        [0.0, 0.7, -1.6],
    ];

    fn wiggle(end: PathEnd) -> SplinePath {
        SplinePath::from_points(&TIMES, &POSITIONS, end).unwrap()
    }

    /// Left limit at the end of segment k (its cubic at u = h) as (q, dq, ddq) per joint.
    fn left_limit(path: &SplinePath, k: usize) -> [[f64; 3]; 3] {
        let h = path.width(k);
        [0, 1, 2].map(|j| {
            let c = path.cubic(k, j);
            [c.q(h), c.dq(h), c.ddq(h)]
        })
    }

    fn right_limit(path: &SplinePath, k: usize) -> [[f64; 3]; 3] {
        [0, 1, 2].map(|j| {
            let c = path.cubic(k, j);
            [c.q(0.0), c.dq(0.0), c.ddq(0.0)]
        })
    }

    fn assert_c2_at(path: &SplinePath, left: [[f64; 3]; 3], right: [[f64; 3]; 3], what: &str) {
        let scale = 1.0
            + path
                .peak_acceleration()
                .iter()
                .fold(0.0, |a: f64, &b| a.max(b));
        for j in 0..3 {
            for d in 0..3 {
                let gap = (left[j][d] - right[j][d]).abs();
                assert!(
                    gap < 1e-9 * scale,
                    "{what}: joint {j} derivative {d}: {} vs {}",
                    left[j][d],
                    right[j][d]
                );
            }
        }
    }

    /// Samples every segment at even steps, knots included, fine enough that sampling misses
    /// an extreme of q or dq by at most 5e-10 (the error near an extreme is at most
    /// |second derivative| step^2 / 8).
    fn dense(path: &SplinePath) -> Vec<TrajectoryPoint> {
        let mut out = Vec::new();
        for k in 0..path.segments() {
            let h = path.width(k);
            let (m0, m1) = (path.second[k], path.second[k + 1]);
            let curvature = (0..3)
                .map(|j| m0[j].abs().max(m1[j].abs()).max((m1[j] - m0[j]).abs() / h))
                .fold(1.0, f64::max);
            let steps = (h / (8.0 * 5e-10 / curvature).sqrt()).ceil() as usize;
            for i in 0..steps {
                out.push(path.at(path.times[k] + h * i as f64 / steps as f64));
            }
        }
        out.push(path.at(path.times[path.times.len() - 1]));
        out
    }

    /// A small deterministic generator (no dependency): uniform in [lo, hi).
    struct Lcg(u64);
    impl Lcg {
        fn next(&mut self, lo: f64, hi: f64) -> f64 {
            self.0 = self
                .0
                .wrapping_mul(6364136223846793005)
                .wrapping_add(1442695040888963407);
            lo + (hi - lo) * ((self.0 >> 11) as f64 / (1u64 << 53) as f64)
        }
    }

    /// 2 to 12 knots `shortest` to 1 s apart, positions in [-2, 2] rad.
    fn random_path(rng: &mut Lcg, end: PathEnd, shortest: f64) -> SplinePath {
        let n = 2 + (rng.next(0.0, 11.0) as usize);
        let mut times = vec![rng.next(-1.0, 1.0)];
        let mut positions = vec![[0, 1, 2].map(|_| rng.next(-2.0, 2.0))];
        for _ in 1..n {
            times.push(times[times.len() - 1] + rng.next(shortest, 1.0));
            positions.push([0, 1, 2].map(|_| rng.next(-2.0, 2.0)));
        }
        if end == PathEnd::Loop {
            positions[n - 1] = positions[0];
        }
        SplinePath::from_points(&times, &positions, end).unwrap()
    }

    #[test]
    fn the_spline_hits_every_knot() {
        for end in [PathEnd::Hold, PathEnd::Loop] {
            let path = wiggle(end);
            for (t, q) in TIMES.iter().zip(&POSITIONS) {
                let gap = (path.at(*t).q - Vector3::from(*q)).amax();
                assert!(gap < 1e-12, "{end:?} t = {t}: {gap}");
            }
        }
    }

    #[test]
    fn a_two_point_hold_path_is_the_smoothstep() {
        // Zero velocity at both ends and a single cubic: q = a + (b - a)(3 s^2 - 2 s^3).
        let (a, b, t1) = ([0.1, 0.8, -1.7], [-0.3, 1.4, -1.1], 2.0);
        let path = SplinePath::from_points(&[0.0, t1], &[a, b], PathEnd::Hold).unwrap();
        for t in [0.0, 0.3, 1.0, 1.7, 2.0] {
            let s: f64 = t / t1;
            let p = path.at(t);
            for j in 0..3 {
                let d = b[j] - a[j];
                assert!((p.q[j] - (a[j] + d * (3.0 * s * s - 2.0 * s * s * s))).abs() < 1e-12);
                assert!((p.dq[j] - d * (6.0 * s - 6.0 * s * s) / t1).abs() < 1e-12);
                assert!((p.ddq[j] - d * (6.0 - 12.0 * s) / (t1 * t1)).abs() < 1e-12);
            }
        }
    }

    #[test]
    fn interior_knots_are_c2() {
        for end in [PathEnd::Hold, PathEnd::Loop] {
            let path = wiggle(end);
            for k in 1..path.segments() {
                let what = format!("{end:?} knot {k}");
                assert_c2_at(
                    &path,
                    left_limit(&path, k - 1),
                    right_limit(&path, k),
                    &what,
                );
            }
        }
    }

    #[test]
    fn a_held_path_starts_and_ends_at_rest_and_holds_outside() {
        let path = wiggle(PathEnd::Hold);
        assert!(path.at(0.0).dq.amax() < 1e-12);
        assert!(path.at(3.0).dq.amax() < 1e-12);
        // It does move in between.
        assert!(path.at(0.25).dq.amax() > 0.1);
        let first = Vector3::from(POSITIONS[0]);
        let last = Vector3::from(POSITIONS[5]);
        for t in [-100.0, -1e-9, f64::NEG_INFINITY] {
            assert_eq!(
                path.at(t),
                TrajectoryPoint {
                    q: first,
                    dq: Vector3::zeros(),
                    ddq: Vector3::zeros()
                },
                "t = {t}"
            );
        }
        for t in [3.0 + 1e-9, 7.5, f64::INFINITY] {
            let p = path.at(t);
            assert_eq!(
                (p.q, p.dq, p.ddq),
                (last, Vector3::zeros(), Vector3::zeros())
            );
        }
    }

    #[test]
    fn a_looped_path_is_periodic_and_c2_across_the_seam() {
        let path = wiggle(PathEnd::Loop);
        let seam = path.segments() - 1;
        assert_c2_at(
            &path,
            left_limit(&path, seam),
            right_limit(&path, 0),
            "seam",
        );
        // Not trivially at rest at the seam.
        assert!(path.at(0.0).dq.amax() > 0.1);
        let period = path.duration();
        for t in [0.0, 0.2, 1.37, 2.999, -0.4] {
            let p = path.at(t);
            for shift in [-3.0, 1.0, 2.0, 10.0] {
                let s = path.at(t + shift * period);
                assert!((s.q - p.q).amax() < 1e-9, "t = {t} shift {shift}");
                assert!((s.dq - p.dq).amax() < 1e-9);
                assert!((s.ddq - p.ddq).amax() < 1e-8);
            }
        }
        // Just before the end of the period is just before the start.
        let (a, b) = (path.at(3.0 - 1e-7), path.at(-1e-7));
        assert!((a.q - b.q).amax() < 1e-9 && (a.dq - b.dq).amax() < 1e-8);
    }

    #[test]
    fn a_looped_spline_through_a_sine_approximates_it() {
        // Only the periodic boundary fits: the sine has neither zero velocity nor zero
        // acceleration at the seam.
        let w = std::f64::consts::TAU;
        let times: Vec<f64> = (0..=40).map(|k| k as f64 / 40.0).collect();
        let positions: Vec<[f64; 3]> = times
            .iter()
            .map(|t| [(w * t + 0.7).sin(), 0.5 * (w * t + 2.0).sin(), -1.5])
            .collect();
        let path = SplinePath::from_points(&times, &positions, PathEnd::Loop).unwrap();
        for i in 0..997 {
            let t = i as f64 / 997.0;
            let p = path.at(t);
            let (s, c) = (w * t + 0.7).sin_cos();
            assert!((p.q[0] - s).abs() < 2e-5, "q at {t}");
            assert!((p.dq[0] - w * c).abs() < 2e-3, "dq at {t}");
            assert!((p.ddq[0] + w * w * s).abs() < 0.1, "ddq at {t}");
            assert!(p.q[2] == -1.5 && p.dq[2] == 0.0);
        }
    }

    #[test]
    fn a_two_point_loop_stands_still() {
        let q = [0.1, 0.8, -1.7];
        let path = SplinePath::from_points(&[0.0, 1.0], &[q, q], PathEnd::Loop).unwrap();
        for t in [-0.3, 0.0, 0.5, 1.0, 7.25] {
            assert_eq!(path.at(t), at_rest(&q), "t = {t}");
        }
    }

    #[test]
    fn derivatives_match_finite_differences() {
        let e = 1e-6;
        for end in [PathEnd::Hold, PathEnd::Loop] {
            let path = wiggle(end);
            // Away from the knots, where the third derivative jumps.
            for t in [0.13, 0.71, 1.3, 1.99, 2.7, 2.95] {
                let (m, c, p) = (path.at(t - e), path.at(t), path.at(t + e));
                assert!(
                    ((p.q - m.q) / (2.0 * e) - c.dq).amax() < 1e-6,
                    "{end:?} dq {t}"
                );
                assert!(
                    ((p.dq - m.dq) / (2.0 * e) - c.ddq).amax() < 1e-5,
                    "{end:?} ddq {t}"
                );
            }
        }
    }

    #[test]
    fn range_and_peaks_bound_a_dense_sampling_and_are_attained() {
        let mut rng = Lcg(7);
        let mut paths = vec![wiggle(PathEnd::Hold), wiggle(PathEnd::Loop)];
        for i in 0..8 {
            let end = if i % 2 == 0 {
                PathEnd::Hold
            } else {
                PathEnd::Loop
            };
            paths.push(random_path(&mut rng, end, 0.3));
        }
        for (n, path) in paths.iter().enumerate() {
            let samples = dense(path);
            let (range, vel, acc) = (path.range(), path.peak_velocity(), path.peak_acceleration());
            for j in 0..3 {
                let lo = samples.iter().map(|p| p.q[j]).fold(f64::INFINITY, f64::min);
                let hi = samples
                    .iter()
                    .map(|p| p.q[j])
                    .fold(f64::NEG_INFINITY, f64::max);
                let v = samples.iter().map(|p| p.dq[j].abs()).fold(0.0, f64::max);
                let a = samples.iter().map(|p| p.ddq[j].abs()).fold(0.0, f64::max);
                // Bound (up to rounding) and attained.
                let what = format!("path {n} joint {j}");
                assert!(
                    range[j].0 <= lo + 1e-12 && lo - range[j].0 < 1e-9,
                    "{what} min {:?} {lo} {}",
                    range[j],
                    acc[j]
                );
                assert!(
                    range[j].1 >= hi - 1e-12 && range[j].1 - hi < 1e-9,
                    "{what} max {:?} {hi}",
                    range[j]
                );
                assert!(
                    vel[j] >= v - 1e-12 && vel[j] - v < 1e-9,
                    "{what} velocity {} {v}",
                    vel[j]
                );
                assert!(
                    acc[j] >= a - 1e-9 && acc[j] - a < 1e-9 * (1.0 + a),
                    "{what} accel"
                );
            }
        }
        // The wiggle overshoots its knots: the range is not the knots' range.
        let r = paths[0].range();
        assert!(r[2].0 < -2.0 - 5e-4 && r[0].1 > 0.3 + 2e-4, "{r:?}");
    }

    #[test]
    fn random_paths_are_interpolating_and_c2() {
        let mut rng = Lcg(2024);
        for i in 0..200 {
            let end = if i % 2 == 0 {
                PathEnd::Hold
            } else {
                PathEnd::Loop
            };
            let path = random_path(&mut rng, end, 0.05);
            for (t, q) in path.times.iter().zip(&path.positions) {
                let gap = (path.at(*t).q - Vector3::from(*q)).amax();
                assert!(gap < 1e-12, "path {i} t = {t}: {gap}");
            }
            for k in 1..path.segments() {
                assert_c2_at(
                    &path,
                    left_limit(&path, k - 1),
                    right_limit(&path, k),
                    "knot",
                );
            }
            match end {
                PathEnd::Hold => {
                    let (a, b) = (
                        path.at(path.times[0]),
                        path.at(path.start_time() + path.duration()),
                    );
                    assert!(a.dq.amax() < 1e-12 && b.dq.amax() < 1e-9, "path {i} ends");
                }
                PathEnd::Loop => {
                    let seam = path.segments() - 1;
                    assert_c2_at(
                        &path,
                        left_limit(&path, seam),
                        right_limit(&path, 0),
                        "seam",
                    );
                }
            }
        }
    }

    const LOWER: [f64; 3] = [-0.80, -1.05, -2.70];
    const UPPER: [f64; 3] = [0.80, 4.19, -0.92];
    const BAND: f64 = 0.087;
    const FAST: [f64; 3] = [100.0; 3];

    /// The calf swoops down to two knots at -2.58 rad (inside the band, above -2.613 rad) and
    /// dips to -2.673 rad between them, rows 4-5: outside the band, inside the joint limit.
    fn swoop() -> SplinePath {
        let times = [0.0, 1.0, 2.0, 3.0, 4.0, 5.0, 6.0];
        let calf = [-1.6, -1.6, -2.0, -2.58, -2.58, -2.0, -1.6];
        let positions = calf.map(|c| [0.0, 0.8, c]);
        SplinePath::from_points(&times, &positions, PathEnd::Hold).unwrap()
    }

    #[test]
    fn check_limits_refuses_an_overshoot_between_knots() {
        let path = swoop();
        for q in &path.positions {
            assert!(q[2] > LOWER[2] + BAND, "every knot is inside the band");
        }
        let err = path
            .check_limits(LOWER, UPPER, BAND, FAST, FAST)
            .unwrap_err();
        let SplineError::Position {
            rows,
            joint,
            value,
            lower,
            upper,
            band,
        } = err.clone()
        else {
            panic!("{err}");
        };
        assert_eq!((rows, joint), ((4, 5), "calf"));
        assert!(value < LOWER[2] + BAND);
        assert!((value - path.range()[2].0).abs() < 1e-15);
        assert_eq!(
            (lower, upper, band),
            (LOWER[2] + BAND, UPPER[2] - BAND, BAND)
        );
        let text = err.to_string();
        assert!(
            text.starts_with("rows 4-5: calf position -2.")
                && text.ends_with(
                    "rad is outside [-2.613, -1.007] rad (joint limits less the 0.087 rad band)"
                ),
            "{text}"
        );
        // A narrower band lets it through.
        assert_eq!(path.check_limits(LOWER, UPPER, 0.0, FAST, FAST), Ok(()));
    }

    #[test]
    fn check_limits_refuses_speed_and_acceleration_with_their_rows() {
        let path = wiggle(PathEnd::Hold);
        let loose = |v: [f64; 3], a: [f64; 3]| path.check_limits(LOWER, UPPER, 0.0, v, a);
        assert_eq!(loose(FAST, [1000.0; 3]), Ok(()));
        let (vel, acc) = (path.peak_velocity(), path.peak_acceleration());
        let mut slow = FAST;
        slow[1] = 0.99 * vel[1];
        let err = loose(slow, [1000.0; 3]).unwrap_err();
        let SplineError::Velocity {
            rows,
            joint,
            value,
            limit,
        } = err.clone()
        else {
            panic!("{err}");
        };
        assert_eq!((joint, limit), ("thigh", slow[1]));
        assert!(value.abs() > limit && value.abs() <= vel[1]);
        // The named segment is where the velocity is that large.
        let (t0, t1) = (TIMES[rows.0 - 1], TIMES[rows.1 - 1]);
        let in_segment =
            (0..=1000).map(|i| path.at(t0 + (t1 - t0) * i as f64 / 1000.0).dq[1].abs());
        assert!(in_segment.fold(0.0, f64::max) > limit, "{err}");
        assert!(
            err.to_string()
                .starts_with(&format!("rows {}-{}: thigh velocity", rows.0, rows.1))
        );

        let mut gentle = [1000.0; 3];
        gentle[0] = 0.99 * acc[0];
        let err = loose(FAST, gentle).unwrap_err();
        let SplineError::Acceleration {
            rows, joint, value, ..
        } = err.clone()
        else {
            panic!("{err}");
        };
        assert_eq!(joint, "hip");
        let at_ends = [path.second[rows.0 - 1][0], path.second[rows.1 - 1][0]];
        assert!(at_ends.contains(&value) && value.abs() > gentle[0], "{err}");
    }

    #[test]
    fn check_limits_refuses_nan_limits() {
        let path = wiggle(PathEnd::Hold);
        let mut lower = LOWER;
        lower[0] = f64::NAN;
        assert!(path.check_limits(lower, UPPER, 0.0, FAST, FAST).is_err());
        assert!(
            path.check_limits(LOWER, UPPER, 0.0, [f64::NAN; 3], FAST)
                .is_err()
        );
        assert!(
            path.check_limits(LOWER, UPPER, f64::NAN, FAST, FAST)
                .is_err()
        );
    }

    #[test]
    fn from_csv_reads_a_header_comments_and_blank_lines() {
        let text = "time, hip, thigh, calf\r\n# a comment\n\n0, 0.0, 0.7, -1.6\n  0.5,0.3,1.2,-2.0\n\
                    1.1,-0.2,0.5,-1.3\n# another\n1.6,0.25,1.0,-1.9\n2.4,-0.1,0.9,-1.5\n3,0,0.7,-1.6\n";
        assert_eq!(
            SplinePath::from_csv(text, PathEnd::Loop),
            Ok(wiggle(PathEnd::Loop))
        );
        let no_header = "0,0,0,0\n1,1,1,1\n";
        assert_eq!(
            SplinePath::from_csv(no_header, PathEnd::Hold)
                .unwrap()
                .duration(),
            1.0
        );
    }

    fn csv_error(text: &str) -> String {
        SplinePath::from_csv(text, PathEnd::Hold)
            .unwrap_err()
            .to_string()
    }

    #[test]
    fn from_csv_errors_name_the_line() {
        let head = "time,hip,thigh,calf\n# comment\n0,0,0.7,-1.6\n";
        assert_eq!(
            csv_error(&format!("{head}1,0,0.7\n")),
            "line 4: expected 4 columns (time,hip,thigh,calf), found 3"
        );
        assert_eq!(
            csv_error(&format!("{head}1,0,0.7,-1.6,\n")),
            "line 4: expected 4 columns (time,hip,thigh,calf), found 5"
        );
        assert_eq!(
            csv_error(&format!("{head}\n1,0,abc,-1.6\n")),
            "line 5: thigh `abc` is not a number"
        );
        assert_eq!(
            csv_error(&format!("{head}1,0,0.7,NaN\n")),
            "line 4: calf is not finite (NaN)"
        );
        assert_eq!(
            csv_error(&format!("{head}1,0,0.7,-1.5\n# c\n1,0,0.7,-1.6\n")),
            "line 6: time 1.0 s does not come after the previous point's 1.0 s"
        );
        // A second header is not a header.
        assert_eq!(
            csv_error(&format!("{head}time,hip,thigh,calf\n")),
            "line 4: time `time` is not a number"
        );
        assert_eq!(
            csv_error(head),
            "too few rows: a path needs at least 2 points, 1 given"
        );
        assert_eq!(
            csv_error("# nothing\n"),
            "too few rows: a path needs at least 2 points, 0 given"
        );
        let open = SplinePath::from_csv(&format!("{head}1,0,0.8,-1.6\n"), PathEnd::Loop);
        assert_eq!(
            open.unwrap_err().to_string(),
            "line 4: a looping path must end where it starts: thigh is 0.800000000 rad here \
             but 0.700000000 rad at line 3"
        );
    }

    #[test]
    fn from_points_errors_name_the_row() {
        let q = [[0.0, 0.7, -1.6]; 3];
        let err = |times: &[f64], positions: &[[f64; 3]], end| {
            SplinePath::from_points(times, positions, end)
                .unwrap_err()
                .to_string()
        };
        assert_eq!(
            err(&[0.0, 1.0, 0.5], &q, PathEnd::Hold),
            "row 3: time 0.5 s does not come after the previous point's 1.0 s"
        );
        assert_eq!(
            err(&[0.0, f64::INFINITY, 2.0], &q, PathEnd::Hold),
            "row 2: time is not finite (inf)"
        );
        let mut bad = q;
        bad[1][0] = f64::NAN;
        assert_eq!(
            err(&[0.0, 1.0, 2.0], &bad, PathEnd::Hold),
            "row 2: hip is not finite (NaN)"
        );
        assert_eq!(
            err(&[0.0, 1.0], &q, PathEnd::Hold),
            "2 times but 3 positions"
        );
        assert_eq!(
            err(&[0.0], &q[..1], PathEnd::Loop),
            "too few rows: a path needs at least 2 points, 1 given"
        );
        assert_eq!(
            err(&[-1e308, 1e308], &q[..2], PathEnd::Hold),
            "row 2: time 1e308 s does not come after the previous point's -1e308 s"
        );
        let mut open = q;
        open[2][2] = -1.6 + 2e-9;
        assert!(err(&[0.0, 1.0, 2.0], &open, PathEnd::Loop).starts_with("row 3: a looping path"));
        // Within the tolerance the loop is closed exactly.
        open[2][2] = -1.6 + 5e-10;
        let path = SplinePath::from_points(&[0.0, 1.0, 2.0], &open, PathEnd::Loop).unwrap();
        assert_eq!(path.positions[2], path.positions[0]);
        assert_eq!(path.at(2.0).q, path.at(0.0).q);
    }

    #[test]
    fn nan_time_gives_nan_not_a_panic() {
        for end in [PathEnd::Hold, PathEnd::Loop] {
            assert!(wiggle(end).at(f64::NAN).q.iter().all(|v| v.is_nan()));
        }
    }
}
