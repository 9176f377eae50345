//! `[controller]`: an `adaptive::ControllerConfig` written as overrides of a preset.

use super::context::{ConfigError, Cx};
use adaptive::ControllerConfig;
use adaptive::reference::HarmonicReference;

fn merge(base: &mut toml::Table, over: &toml::Table) {
    for (k, v) in over {
        match (base.get_mut(k), v) {
            (Some(toml::Value::Table(b)), toml::Value::Table(o)) => merge(b, o),
            _ => {
                base.insert(k.clone(), v.clone());
            }
        }
    }
}

fn lookup<'a>(t: &'a toml::Table, dotted: &str) -> Option<&'a toml::Value> {
    let mut parts = dotted.split('.');
    let mut v = t.get(parts.next()?)?;
    for p in parts {
        v = v.as_table()?.get(p)?;
    }
    Some(v)
}

/// `[controller]`: the user's overrides on top of the preset, checked against the controller's
/// schema and its own validation; the period and the reference come from the other sections.
pub(super) fn controller_config(
    user: &toml::Table,
    trajectory: &HarmonicReference,
    period: f64,
    cx: &Cx,
) -> Result<ControllerConfig, ConfigError> {
    let mut user = user.clone();
    let preset = match user.remove("preset") {
        None => ControllerConfig::tuned(),
        Some(toml::Value::String(s)) if s == "tuned" => ControllerConfig::tuned(),
        Some(toml::Value::String(s)) if s == "paper" => ControllerConfig::paper(),
        Some(v) => {
            return Err(cx.err("controller.preset", v, "expected \"tuned\" or \"paper\""));
        }
    };
    for (key, why) in [
        ("reference", "the reference path is [trajectory]"),
        ("period", "the period is realtime.period_us"),
    ] {
        if let Some(v) = user.get(key) {
            return Err(cx.err(
                &format!("controller.{key}"),
                v,
                format!("not settable here: {why}"),
            ));
        }
    }
    let mut merged = toml::Table::try_from(&preset).map_err(|e| {
        cx.err(
            "controller",
            "(preset)",
            format!("cannot represent the preset: {e}"),
        )
    })?;
    merge(&mut merged, &user);
    let mut cfg: ControllerConfig =
        serde_path_to_error::deserialize(toml::Value::Table(merged.clone())).map_err(|e| {
            let path = e.path().to_string();
            let value =
                lookup(&merged, &path).map_or_else(|| "(missing)".into(), |v| v.to_string());
            cx.err(&format!("controller.{path}"), value, e.inner().to_string())
        })?;
    cfg.reference = *trajectory;
    cfg.period = period;
    cfg.validate().map_err(|e| match &e {
        adaptive::ConfigError::Invalid { key, reason }
        | adaptive::ConfigError::Incompatible { key, reason } => {
            let value = lookup(&merged, key).map_or_else(|| "(derived)".into(), |v| v.to_string());
            cx.err(&format!("controller.{key}"), value, reason.clone())
        }
    })?;
    Ok(cfg)
}
