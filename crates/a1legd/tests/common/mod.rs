//! Helpers shared by the a1legd integration tests.
// Each test binary compiles this module and uses a part of it.
#![allow(dead_code)]

use std::path::{Path, PathBuf};

/// The repository's root (crates/a1legd sits two levels below it).
pub fn repo_root() -> PathBuf {
    Path::new(env!("CARGO_MANIFEST_DIR"))
        .ancestors()
        .nth(2)
        .expect("crates/a1legd sits two levels below the repository root")
        .to_path_buf()
}
