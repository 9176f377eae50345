//! Helpers shared by the a1leg integration tests.

use std::path::PathBuf;

/// The repository's root (this crate sits at crates/a1leg).
pub fn repo_root() -> PathBuf {
    PathBuf::from(concat!(env!("CARGO_MANIFEST_DIR"), "/../.."))
}
