//! `a1leg identify`: base parameters and joint friction by least squares from a recorded run,
//! using the acceleration-free filtered momentum regression of the controller:
//! F[p' - Phi_h theta] = F[u] with F = alpha / (s + alpha), written as Y theta = y with
//! Y = Psi + alpha Phi_p (the Psi form, no derivative of Phi_p, no acceleration).
//! The parameter vector is the full 10 per body plus armature, viscous and dry friction per
//! joint (physical scaling); the identifiable (base) combinations come from the SVD of the
//! stacked Y, the unidentifiable directions stay at the nominal values.

use std::path::PathBuf;

use adaptive::config::{Coefficients, ControllerConfig, FilterBank, InputHold};
use adaptive::filters::MomentumFilters;
use adaptive::layout::Layout;
use anyhow::{Context, bail};
use leg_dynamics::{Leg, LegModel, Vec3};
use nalgebra::{DMatrix, DVector};

const N: usize = 39;

/// Arguments of `a1leg identify`.
#[derive(Debug, clap::Args)]
pub struct Args {
    /// Recorded run: a daemon recording (MCAP), or a CSV with columns t,
    /// q_meas_{hip,thigh,calf}, dq_est_* (or dq_meas_*), tau_* (as `a1leg experiment`
    /// writes). The loop's velocity estimate is used where the data has it.
    pub data: PathBuf,
    /// Output file (TOML); its [friction] table has the shape of the controller's
    /// `friction` feed-forward configuration.
    #[arg(long)]
    pub out: PathBuf,
    /// Pole of the momentum filter, 1/s.
    #[arg(long, default_value_t = 20.0)]
    pub alpha: f64,
    /// Velocity scale of the smooth sign of dry friction, rad/s.
    #[arg(long, default_value_t = 0.05)]
    pub smoothing: f64,
    /// Use every k-th sample in the regression.
    #[arg(long, default_value_t = 5)]
    pub decimate: usize,
    /// Singular values below this fraction of the largest are treated as unidentifiable.
    #[arg(long, default_value_t = 1e-4)]
    pub rank_tolerance: f64,
    /// The leg of a recording to identify (FR, FL, RR, RL); default: the first it has.
    #[arg(long)]
    pub leg: Option<a1_proto::Leg>,
}

/// One recorded sample.
#[derive(Debug, Clone, Copy)]
pub struct Record {
    pub t: f64,
    pub q: Vec3,
    pub dq: Vec3,
    pub tau: Vec3,
}

/// Reads the columns identification needs from a CSV with a header row.
pub fn read_csv(text: &str, origin: &str) -> anyhow::Result<Vec<Record>> {
    let mut lines = text.lines();
    let header: Vec<&str> = lines
        .next()
        .with_context(|| format!("{origin}: empty file, expected a CSV header"))?
        .split(',')
        .map(str::trim)
        .collect();
    let col = |name: &str| {
        header.iter().position(|h| *h == name).with_context(|| {
            format!(
                "{origin}: no column `{name}` (found: {})",
                header.join(", ")
            )
        })
    };
    let joints = a1_proto::Joint::NAMES;
    let t = col("t")?;
    let mut idx = Vec::new();
    // The loop's velocity estimate if the file has it, else the motors' report.
    let velocity = if header.contains(&"dq_est_hip") {
        "dq_est"
    } else {
        "dq_meas"
    };
    for prefix in ["q_meas", velocity, "tau"] {
        for j in joints {
            idx.push(col(&format!("{prefix}_{j}"))?);
        }
    }
    let mut out = Vec::new();
    for (n, line) in lines.enumerate() {
        if line.trim().is_empty() {
            continue;
        }
        let fields: Vec<&str> = line.split(',').collect();
        let get = |i: usize| -> anyhow::Result<f64> {
            let raw = fields.get(i).with_context(|| {
                format!(
                    "{origin}: line {} has {} fields, expected {}",
                    n + 2,
                    fields.len(),
                    header.len()
                )
            })?;
            let v: f64 = raw
                .trim()
                .parse()
                .with_context(|| format!("{origin}: line {}: `{raw}` is not a number", n + 2))?;
            if !v.is_finite() {
                bail!("{origin}: line {}: value {v} is not finite", n + 2);
            }
            Ok(v)
        };
        let v3 = |k: usize| -> anyhow::Result<Vec3> {
            Ok(Vec3::new(get(idx[k])?, get(idx[k + 1])?, get(idx[k + 2])?))
        };
        out.push(Record {
            t: get(t)?,
            q: v3(0)?,
            dq: v3(3)?,
            tau: v3(6)?,
        });
    }
    if out.len() < 100 {
        bail!("{origin}: {} samples, expected at least 100", out.len());
    }
    Ok(out)
}

