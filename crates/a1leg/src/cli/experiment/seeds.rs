//! The seeds of one command: `--seeds` parsed, and the table of the figures that matter
//! across seeds (smallest and largest per metric) written as seeds.json and seeds.md.

use serde_json::{Value, json};

use super::metrics::THRESHOLDS;

/// Most seeds one command takes (each is a whole plan of runs).
pub const MAX_SEEDS: usize = 1000;

/// The seeds of `--seeds`, in the order given.
#[derive(Debug, Clone, PartialEq, Eq)]
pub struct Seeds {
    /// As typed (the table's caption names it).
    pub text: String,
    pub list: Vec<u64>,
}

/// Parses `--seeds`: comma-separated seeds and inclusive ranges `A..B` (`A..=B` too).
pub fn parse_seeds(text: &str) -> Result<Seeds, String> {
    const FORMS: &str = "expected a range like 1..20 (inclusive) or a list like 1,3,7";
    let text = text.trim();
    if text.is_empty() {
        return Err(format!("no seeds given: {FORMS}"));
    }
    let number = |s: &str| {
        let s = s.trim();
        s.parse::<u64>()
            .map_err(|_| format!("`{s}` is not a seed (a non-negative integer): {FORMS}"))
    };
    let too_many = || format!("more than {MAX_SEEDS} seeds in `{text}`");
    let mut list: Vec<u64> = Vec::new();
    for item in text.split(',') {
        let item = item.trim();
        if item.is_empty() {
            return Err(format!("an empty item in `{text}`: {FORMS}"));
        }
        match item.split_once("..") {
            Some((a, b)) => {
                let (a, b) = (number(a)?, number(b.strip_prefix('=').unwrap_or(b))?);
                if b < a {
                    return Err(format!(
                        "the range {item} is empty (its end is below its start; ranges are \
                         inclusive, e.g. 1..20)"
                    ));
                }
                // Checked before expanding, so `0..18446744073709551615` allocates nothing.
                if b - a >= (MAX_SEEDS - list.len()) as u64 {
                    return Err(too_many());
                }
                list.extend(a..=b);
            }
            None => {
                if list.len() == MAX_SEEDS {
                    return Err(too_many());
                }
                list.push(number(item)?);
            }
        }
    }
    let mut sorted = list.clone();
    sorted.sort_unstable();
    if let Some(w) = sorted.windows(2).find(|w| w[0] == w[1]) {
        return Err(format!(
            "seed {} appears twice in `{text}` (its outputs would overwrite each other)",
            w[0]
        ));
    }
    Ok(Seeds {
        text: text.to_string(),
        list,
    })
}

/// Columns of the multi-seed table (docs/results.md's "Over 20 sensor-noise seeds" table), as
/// keys of seeds.json. The transient times are null when the error never stays below the
/// threshold, the monotone time when the error still grows at the end.
pub const SEED_KEYS: [&str; 6] = [
    "proposed_transient_0.02_s",
    "proposed_transient_0.05_s",
    "proposed_rms_last_2s_rad",
    "conventional_over_proposed_rms",
    "proposed_param_error_end_over_start",
    "proposed_param_error_monotone_after_s",
];

/// The table's figures of one seed's metrics.json, in the order of [`SEED_KEYS`].
pub fn seed_figures(metrics: &Value) -> [Option<f64>; 6] {
    let c = &metrics["controllers"];
    let p = &c["proposed"];
    let ratio = |a: Option<f64>, b: Option<f64>| match (a, b) {
        (Some(a), Some(b)) if b > 0.0 => Some(a / b),
        _ => None,
    };
    let rms = |m: &Value| m["rms_tracking_error_last_2s_rad"].as_f64();
    [
        p["transient_time_s_by_threshold"][format!("{}", THRESHOLDS[0])].as_f64(),
        p["transient_time_s"].as_f64(),
        rms(p),
        ratio(rms(&c["conventional"]), rms(p)),
        ratio(
            p["param_error_final"].as_f64(),
            p["param_error_initial"].as_f64(),
        ),
        p["param_error_monotone_after_s"].as_f64(),
    ]
}

/// Smallest and largest of the values that exist, and how many do not.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct Spread {
    pub min: Option<f64>,
    pub max: Option<f64>,
    pub missing: usize,
    pub count: usize,
}

pub fn spread(values: &[Option<f64>]) -> Spread {
    let present: Vec<f64> = values.iter().flatten().copied().collect();
    Spread {
        min: present.iter().copied().reduce(f64::min),
        max: present.iter().copied().reduce(f64::max),
        missing: values.len() - present.len(),
        count: values.len(),
    }
}

