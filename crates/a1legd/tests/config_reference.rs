//! Keeps the configuration reference (docs/configuration.md) in step with the configuration
//! types.
//!
//! The accepted keys are discovered through the public loader alone: a probe key written into
//! a table is refused with serde's "unknown field `probe`, expected one of ..." message, which
//! lists that table's fields; a field is itself a table when a probe written under it is
//! refused the same way. Its rows must name exactly the keys found, and every default
//! it states as a TOML value must load to the same configuration as leaving it out.

use a1legd_api::config::{Config, ConfigError};
use std::collections::{BTreeMap, BTreeSet};
use std::path::{Path, PathBuf};

mod common;
use common::repo_root;

const PROBE: &str = "zz_reference_probe";
const SECTION: &str = "# Configuration reference";
/// `[controller]` keys the loader handles itself instead of passing them to the controller's
/// schema: `preset` is taken out first; `period` and `reference` are refused (they come from
/// `realtime.period_us` and `[trajectory]`).
const CONTROLLER_EXTRA: &str = "controller.preset";
const CONTROLLER_REFUSED: [&str; 2] = ["controller.period", "controller.reference"];
/// Keys whose table form ignores unknown keys instead of refusing them: none may (a key that
/// starts accepting an unknown key below it shows up here).
const IGNORES_UNKNOWN_KEYS: [&str; 0] = [];

/// A file name that is never read: relative paths resolve against a folder that does not exist.
fn probe_path() -> &'static Path {
    Path::new("/nonexistent-a1legd-config/probe.toml")
}

/// A config text that sets dotted `key` to `value` (a TOML literal) with `[robot]` present.
fn text_with(key: &str, value: &str) -> String {
    if key.starts_with("robot.") {
        format!("{key} = {value}\n")
    } else {
        format!("robot = {{}}\n{key} = {value}\n")
    }
}

fn parse(text: &str) -> Result<Config, ConfigError> {
    Config::parse(text, probe_path())
}

/// The fields of the table at dotted `table` ("" = the file's root), or None if it is no table.
/// A key that accepts the probe is recorded in `lenient_found` and taken as a leaf.
fn fields_of(table: &str, lenient_found: &mut BTreeSet<String>) -> Option<Vec<String>> {
    let key = if table.is_empty() {
        PROBE.to_string()
    } else {
        format!("{table}.{PROBE}")
    };
    let reason = match parse(&text_with(&key, "1")) {
        Ok(_) => {
            lenient_found.insert(table.to_string());
            return None;
        }
        Err(ConfigError::Invalid { reason, .. }) => reason,
        Err(e) => panic!("probing `{key}`: unexpected error {e}"),
    };
    let marker = format!("unknown field `{PROBE}`");
    let rest = reason.split_once(&marker)?.1;
    if rest.contains("there are no fields") {
        return Some(Vec::new());
    }
    let list = rest
        .split_once("expected one of ")
        .or_else(|| rest.split_once("expected "))
        .unwrap_or_else(|| panic!("probing `{key}`: cannot read the field list in {reason:?}"))
        .1;
    // serde writes "`a`, `b`" or "`a` or `b`"; the loader may add "\nin `table`" after it.
    let list = list.lines().next().unwrap_or("").replace(" or ", ",");
    Some(
        list.split(',')
            .map(|f| f.trim().trim_matches('`').to_string())
            .filter(|f| !f.is_empty())
            .collect(),
    )
}