/// Reads the samples identification needs from a daemon recording: the longest run of
/// consecutive ticks in which the controller drove the leg in pure torque mode (supervisor
/// `Run`, a fresh state, no motor PD gains), where the torque that acted until the next tick
/// is the commanded one as the wire carries it. Ticks with motor gains (ramp, hold, damping)
/// or a stale state end a run: the torque that acted there is not known exactly. `bytes` is
/// the file's content, `path` names it in errors.
pub fn read_recording_records(
    path: &std::path::Path,
    bytes: &[u8],
    leg: Option<a1_proto::Leg>,
) -> anyhow::Result<Vec<Record>> {
    use a1legd_api::recording::parse_recording;
    let origin = path.display();
    let rec = parse_recording(path, bytes)?
        .of_leg(leg)
        .map_err(|e| anyhow::anyhow!("{origin}: {e}"))?;
    let usable = usable_ticks(&rec);
    let run = &usable[longest_consecutive(&usable)];
    if run.len() < 100 {
        bail!(
            "{origin}: the longest run of consecutive ticks with the controller driving the leg \
             in torque mode has {} samples, expected at least 100 ({} states, {} usable)",
            run.len(),
            rec.states.len(),
            usable.len()
        );
    }
    // The loop's period, from its own clock over the run.
    let (first, last) = (&run[0], &run[run.len() - 1]);
    let period = (last.1 - first.1) as f64 * 1e-9 / (last.0 - first.0) as f64;
    if period.is_nan() || period <= 0.0 {
        bail!("{origin}: the tick times do not increase over the run");
    }
    Ok(run
        .iter()
        .map(|(tick, _, r)| Record {
            t: (tick - first.0) as f64 * period,
            ..*r
        })
        .collect())
}

/// (tick, time_ns, record) of every tick identification can use, in tick order: the
/// controller drove the leg in torque mode on a fresh, finite state. The records' `t` is
/// not set yet.
fn usable_ticks(rec: &a1legd_api::recording::Recording) -> Vec<(u64, u64, Record)> {
    use leg_loop::telemetry::SupervisorState;
    let mut commands = rec.commands.iter().peekable();
    // The loop's velocity estimate where the recording has it (older ones hold zeros there):
    // the motors' own report lags and is noisy, which biases the friction.
    let estimated = rec
        .states
        .iter()
        .any(|s| s.dq_est.iter().any(|v| *v != 0.0));
    let mut usable = Vec::new();
    for s in &rec.states {
        let dq = if estimated { s.dq_est } else { s.dq };
        while commands.next_if(|c| c.tick < s.tick).is_some() {}
        let Some(c) = commands.next_if(|c| c.tick == s.tick) else {
            continue;
        };
        let finite = |v: &[f64; 3]| v.iter().all(|x| x.is_finite());
        let torque_mode = c.kp_cmd.iter().chain(&c.kd_cmd).all(|g| *g == 0.0);
        let usable_tick = s.state == SupervisorState::Run
            && s.fresh_state
            && torque_mode
            && finite(&s.q)
            && finite(&dq)
            && finite(&c.tau_cmd);
        if !usable_tick {
            continue;
        }
        let tau = c
            .tau_cmd
            .map(|t| f64::from(a1_proto::quantize_tau(t as f32)));
        usable.push((
            s.tick,
            s.time_ns,
            Record {
                t: 0.0,
                q: Vec3::from(s.q),
                dq: Vec3::from(dq),
                tau: Vec3::from(tau),
            },
        ));
    }
    usable
}

/// The longest run of consecutive ticks in `usable` (the first of equal length).
fn longest_consecutive(usable: &[(u64, u64, Record)]) -> std::ops::Range<usize> {
    let (mut best, mut start) = (0..0, 0);
    for k in 1..=usable.len() {
        if k == usable.len() || usable[k].0 != usable[k - 1].0 + 1 {
            if k - start > best.len() {
                best = start..k;
            }
            start = k;
        }
    }
    best
}

/// Result of the regression.
#[derive(Debug, Clone)]
pub struct Identification {
    pub names: Vec<&'static str>,
    /// Physical parameter estimates (unidentifiable directions at nominal).
    pub theta: Vec<f64>,
    pub nominal: Vec<f64>,
    pub singular_values: Vec<f64>,
    pub rank: usize,
    pub condition_number: f64,
    pub residual_rms: f64,
    pub relative_residual: f64,
    pub rows: usize,
}