/// Three significant digits (0.00213, 0.301, 11.8, 2.40).
pub fn sig3(x: f64) -> String {
    if x == 0.0 || !x.is_finite() {
        return format!("{x}");
    }
    let decimals = (2 - x.abs().log10().floor() as i32).max(0) as usize;
    format!("{x:.decimals$}")
}

/// `lo-hi`, or one value when both print the same.
fn span(lo: String, hi: String) -> String {
    if lo == hi { lo } else { format!("{lo}-{hi}") }
}

/// A transient-time cell: a missing time is "never" (the largest possible).
pub fn transient_cell(s: &Spread) -> String {
    match (s.min, s.max) {
        (Some(lo), Some(hi)) => span(
            format!("{lo:.3}"),
            if s.missing > 0 {
                "never".to_string()
            } else {
                format!("{hi:.3}")
            },
        ),
        _ => "never".to_string(),
    }
}

/// A cell of any other metric, three significant digits.
pub fn value_cell(s: &Spread) -> String {
    match (s.min, s.max) {
        (Some(lo), Some(hi)) => {
            let v = span(sig3(lo), sig3(hi));
            if s.missing > 0 {
                format!("{v} (n/a on {} of {} seeds)", s.missing, s.count)
            } else {
                v
            }
        }
        _ => "n/a".to_string(),
    }
}

/// seeds.json and seeds.md: the table's figures per seed, their smallest and largest value,
/// and the runs that did not complete. `per_seed` holds each seed's metrics.json, `names`
/// the controllers in plan order (metrics.json sorts them by name).
pub fn seeds_table(
    preset: &str,
    seeds_text: &str,
    names: &[&str],
    per_seed: &[(u64, &Value)],
) -> (Value, String) {
    let figures: Vec<[Option<f64>; 6]> = per_seed.iter().map(|(_, m)| seed_figures(m)).collect();
    let spreads: Vec<Spread> = (0..SEED_KEYS.len())
        .map(|k| spread(&figures.iter().map(|f| f[k]).collect::<Vec<_>>()))
        .collect();
    let rows: Vec<Value> = per_seed
        .iter()
        .zip(&figures)
        .map(|((seed, _), f)| figures_row("seed", json!(seed), f))
        .collect();
    let range: serde_json::Map<String, Value> = SEED_KEYS
        .iter()
        .zip(&spreads)
        .map(|(k, s)| {
            (
                (*k).to_string(),
                json!({ "min": s.min, "max": s.max, "seeds_without_value": s.missing }),
            )
        })
        .collect();
    let incomplete = incomplete_runs(names, per_seed);
    let table = json!({
        "preset": preset,
        "seeds": per_seed.iter().map(|(s, _)| *s).collect::<Vec<_>>(),
        "per_seed": rows,
        "range": range,
        "incomplete_runs": incomplete
            .iter()
            .flat_map(|(name, v)| v.iter().map(move |(seed, why)| {
                json!({ "seed": seed, "controller": name, "failure": why })
            }))
            .collect::<Vec<_>>(),
        "null_means": {
            "proposed_transient_*": "the error never stays below the threshold",
            "proposed_param_error_monotone_after_s": "the error still grows at the end",
            "others": "not available (no such run, or no samples)",
        },
    });
    let md = seeds_markdown(preset, seeds_text, per_seed.len(), &spreads, &incomplete);
    (table, md)
}

/// One row of figures (in the order of [`SEED_KEYS`]) under `key` = `id`.
fn figures_row(key: &str, id: Value, figures: &[Option<f64>; 6]) -> Value {
    let mut row = serde_json::Map::new();
    row.insert(key.into(), id);
    for (k, v) in SEED_KEYS.iter().zip(figures) {
        row.insert((*k).into(), json!(v));
    }
    Value::Object(row)
}

/// The seeds on which each controller's run did not complete, with why, grouped by
/// controller in plan order (controllers whose runs all completed left out).
fn incomplete_runs<'a>(
    names: &[&'a str],
    per_seed: &[(u64, &Value)],
) -> Vec<(&'a str, Vec<(u64, String)>)> {
    names
        .iter()
        .map(|name| {
            let seeds = per_seed
                .iter()
                .filter_map(|(seed, m)| {
                    let c = m["controllers"].get(*name)?;
                    (c["completed"].as_bool() != Some(true)).then(|| {
                        let why = c["failure"].as_str().unwrap_or("stopped early");
                        (*seed, why.to_string())
                    })
                })
                .collect::<Vec<_>>();
            (*name, seeds)
        })
        .filter(|(_, v)| !v.is_empty())
        .collect()
}

