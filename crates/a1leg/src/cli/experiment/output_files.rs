//! The experiment's tables and metrics files.

use anyhow::Context;
use std::path::Path;

/// Writes `value` as pretty JSON with a final newline.
pub(super) fn write_json(path: &Path, value: &serde_json::Value) -> anyhow::Result<()> {
    std::fs::write(path, serde_json::to_string_pretty(value)? + "\n")
        .with_context(|| format!("writing {}", path.display()))
}

/// Writes DIR/STEM.json and DIR/STEM.md, and shows the markdown on stderr.
pub(super) fn write_table(
    dir: &Path,
    stem: &str,
    table: &serde_json::Value,
    markdown: &str,
) -> anyhow::Result<()> {
    write_json(&dir.join(format!("{stem}.json")), table)?;
    let path = dir.join(format!("{stem}.md"));
    std::fs::write(&path, markdown).with_context(|| format!("writing {}", path.display()))?;
    eprint!("{markdown}");
    Ok(())
}