/// Every leaf key the loader accepts, dotted, found by probing tables recursively.
fn accepted_keys() -> BTreeSet<String> {
    fn walk(table: &str, out: &mut BTreeSet<String>, lenient: &mut BTreeSet<String>) {
        let fields = fields_of(table, lenient)
            .unwrap_or_else(|| panic!("`{table}` was expected to be a table of the config"));
        for f in fields {
            let key = if table.is_empty() {
                f
            } else {
                format!("{table}.{f}")
            };
            if fields_of(&key, lenient).is_some() {
                walk(&key, out, lenient);
            } else {
                out.insert(key);
            }
        }
    }
    let mut keys = BTreeSet::new();
    let mut lenient = BTreeSet::new();
    walk("", &mut keys, &mut lenient);
    let expected: BTreeSet<String> = IGNORES_UNKNOWN_KEYS.iter().map(|k| k.to_string()).collect();
    assert_eq!(
        lenient, expected,
        "keys that silently accept an unknown key below them (unknown keys must be refused)"
    );
    for refused in CONTROLLER_REFUSED {
        // Only leaf keys are collected; `reference` is a table, so drop its fields too.
        keys.retain(|k| k != refused && !k.starts_with(&format!("{refused}.")));
    }
    keys.insert(CONTROLLER_EXTRA.to_string());
    keys
}

/// One row of the reference: `| `key` | type | default | meaning |`.
#[derive(Debug)]
struct Row {
    key: String,
    kind: String,
    default: String,
    meaning: String,
}

fn readme_rows() -> Vec<Row> {
    let path = repo_root().join("docs/configuration.md");
    let text = std::fs::read_to_string(&path)
        .unwrap_or_else(|e| panic!("cannot read {}: {e}", path.display()));
    let start = text
        .find(SECTION)
        .unwrap_or_else(|| panic!("docs/configuration.md has no `{SECTION}` section"));
    let body = &text[start + SECTION.len()..];
    let body = body.find("\n# ").map_or(body, |end| &body[..end]);
    body.lines()
        .filter(|l| l.starts_with("| `"))
        .map(|line| {
            let cells = split_row(line);
            assert_eq!(
                cells.len(),
                4,
                "docs/configuration.md row {line:?}: expected 4 cells (key, type, default, meaning)"
            );
            let key = cells[0]
                .strip_prefix('`')
                .and_then(|k| k.strip_suffix('`'))
                .unwrap_or_else(|| {
                    panic!("docs/configuration.md row {line:?}: the key must be in backticks")
                });
            Row {
                key: key.to_string(),
                kind: cells[1].clone(),
                default: cells[2].clone(),
                meaning: cells[3].clone(),
            }
        })
        .collect()
}

/// Cells of a Markdown table row; `\|` inside a cell is a literal bar.
fn split_row(line: &str) -> Vec<String> {
    let inner = line.trim().trim_start_matches('|').trim_end_matches('|');
    let mut cells = vec![String::new()];
    let mut chars = inner.chars().peekable();
    while let Some(c) = chars.next() {
        match c {
            '\\' if chars.peek() == Some(&'|') => {
                chars.next();
                if let Some(cell) = cells.last_mut() {
                    cell.push('|');
                }
            }
            '|' => cells.push(String::new()),
            _ => {
                if let Some(cell) = cells.last_mut() {
                    cell.push(c);
                }
            }
        }
    }
    cells.into_iter().map(|c| c.trim().to_string()).collect()
}

#[test]
fn readme_documents_exactly_the_accepted_keys() {
    let accepted = accepted_keys();
    // The probe must see well-known keys, or it is not probing what it claims to.
    for known in ["robot.variant", "limits.torque", "controller.gains.lambda"] {
        assert!(
            accepted.contains(known),
            "probe missed `{known}`: {accepted:?}"
        );
    }
    let rows = readme_rows();
    let mut documented = BTreeSet::new();
    for row in &rows {
        assert!(
            documented.insert(row.key.clone()),
            "docs/configuration.md documents `{}` twice",
            row.key
        );
    }
    let undocumented: Vec<_> = accepted.difference(&documented).collect();
    let unknown: Vec<_> = documented.difference(&accepted).collect();
    assert!(
        undocumented.is_empty() && unknown.is_empty(),
        "docs/configuration.md `{SECTION}` is out of step with the config types:\n  \
         accepted but not documented: {undocumented:?}\n  \
         documented but not accepted: {unknown:?}"
    );
    for row in &rows {
        assert!(
            !row.kind.is_empty() && !row.default.is_empty() && !row.meaning.is_empty(),
            "docs/configuration.md row `{}` has an empty cell: {row:?}",
            row.key
        );
    }
}