/// Least squares on the filtered momentum regression.
pub fn identify(
    records: &[Record],
    alpha: f64,
    smoothing: f64,
    decimate: usize,
    rank_tolerance: f64,
) -> anyhow::Result<Identification> {
    check_options(alpha, smoothing, decimate)?;
    let period = records[1].t - records[0].t;
    if period.is_nan() || period <= 0.0 {
        bail!(
            "the first two samples are not increasing in t ({} then {})",
            records[0].t,
            records[1].t
        );
    }
    let model = LegModel::a1_nominal(Leg::FR);
    let layout = friction_layout(&model, smoothing)?;
    let (a, y) = regression(records, &model, &layout, alpha, period, decimate)?;
    let rho0 = layout.to_relative(&layout.nominal);
    let rho0 = DVector::from_column_slice(rho0.as_slice());
    let fit = truncated_least_squares(&a, &y, &rho0, rank_tolerance)?;
    let residual = &y - &a * &fit.rho;
    let rows = a.nrows();
    Ok(Identification {
        names: (0..N).map(|i| layout.name(i)).collect(),
        theta: (0..N).map(|i| fit.rho[i] * layout.scale[i]).collect(),
        nominal: layout.nominal.iter().copied().collect(),
        singular_values: fit.singular_values,
        rank: fit.rank,
        condition_number: fit.condition_number,
        residual_rms: residual.norm() / (rows as f64).sqrt(),
        relative_residual: residual.norm() / y.norm(),
        rows,
    })
}

fn check_options(alpha: f64, smoothing: f64, decimate: usize) -> anyhow::Result<()> {
    if !(alpha.is_finite() && alpha > 0.0) {
        bail!("--alpha is {alpha}, expected a positive pole in 1/s");
    }
    if !(smoothing.is_finite() && smoothing > 0.0) {
        bail!("--smoothing is {smoothing}, expected a positive velocity in rad/s");
    }
    if decimate == 0 {
        bail!("--decimate is 0, expected at least 1");
    }
    Ok(())
}

/// The parameter layout of the tuned controller on `model` with friction estimated from
/// zero (its viscous and dry terms are what is identified), at `smoothing`.
fn friction_layout(model: &LegModel, smoothing: f64) -> anyhow::Result<Layout<N>> {
    let mut config = ControllerConfig::tuned();
    config.friction.smoothing = smoothing;
    config.friction.viscous = [0.0; 3];
    config.friction.coulomb = [0.0; 3];
    Layout::<N>::new(&config, model).context("parameter layout")
}

/// The stacked regression Y rho = y: three rows (one per joint) for every `decimate`-th
/// record after the first, through a first-order momentum filter with pole `alpha`.
fn regression(
    records: &[Record],
    model: &LegModel,
    layout: &Layout<N>,
    alpha: f64,
    period: f64,
    decimate: usize,
) -> anyhow::Result<(DMatrix<f64>, DVector<f64>)> {
    let bank = FilterBank {
        order: 1,
        alpha: Coefficients::List(vec![alpha]),
        beta: Coefficients::List(vec![alpha]),
        regressor_hold: InputHold::Foh,
    };
    let mut filters = MomentumFilters::<N>::new(&bank, period).context("momentum filter")?;
    let zero = Vec3::zeros();
    let mut rows_y: Vec<f64> = Vec::new();
    let mut rows_a: Vec<[f64; N]> = Vec::new();
    for (k, r) in records.iter().enumerate() {
        let phi_p = layout.phi_p(model, &r.q, &r.dq);
        let phi_h = layout.phi_h(model, &r.q, &r.dq);
        if k == 0 {
            filters.reset(&phi_p, &phi_h, &zero);
            continue;
        }
        // The torque recorded at k-1 acted over the period that ends at k.
        // The Psi rho product it returns is not needed here.
        let _ = filters.advance(
            &records[k - 1].tau,
            &phi_p,
            &phi_h,
            &zero,
            &nalgebra::SVector::zeros(),
        );
        if !k.is_multiple_of(decimate) {
            continue;
        }
        let y_reg = filters.regressor(0, &phi_p);
        let y = filters.output(0);
        for j in 0..3 {
            let mut row = [0.0; N];
            for (c, v) in row.iter_mut().enumerate() {
                *v = y_reg[(j, c)];
            }
            rows_a.push(row);
            rows_y.push(y[j]);
        }
    }
    let a = DMatrix::from_fn(rows_a.len(), N, |i, j| rows_a[i][j]);
    Ok((a, DVector::from_vec(rows_y)))
}

/// The least-squares solution of a rho = y nearest `rho0`: only the directions whose
/// singular value is above `rank_tolerance` times the largest move away from it.
struct Fit {
    rho: DVector<f64>,
    rank: usize,
    condition_number: f64,
    /// Largest first.
    singular_values: Vec<f64>,
}

