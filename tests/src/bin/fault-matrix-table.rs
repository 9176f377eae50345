//! Prints the fault matrix's rows (written by `tests/tests/fault_matrix.rs`, one JSON file per
//! test) as docs/safety.md's Markdown table.

use std::path::PathBuf;

fn main() -> std::process::ExitCode {
    let dir = std::env::args_os()
        .nth(1)
        .map(PathBuf::from)
        .unwrap_or_else(|| {
            PathBuf::from(concat!(
                env!("CARGO_MANIFEST_DIR"),
                "/../target/tmp/fault-matrix"
            ))
        });
    let entries = match std::fs::read_dir(&dir) {
        Ok(e) => e,
        Err(e) => {
            eprintln!(
                "error: cannot read {}: {e} (run scripts/fault-matrix)",
                dir.display()
            );
            return std::process::ExitCode::from(2);
        }
    };
    let mut rows: Vec<serde_json::Value> = Vec::new();
    for entry in entries.filter_map(Result::ok) {
        let path = entry.path();
        if path.extension().is_none_or(|e| e != "json") {
            continue;
        }
        let parsed = std::fs::read_to_string(&path)
            .map_err(|e| e.to_string())
            .and_then(|t| serde_json::from_str(&t).map_err(|e| e.to_string()));
        match parsed {
            Ok(v) => rows.push(v),
            Err(e) => {
                eprintln!("error: {}: {e}", path.display());
                return std::process::ExitCode::from(2);
            }
        }
    }
    rows.sort_by_key(|r| (r["group"].as_u64().unwrap_or(0), r["test"].to_string()));
    println!("| Fault | State reached | Largest implied torque | To damping | Recording | Test |");
    println!("|---|---|---|---|---|---|");
    for r in &rows {
        let damping = r["to_damping_ms"]
            .as_f64()
            .map_or("—".to_string(), |m| format!("{m:.1} ms"));
        println!(
            "| {} | {} | {:.2} N m | {} | {} | `{}` |",
            r["fault"].as_str().unwrap_or("?"),
            r["reached"].as_str().unwrap_or("?"),
            r["peak_implied_nm"].as_f64().unwrap_or(f64::NAN),
            damping,
            r["recording"].as_str().unwrap_or("?"),
            r["test"].as_str().unwrap_or("?"),
        );
    }
    std::process::ExitCode::SUCCESS
}