#[test]
fn controller_period_and_reference_are_refused_in_the_file() {
    for (key, value) in [
        ("controller.period", "0.001"),
        ("controller.reference.offset", "[0.0, 0.0, -1.7]"),
    ] {
        match parse(&text_with(key, value)) {
            Err(ConfigError::Invalid { key: k, reason, .. }) => {
                assert!(key.starts_with(&k), "`{key}` refused under `{k}`");
                assert!(reason.contains("not settable"), "{reason}");
            }
            other => panic!("`{key}` must be refused, got {other:?}"),
        }
    }
}

/// The reference's default cell as a TOML literal, when it is one (`none`, prose: None).
fn default_literal(cell: &str) -> Option<&str> {
    cell.strip_prefix('`')?.strip_suffix('`')
}

#[test]
fn documented_defaults_are_what_the_loader_uses() {
    let baseline = format!(
        "{:?}",
        parse("robot = {}\n").expect("a config with only [robot] must load")
    );
    let mut checked = BTreeMap::new();
    for row in readme_rows() {
        let Some(value) = default_literal(&row.default) else {
            assert!(
                row.default.starts_with("none"),
                "docs/configuration.md `{}`: default {:?} is neither a `TOML value` nor none",
                row.key,
                row.default
            );
            continue;
        };
        let text = text_with(&row.key, value);
        let explicit = parse(&text).unwrap_or_else(|e| {
            panic!(
                "docs/configuration.md `{}`: the documented default {value} is refused: {e}",
                row.key
            )
        });
        assert_eq!(
            format!("{explicit:?}"),
            baseline,
            "docs/configuration.md `{}`: writing the documented default {value} changes the configuration, \
             so it is not the default",
            row.key
        );
        checked.insert(row.key, value.to_string());
    }
    // Defaults that must hold whatever else changes: the real robot's endpoint and the torque
    // ceiling the reference promises.
    for (key, value) in [
        ("robot.local", "\"0.0.0.0:8080\""),
        ("robot.address", "\"192.168.123.10:8007\""),
        ("controller.mode", "\"proposed\""),
    ] {
        assert_eq!(
            checked.get(key).map(String::as_str),
            Some(value),
            "docs/configuration.md default of `{key}`"
        );
    }
}

#[test]
fn documented_torque_ceiling_is_enforced() {
    assert!(parse(&text_with("limits.torque", "33.5")).is_ok());
    match parse(&text_with("limits.torque", "33.6")) {
        Err(ConfigError::Invalid { key, .. }) => assert_eq!(key, "limits.torque"),
        other => panic!("33.6 N m must be refused, got {other:?}"),
    }
    let row = readme_rows()
        .into_iter()
        .find(|r| r.key == "limits.torque")
        .expect("docs/configuration.md documents limits.torque");
    assert!(row.meaning.contains("33.5"), "{row:?}");
}

#[test]
fn every_shipped_config_is_valid() {
    let dir = repo_root().join("config");
    let mut files: Vec<PathBuf> = std::fs::read_dir(&dir)
        .unwrap_or_else(|e| panic!("cannot list {}: {e}", dir.display()))
        .filter_map(|entry| entry.ok().map(|e| e.path()))
        .filter(|p| p.extension().is_some_and(|x| x == "toml"))
        .collect();
    files.sort();
    assert!(
        files.len() >= 3,
        "expected default, robot and mujoco configs in {}",
        dir.display()
    );
    let failures: Vec<String> = files
        .iter()
        .filter_map(|f| Config::load(f).err().map(|e| e.to_string()))
        .collect();
    assert!(
        failures.is_empty(),
        "shipped configs refused:\n{failures:#?}"
    );
}

#[test]
fn a_misspelt_key_in_a_filter_spread_is_refused() {
    let err = parse(&text_with(
        "controller.filters.alpha",
        "{ spread = \"log\", min = 2.0, max = 60.0, mxa = 1.0 }",
    ))
    .expect_err("an unknown key in a spread table must be refused");
    assert_eq!(err.key(), Some("controller.filters.alpha"), "{err}");
}
