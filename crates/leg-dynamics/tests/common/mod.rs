//! Helpers shared by the integration tests.

#![allow(dead_code)]

use std::path::PathBuf;

/// Workspace root (two levels above this crate).
pub fn workspace_root() -> PathBuf {
    PathBuf::from(env!("CARGO_MANIFEST_DIR")).join("../..")
}

/// The project venv: `A1_VENV`, else `<workspace root>/.venv`. Panics with instructions if it
/// is missing (tests that need it never skip silently).
pub fn venv() -> PathBuf {
    let dir = std::env::var_os("A1_VENV")
        .map(PathBuf::from)
        .unwrap_or_else(|| workspace_root().join(".venv"));
    // Canonical, because Python finds its venv lexically from the interpreter's path.
    std::fs::canonicalize(&dir)
        .ok()
        .filter(|d| d.join("bin/python").exists())
        .unwrap_or_else(|| {
            panic!(
                "Python venv not found at {} (set A1_VENV or run scripts/setup-venv)",
                dir.display()
            )
        })
}

/// Unitree's full A1 URDF as shipped by example-robot-data in the venv.
pub fn example_robot_data_a1() -> PathBuf {
    let lib = venv().join("lib");
    let entries =
        std::fs::read_dir(&lib).unwrap_or_else(|e| panic!("cannot list {}: {e}", lib.display()));
    for e in entries.flatten() {
        let p = e.path().join(
            "site-packages/cmeel.prefix/share/example-robot-data/robots/a1_description/urdf/a1.urdf",
        );
        if p.exists() {
            return p;
        }
    }
    panic!(
        "example-robot-data's a1.urdf not found under {} (run scripts/setup-venv)",
        lib.display()
    );
}