fn truncated_least_squares(
    a: &DMatrix<f64>,
    y: &DVector<f64>,
    rho0: &DVector<f64>,
    rank_tolerance: f64,
) -> anyhow::Result<Fit> {
    let svd = a.clone().svd(true, true);
    let (u, v_t) = match (&svd.u, &svd.v_t) {
        (Some(u), Some(v)) => (u, v),
        _ => bail!("singular value decomposition failed"),
    };
    let largest = svd.singular_values.max();
    let residual0 = y - a * rho0;
    let mut delta = DVector::<f64>::zeros(N);
    let mut rank = 0;
    let mut smallest_kept = largest;
    for i in 0..svd.singular_values.len() {
        let s = svd.singular_values[i];
        if s > rank_tolerance * largest {
            let coef = u.column(i).dot(&residual0) / s;
            delta += coef * v_t.row(i).transpose();
            rank += 1;
            smallest_kept = smallest_kept.min(s);
        }
    }
    let mut singular_values: Vec<f64> = svd.singular_values.iter().copied().collect();
    singular_values.sort_by(|a, b| b.total_cmp(a));
    Ok(Fit {
        rho: rho0 + delta,
        rank,
        condition_number: largest / smallest_kept,
        singular_values,
    })
}

fn toml_list(v: &[f64]) -> String {
    format!(
        "[{}]",
        v.iter()
            .map(|x| format!("{x:.6e}"))
            .collect::<Vec<_>>()
            .join(", ")
    )
}

pub fn run(args: &Args) -> anyhow::Result<()> {
    let origin = args.data.display().to_string();
    let bytes = std::fs::read(&args.data).with_context(|| format!("reading {origin}"))?;
    let records = if bytes.starts_with(mcap::MAGIC) {
        read_recording_records(&args.data, &bytes, args.leg)?
    } else {
        let text = String::from_utf8(bytes)
            .with_context(|| format!("{origin} is neither an MCAP recording nor a text CSV"))?;
        read_csv(&text, &origin)?
    };
    let id = identify(
        &records,
        args.alpha,
        args.smoothing,
        args.decimate,
        args.rank_tolerance,
    )?;
    let n_rigid = 30;
    let viscous = &id.theta[n_rigid + 3..n_rigid + 6];
    let coulomb = &id.theta[n_rigid + 6..n_rigid + 9];
    let armature = &id.theta[n_rigid..n_rigid + 3];
    let mut out = String::new();
    out.push_str(&format!(
        "# a1leg identify {origin}: filtered momentum regression (alpha = {} 1/s), {} rows\n\
         # The [friction] table can be used as the controller's `friction` configuration.\n\n",
        args.alpha, id.rows
    ));
    out.push_str("[friction]\n");
    out.push_str(&format!(
        "viscous = {}\n",
        toml_list(&viscous.iter().map(|v| v.max(0.0)).collect::<Vec<_>>())
    ));
    out.push_str(&format!(
        "coulomb = {}\n",
        toml_list(&coulomb.iter().map(|v| v.max(0.0)).collect::<Vec<_>>())
    ));
    out.push_str(&format!("smoothing = {}\n\n", args.smoothing));
    out.push_str("[fit]\n");
    out.push_str(&format!("rows = {}\n", id.rows));
    out.push_str(&format!("rank = {}\n", id.rank));
    out.push_str(&format!("parameters = {N}\n"));
    out.push_str(&format!("condition_number = {:.6e}\n", id.condition_number));
    out.push_str(&format!("residual_rms_nms = {:.6e}\n", id.residual_rms));
    out.push_str(&format!(
        "relative_residual = {:.6e}\n",
        id.relative_residual
    ));
    out.push_str(&format!(
        "singular_values = {}\n",
        toml_list(&id.singular_values)
    ));
    out.push_str(&format!("armature = {}\n\n", toml_list(armature)));
    out.push_str("# Physical estimates; only their identifiable combinations are determined by the data.\n[parameters]\n");
    for ((name, v), nom) in id.names.iter().zip(&id.theta).zip(&id.nominal) {
        out.push_str(&format!(
            "\"{name}\" = {{ estimate = {v:.6e}, nominal = {nom:.6e} }}\n"
        ));
    }
    std::fs::write(&args.out, out).with_context(|| format!("writing {}", args.out.display()))?;
    eprintln!(
        "identified {} base combinations of {N} parameters from {} rows: condition number {:.3e}, relative residual {:.3e}",
        id.rank, id.rows, id.condition_number, id.relative_residual
    );
    eprintln!(
        "viscous {viscous:.4?} N m s/rad, dry {coulomb:.4?} N m, armature {armature:.4?} kg m^2"
    );
    Ok(())
}
