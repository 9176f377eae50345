//! Metrics of a run, defined once for every controller (see docs/results.md).

use serde_json::{Value, json};

use super::runner::{Run, Sample};

/// Thresholds of the transient time, rad.
pub const THRESHOLDS: [f64; 3] = [0.02, 0.05, 0.1];
/// The headline threshold.
pub const MAIN_THRESHOLD: f64 = 0.05;
/// Window of the final RMS error, s.
pub const FINAL_WINDOW_S: f64 = 2.0;
/// Growth of the parameter error that counts as noise: this fraction of its initial value.
pub const MONOTONE_TOLERANCE: f64 = 0.01;

/// First time after which `err` stays below `threshold` (0 if it never exceeds it; None if
/// it is above it at the end).
pub fn transient_time(times: &[f64], err: &[f64], threshold: f64) -> Option<f64> {
    match err.iter().rposition(|e| *e >= threshold || !e.is_finite()) {
        None => Some(times.first().copied().unwrap_or(0.0)),
        Some(i) if i + 1 < times.len() => Some(times[i + 1]),
        Some(_) => None,
    }
}

/// RMS of ||err|| over the last `window` seconds.
pub fn rms_last(times: &[f64], err: &[f64], window: f64) -> Option<f64> {
    let end = *times.last()?;
    let vals: Vec<f64> = times
        .iter()
        .zip(err)
        .filter(|(t, _)| **t >= end - window)
        .map(|(_, e)| e * e)
        .collect();
    if vals.is_empty() {
        return None;
    }
    Some((vals.iter().sum::<f64>() / vals.len() as f64).sqrt())
}

/// Earliest time from which the series never rises more than `tolerance` above any earlier
/// value of that tail (i.e. it no longer grows beyond noise).
pub fn monotone_after(times: &[f64], values: &[f64], tolerance: f64) -> Option<f64> {
    if values.is_empty() {
        return None;
    }
    // Walking backwards, track the largest value seen later; index i violates when a later
    // value exceeds values[i] + tolerance.
    let mut later_max = f64::NEG_INFINITY;
    let mut last_violation = None;
    for i in (0..values.len()).rev() {
        if !values[i].is_finite() {
            return None;
        }
        if later_max > values[i] + tolerance && last_violation.is_none() {
            last_violation = Some(i);
        }
        later_max = later_max.max(values[i]);
    }
    // A rise into the final sample means the series is still growing at the end: no time.
    match last_violation {
        None => Some(times[0]),
        Some(i) if i + 2 < times.len() => Some(times[i + 1]),
        Some(_) => None,
    }
}

fn stats(values: &[f64]) -> Value {
    let mut v: Vec<f64> = values.iter().copied().filter(|x| x.is_finite()).collect();
    if v.is_empty() {
        return Value::Null;
    }
    v.sort_by(f64::total_cmp);
    let median = v[v.len() / 2];
    json!({
        "min": v[0],
        "median": median,
        "max": v[v.len() - 1],
        "final": values.iter().rev().find(|x| x.is_finite()).copied(),
    })
}

fn tracking(times: &[f64], err: &[f64]) -> Value {
    let by: serde_json::Map<String, Value> = THRESHOLDS
        .iter()
        .map(|th| (format!("{th}"), json!(transient_time(times, err, *th))))
        .collect();
    json!({
        "transient_time_s": transient_time(times, err, MAIN_THRESHOLD),
        "transient_time_s_by_threshold": by,
        "rms_tracking_error_last_2s_rad": rms_last(times, err, FINAL_WINDOW_S),
        "max_tracking_error_rad": err.iter().copied().fold(0.0, f64::max),
    })
}

/// ||q - q_d|| and ||q - q_r|| per sample (true joint positions).
pub fn errors(samples: &[Sample]) -> (Vec<f64>, Vec<f64>) {
    samples
        .iter()
        .map(|s| ((s.q - s.q_d).norm(), (s.q - s.q_r).norm()))
        .unzip()
}

