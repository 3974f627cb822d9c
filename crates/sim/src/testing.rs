//! Helpers for the workspace's tests and benches.

/// `path` (relative to the repo root) as an absolute path, found at run time from the
/// `CARGO_MANIFEST_DIR` cargo sets for tests and benches (every crate sits two levels below
/// the root). NOTE: not the compile-time value: a shared `CARGO_TARGET_DIR` may hold a test
/// binary built from another clone, whose baked-in paths would point there.
pub fn repo_path(path: &str) -> String {
    let manifest = std::env::var("CARGO_MANIFEST_DIR").unwrap_or_else(|_| env!("CARGO_MANIFEST_DIR").to_string());
    format!("{manifest}/../../{path}")
}
