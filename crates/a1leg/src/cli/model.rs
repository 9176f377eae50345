//! `a1leg model`: evaluate the leg model at one state, or print its parameter vector.
//!
//! `a1leg model eval --urdf PATH --leg FR --q a,b,c --dq a,b,c --ddq a,b,c [--params FILE]`
//! prints JSON with `mass_matrix`, `gravity`, `coriolis` (C(q, dq) dq), `inverse_dynamics`,
//! `forward_dynamics` (ddq under zero torque), `kinetic_energy`, `potential_energy`,
//! `momentum`, `foot_position`, and in the paper's 21-parameter set `theta`, `phi_p`
//! (Phi_p(q, dq)), `phi_h`, `y_c` (Y_c(q, dq, dq, ddq)); matrices are arrays of rows.
//!
//! `a1leg model params --urdf PATH --leg FR --set paper7|full10` prints
//! `{"set": ..., "names": [...], "theta": [...], ...}`.
//!
//! `a1leg model display-urdf --urdf PATH --leg FR` prints the URDF the live view, the
//! recordings and RViz draw: the trunk and the leg, with visual geometry.
//!
//! Parameter file (`--params`): JSON `{"set": "paper7" | "full10", "theta": [21 or 30
//! numbers]}`, optionally with `"names"` (checked against the set's names, so a vector in the
//! wrong order is rejected); the output of `a1leg model params` is such a file. The parameters
//! replace the URDF's inertias; the paper's set gives each body a diagonal inertia about its
//! joint origin.

use anyhow::{Context, bail};
use leg_dynamics::{
    JointExtras, Leg, LegModel, N_FULL10, N_PAPER7, ThetaFull10, ThetaPaper7, Vec3,
};
use serde_json::{Value, json};
use std::path::{Path, PathBuf};

/// Subcommands of `a1leg model`.
#[derive(Debug, clap::Subcommand)]
pub enum Command {
    /// Evaluate dynamics, energies and the paper's regressors at one state (JSON).
    Eval(EvalArgs),
    /// Print the inertial parameter vector with names (JSON).
    Params(ParamsArgs),
    /// Print the display URDF: the trunk and the leg with visual geometry (for RViz).
    DisplayUrdf(ModelArgs),
}

/// Which leg, from which URDF.
#[derive(Debug, clap::Args)]
pub struct ModelArgs {
    /// URDF file (ours or Unitree's full A1); default: the built-in nominal A1.
    #[arg(long)]
    pub urdf: Option<PathBuf>,
    /// Leg: FR, FL, RR or RL (case-insensitive).
    #[arg(long, default_value = "FR")]
    pub leg: Leg,
}

/// Arguments of `a1leg model eval`.
#[derive(Debug, clap::Args)]
pub struct EvalArgs {
    #[command(flatten)]
    pub model: ModelArgs,
    /// Joint positions hip,thigh,calf in rad, e.g. 0,0.8,-1.5.
    #[arg(long, allow_hyphen_values = true)]
    pub q: String,
    /// Joint velocities in rad/s.
    #[arg(long, allow_hyphen_values = true, default_value = "0,0,0")]
    pub dq: String,
    /// Joint accelerations in rad/s^2.
    #[arg(long, allow_hyphen_values = true, default_value = "0,0,0")]
    pub ddq: String,
    /// Parameter file replacing the URDF's inertias: {"set": "paper7"|"full10", "theta": [...]}.
    #[arg(long)]
    pub params: Option<PathBuf>,
}

/// Parameter set of `a1leg model params`.
#[derive(Debug, Clone, Copy, PartialEq, Eq, clap::ValueEnum)]
pub enum ParamSet {
    /// The paper's 7 per body: m c (3), m, Ixx, Iyy, Izz about the joint origin.
    Paper7,
    /// Pinocchio's 10 per body: m, m c (3), Ixx, Ixy, Iyy, Ixz, Iyz, Izz about the joint origin.
    Full10,
}