/// The metrics object of one run.
pub fn of_run(run: &Run, duration: f64) -> Value {
    let s = &run.samples;
    let times: Vec<f64> = s.iter().map(|x| x.t).collect();
    let (e_d, e_r) = errors(s);
    let mut m = tracking(&times, &e_d);
    let pe: Vec<f64> = s.iter().map(|x| x.param_error).collect();
    let initial = pe.first().copied();
    let tolerance = MONOTONE_TOLERANCE * initial.unwrap_or(0.0);
    let sigma: Vec<f64> = s.iter().map(|x| x.sigma_min).collect();
    let rel_pred: Vec<f64> = s
        .iter()
        .filter(|x| x.t >= 1.0 && x.prediction_norm > 0.0)
        .map(|x| x.prediction_error / x.prediction_norm)
        .collect();
    let completed = run.failure.is_none()
        && s.last().map(|x| x.t + run.config.period).unwrap_or(0.0) >= duration - 1e-9;
    let obj = m.as_object_mut().expect("tracking() builds an object");
    obj.insert(
        "max_abs_torque_nm".into(),
        json!(s.iter().map(|x| x.tau.amax()).fold(0.0, f64::max)),
    );
    obj.insert("param_error_initial".into(), json!(initial));
    obj.insert("param_error_final".into(), json!(pe.last().copied()));
    obj.insert(
        "param_error_min".into(),
        json!(pe.iter().copied().fold(f64::INFINITY, f64::min)),
    );
    obj.insert(
        "param_error_monotone_after_s".into(),
        json!(monotone_after(&times, &pe, tolerance)),
    );
    obj.insert("sigma_min".into(), stats(&sigma));
    obj.insert(
        "relative_prediction_error_after_1s".into(),
        stats(&rel_pred),
    );
    obj.insert("against_reference_q_r".into(), tracking(&times, &e_r));
    obj.insert("final_masses_kg".into(), json!(s.last().map(|x| x.masses)));
    obj.insert("true_masses_kg".into(), json!(run.true_masses));
    obj.insert("identifiable_rank".into(), json!(run.identifiable_rank));
    obj.insert("parameter_count".into(), json!(run.parameter_count));
    obj.insert("ramp_s".into(), json!(run.ramp_s));
    obj.insert("torque_limited_ticks".into(), json!(run.limited_ticks));
    obj.insert("completed".into(), json!(completed));
    obj.insert("failure".into(), json!(run.failure));
    obj.insert(
        "stable".into(),
        json!(completed && rms_last(&times, &e_d, FINAL_WINDOW_S).is_some_and(|r| r < 0.2)),
    );
    obj.insert(
        "gains".into(),
        json!({
            "mode": run.config.mode.name(),
            "lambda": run.config.gains.lambda,
            "gamma_c": run.config.gains.gamma_c,
            "gamma_p": run.config.gains.gamma_p,
        }),
    );
    m
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn transient_time_is_the_last_exit_below_the_threshold() {
        let t = [0.0, 0.1, 0.2, 0.3, 0.4];
        assert_eq!(
            transient_time(&t, &[0.0, 0.1, 0.01, 0.2, 0.01], 0.05),
            Some(0.4)
        );
        assert_eq!(
            transient_time(&t, &[0.0, 0.0, 0.0, 0.0, 0.0], 0.05),
            Some(0.0)
        );
        assert_eq!(transient_time(&t, &[0.0, 0.0, 0.0, 0.0, 0.1], 0.05), None);
    }

    #[test]
    fn monotone_after_ignores_noise_and_finds_the_last_rise() {
        let t = [0.0, 1.0, 2.0, 3.0, 4.0, 5.0];
        // Rises at t = 2 -> 3, then falls with noise of 0.005.
        let v = [1.0, 0.8, 0.6, 0.7, 0.5, 0.504];
        assert_eq!(monotone_after(&t, &v, 0.01), Some(3.0));
        assert_eq!(
            monotone_after(&t, &[3.0, 2.0, 1.0, 0.5, 0.4, 0.3], 0.0),
            Some(0.0)
        );
        assert_eq!(
            monotone_after(&t, &[1.0, 1.0, 1.0, 1.0, 1.0, 2.0], 0.01),
            None
        );
    }

    #[test]
    fn rms_uses_the_final_window() {
        let t: Vec<f64> = (0..100).map(|i| i as f64 * 0.1).collect();
        let e: Vec<f64> = t
            .iter()
            .map(|x| if *x >= 8.0 { 0.5 } else { 10.0 })
            .collect();
        assert!((rms_last(&t, &e, 1.95).unwrap() - 0.5).abs() < 1e-12);
    }
}
