//! Helpers shared by the integration tests.
#![allow(dead_code)]

use std::path::PathBuf;

/// `shared/data/<rel>` beside the checkout (or under `$OISLAM_SHARED_DATA`), or `None` with a
/// note that the calling test is skipped: a fresh clone without the data still passes.
pub fn shared_data(rel: &str) -> Option<PathBuf> {
    let base = std::env::var_os("OISLAM_SHARED_DATA")
        .map(PathBuf::from)
        .unwrap_or_else(|| PathBuf::from(env!("CARGO_MANIFEST_DIR")).join("../shared/data"));
    let p = base.join(rel);
    if p.exists() {
        Some(p)
    } else {
        eprintln!("SKIPPED: {} not found (shared data absent)", p.display());
        None
    }
}