/// Arguments of `a1leg model params`.
#[derive(Debug, clap::Args)]
pub struct ParamsArgs {
    #[command(flatten)]
    pub model: ModelArgs,
    /// Parameter set.
    #[arg(long, value_enum, default_value = "paper7")]
    pub set: ParamSet,
}

pub fn run(command: &Command) -> anyhow::Result<()> {
    let out = match command {
        Command::Eval(args) => eval(args)?,
        Command::Params(args) => params(args)?,
        Command::DisplayUrdf(args) => {
            print!("{}", display_urdf(args)?);
            return Ok(());
        }
    };
    println!("{}", serde_json::to_string_pretty(&out)?);
    Ok(())
}

fn display_urdf(args: &ModelArgs) -> anyhow::Result<String> {
    let text = match &args.urdf {
        None => leg_dynamics::A1_NOMINAL_URDF.to_string(),
        Some(path) => std::fs::read_to_string(path)
            .with_context(|| format!("cannot read {}", path.display()))?,
    };
    let source = args
        .urdf
        .as_ref()
        .map_or("the built-in URDF".to_string(), |p| p.display().to_string());
    a1legd_api::recording::robot_view::display_urdf(&text, args.leg)
        .with_context(|| format!("the {} leg from {source}", args.leg))
}

fn load(args: &ModelArgs) -> anyhow::Result<(LegModel, String)> {
    match &args.urdf {
        None => Ok((
            LegModel::a1_nominal(args.leg),
            "built-in a1_nominal.urdf".into(),
        )),
        Some(path) => {
            let model = LegModel::from_urdf_path(path, args.leg)
                .with_context(|| format!("loading leg {} from {}", args.leg, path.display()))?;
            Ok((model, path.display().to_string()))
        }
    }
}

/// Parses "a,b,c" into a joint vector; `what` names the option in errors.
fn parse_joint_vector(what: &str, text: &str) -> anyhow::Result<Vec3> {
    let parts: Vec<&str> = text.split(',').map(str::trim).collect();
    if parts.len() != 3 {
        bail!(
            "--{what}: found {} value(s) in `{text}`, expected 3 comma-separated numbers \
             (hip,thigh,calf), e.g. 0,0.8,-1.5",
            parts.len()
        );
    }
    let mut v = Vec3::zeros();
    for (i, p) in parts.iter().enumerate() {
        let x: f64 = p
            .parse()
            .map_err(|_| anyhow::anyhow!("--{what}: `{p}` is not a number (in `{text}`)"))?;
        if !x.is_finite() {
            bail!("--{what}: `{p}` is not a finite number (in `{text}`)");
        }
        v[i] = x;
    }
    Ok(v)
}

fn rows(m: &impl Fn(usize, usize) -> f64, r: usize, c: usize) -> Value {
    Value::from(
        (0..r)
            .map(|i| (0..c).map(|j| m(i, j)).collect::<Vec<_>>())
            .collect::<Vec<_>>(),
    )
}

fn matrix<const R: usize, const C: usize>(m: &nalgebra::SMatrix<f64, R, C>) -> Value {
    rows(&|i, j| m[(i, j)], R, C)
}

fn vector<const N: usize>(v: &nalgebra::SVector<f64, N>) -> Value {
    Value::from(v.iter().copied().collect::<Vec<_>>())
}