/// seeds.md: the spread of every figure over the `n` seeds, and the runs that did not
/// complete.
fn seeds_markdown(
    preset: &str,
    seeds_text: &str,
    n: usize,
    spreads: &[Spread],
    incomplete: &[(&str, Vec<(u64, String)>)],
) -> String {
    let monotone = &spreads[5];
    let growth = match monotone.max {
        _ if spreads[4].min.is_none() => String::new(),
        Some(t) if monotone.missing == 0 => format!(" (not growing after {} s)", sig3(t)),
        _ => format!(" (growing at the end on {} of {n} seeds)", monotone.missing),
    };
    let mut md = format!(
        "Over {n} sensor-noise seeds ({seeds_text}), smallest and largest value per metric:\n\n\
         | preset | proposed transient 0.02 / 0.05 rad (s) | proposed RMS, last 2 s (rad) \
         | conventional / proposed RMS | proposed parameter error end / start |\n\
         |---|---|---|---|---|\n\
         | {preset} | {} / {} | {} | {} | {}{growth} |\n",
        transient_cell(&spreads[0]),
        transient_cell(&spreads[1]),
        value_cell(&spreads[2]),
        value_cell(&spreads[3]),
        value_cell(&spreads[4]),
    );
    if !incomplete.is_empty() {
        md.push_str("\nRuns that did not complete:\n\n");
        for (name, v) in incomplete {
            let (seed, why) = &v[0];
            md.push_str(&format!(
                "- {name}: on {} of {n} seeds (seed {seed}: {why})\n",
                v.len()
            ));
        }
    }
    md
}

/// legs.json and legs.md: the same figures as the seeds table, one row per leg (one seed's
/// runs each). A missing transient is "never", any other missing figure "n/a".
pub fn legs_table(preset: &str, seed: u64, per_leg: &[(a1_proto::Leg, &Value)]) -> (Value, String) {
    let mut rows = Vec::new();
    let mut md = format!(
        "The experiment on each leg (seed {seed}, {preset} preset):\n\n\
         | leg | proposed transient 0.02 / 0.05 rad (s) | proposed RMS, last 2 s (rad) \
         | conventional / proposed RMS | proposed parameter error end / start |\n\
         |---|---|---|---|---|\n"
    );
    for (leg, metrics) in per_leg {
        let f = seed_figures(metrics);
        rows.push(figures_row("leg", json!(leg.name()), &f));
        let one = |v: Option<f64>| spread(&[v]);
        md.push_str(&format!(
            "| {leg} | {} / {} | {} | {} | {} |\n",
            transient_cell(&one(f[0])),
            transient_cell(&one(f[1])),
            value_cell(&one(f[2])),
            value_cell(&one(f[3])),
            value_cell(&one(f[4])),
        ));
    }
    let table = json!({ "preset": preset, "seed": seed, "per_leg": rows });
    (table, md)
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn the_legs_table_has_a_row_per_leg_with_never_for_a_missing_transient() {
        let fr = json!({ "controllers": {
            "proposed": { "transient_time_s_by_threshold": { "0.02": 0.61 },
                          "transient_time_s": 0.474, "rms_tracking_error_last_2s_rad": 0.002,
                          "param_error_final": 0.1, "param_error_initial": 1.0 },
            "conventional": { "rms_tracking_error_last_2s_rad": 0.02 } } });
        let rl = json!({ "controllers": { "proposed": {
            "transient_time_s": null, "rms_tracking_error_last_2s_rad": 0.003 } } });
        let (table, md) = legs_table(
            "tuned",
            1,
            &[(a1_proto::Leg::FR, &fr), (a1_proto::Leg::RL, &rl)],
        );
        assert_eq!(table["per_leg"][1]["leg"], "RL");
        assert_eq!(
            table["per_leg"][0]["conventional_over_proposed_rms"],
            json!(10.0)
        );
        assert!(
            md.contains("| FR | 0.610 / 0.474 | 0.00200 | 10.0 | 0.100 |"),
            "{md}"
        );
        assert!(
            md.contains("| RL | never / never | 0.00300 | n/a | n/a |"),
            "{md}"
        );
    }

    #[test]
    fn seed_cells_show_the_spread_and_never() {
        assert_eq!(sig3(0.0021349), "0.00213");
        assert_eq!(sig3(11.83), "11.8");
        assert_eq!(sig3(2.4), "2.40");
        let s = spread(&[Some(0.476), Some(0.472)]);
        assert_eq!(transient_cell(&s), "0.472-0.476");
        assert_eq!(transient_cell(&spread(&[Some(0.5), None])), "0.500-never");
        assert_eq!(transient_cell(&spread(&[None, None])), "never");
        assert_eq!(value_cell(&spread(&[Some(0.118), Some(0.1181)])), "0.118");
        assert_eq!(
            value_cell(&spread(&[Some(1.0), None])),
            "1.00 (n/a on 1 of 2 seeds)"
        );
    }
}