/// Applies a `--params` file to the model.
fn apply_params(model: &LegModel, path: &Path) -> anyhow::Result<(LegModel, &'static str)> {
    let text = std::fs::read_to_string(path)
        .with_context(|| format!("reading parameter file {}", path.display()))?;
    let doc: Value = serde_json::from_str(&text)
        .with_context(|| format!("parameter file {} is not valid JSON", path.display()))?;
    let ctx = || format!("parameter file {}", path.display());
    let set = doc.get("set").and_then(Value::as_str).with_context(|| {
        format!(
            "{}: missing \"set\": expected \"paper7\" or \"full10\"",
            ctx()
        )
    })?;
    let (expected_len, names): (usize, Vec<&str>) = match set {
        "paper7" => (N_PAPER7, LegModel::paper7_names().to_vec()),
        "full10" => (N_FULL10, LegModel::full10_names().to_vec()),
        other => bail!(
            "{}: \"set\" is \"{other}\", expected \"paper7\" or \"full10\"",
            ctx()
        ),
    };
    let theta = doc
        .get("theta")
        .and_then(Value::as_array)
        .with_context(|| format!("{}: missing \"theta\" array", ctx()))?;
    if theta.len() != expected_len {
        bail!(
            "{}: \"theta\" has {} numbers, expected {expected_len} for set {set}",
            ctx(),
            theta.len()
        );
    }
    let mut values = Vec::with_capacity(expected_len);
    for (k, v) in theta.iter().enumerate() {
        match v.as_f64() {
            Some(x) if x.is_finite() => values.push(x),
            _ => bail!(
                "{}: theta[{k}] ({}) is {v}, expected a finite number",
                ctx(),
                names[k]
            ),
        }
    }
    if let Some(given) = doc.get("names") {
        let given: Vec<&str> = given
            .as_array()
            .map(|a| a.iter().filter_map(Value::as_str).collect())
            .unwrap_or_default();
        if given != names {
            bail!(
                "{}: \"names\" do not match the {set} order {names:?}",
                ctx()
            );
        }
    }
    let (model, set) = if set == "paper7" {
        let theta = ThetaPaper7::from_column_slice(&values);
        (model.with_params_paper7(&theta), "paper7")
    } else {
        let theta = ThetaFull10::from_column_slice(&values);
        (model.with_params_full10(&theta), "full10")
    };
    let model = model.with_context(|| format!("{}: parameters are not physical", ctx()))?;
    Ok((model, set))
}

fn eval(args: &EvalArgs) -> anyhow::Result<Value> {
    let q = parse_joint_vector("q", &args.q)?;
    let dq = parse_joint_vector("dq", &args.dq)?;
    let ddq = parse_joint_vector("ddq", &args.ddq)?;
    let (mut model, urdf) = load(&args.model)?;
    let mut source = "urdf";
    if let Some(path) = &args.params {
        (model, source) = apply_params(&model, path)?;
    }
    let mass = model.mass_matrix(&q);
    Ok(json!({
        "leg": model.leg().to_string(),
        "urdf": urdf,
        "params_source": source,
        "q": vector(&q),
        "dq": vector(&dq),
        "ddq": vector(&ddq),
        "mass_matrix": matrix(&mass),
        "gravity": vector(&model.gravity(&q)),
        "coriolis": vector(&model.coriolis_times(&q, &dq, &dq)),
        "inverse_dynamics": vector(&model.inverse_dynamics(&q, &dq, &ddq)),
        "forward_dynamics": vector(&model.forward_dynamics(&q, &dq, &Vec3::zeros(), &JointExtras::NONE)),
        "kinetic_energy": model.kinetic_energy(&q, &dq),
        "potential_energy": model.potential_energy(&q),
        "momentum": vector(&(mass * dq)),
        "foot_position": vector(&model.foot_position(&q)),
        "param_names": LegModel::paper7_names().to_vec(),
        "theta": vector(&model.params_paper7()),
        "phi_p": matrix(&model.phi_p_paper7(&q, &dq)),
        "phi_h": matrix(&model.phi_h_paper7(&q, &dq)),
        "y_c": matrix(&model.y_c_paper7(&q, &dq, &dq, &ddq)),
    }))
}

fn params(args: &ParamsArgs) -> anyhow::Result<Value> {
    let (model, urdf) = load(&args.model)?;
    let (set, names, theta) = match args.set {
        ParamSet::Paper7 => (
            "paper7",
            LegModel::paper7_names().to_vec(),
            model.params_paper7().iter().copied().collect::<Vec<_>>(),
        ),
        ParamSet::Full10 => (
            "full10",
            LegModel::full10_names().to_vec(),
            model.params_full10().iter().copied().collect::<Vec<_>>(),
        ),
    };
    Ok(json!({
        "set": set,
        "leg": model.leg().to_string(),
        "urdf": urdf,
        "names": names,
        "theta": theta,
    }))
}
