//! The back end against GTSAM on the standard 2-D pose-graph sets: the same final error
//! (GTSAM's `graph.error`, with the same prior on the first pose). GTSAM runs live through
//! `benches/compare_gtsam.py` when the `gtsam` Python package is importable; its numbers are
//! also pinned here (GTSAM 4.3.0 LM, from `python3 benches/compare_gtsam.py`) so that a
//! machine without it still checks the answer.

mod common;

use oislam::slam::g2o;
use oislam::slam::{LmParams, NoiseModel};
use std::process::Command;

const GTSAM_LM_FINAL_ERROR: [(&str, f64); 5] = [
    ("input_M3500_g2o.g2o", 68.957439),
    ("M3500_P_toro.graph", 1767.382382),
    ("intel.g2o", 22.502117),
    ("CSAIL_P_toro.graph", 19.564069),
    ("FR079_P_toro.graph", 18.785887),
];

fn ours(path: &std::path::Path) -> f64 {
    let mut g = g2o::read(path).unwrap();
    let first = g.initial.at(0);
    g.graph.add_prior(0, first, NoiseModel::from_sigmas(1e-3, 1e-3, 1e-3));
    g.graph.optimize(&g.initial, &LmParams::default()).unwrap().1.final_error
}

fn gtsam_live(path: &std::path::Path) -> Option<f64> {
    let script = concat!(env!("CARGO_MANIFEST_DIR"), "/benches");
    let out = Command::new("python3")
        .args(["-c", &format!("import sys; sys.argv=['x']; sys.path.insert(0, '{script}'); import compare_gtsam as c; print(c.gtsam_lm(sys.stdin.readline().strip())[0])")])
        .stdin(std::process::Stdio::piped())
        .stdout(std::process::Stdio::piped())
        .stderr(std::process::Stdio::null())
        .spawn()
        .ok()
        .and_then(|mut child| {
            use std::io::Write;
            child.stdin.take()?.write_all(format!("{}\n", path.display()).as_bytes()).ok()?;
            child.wait_with_output().ok()
        })?;
    if !out.status.success() {
        return None;
    }
    String::from_utf8(out.stdout).ok()?.trim().parse().ok()
}

#[test]
fn final_errors_match_gtsam() {
    let mut live = 0;
    for (file, pinned) in GTSAM_LM_FINAL_ERROR {
        let Some(path) = common::shared_data(&format!("posegraph/{file}")) else { return };
        let mine = ours(&path);
        assert!((mine - pinned).abs() < 1e-5 * pinned, "{file}: {mine} vs GTSAM {pinned}");
        if let Some(theirs) = gtsam_live(&path) {
            live += 1;
            assert!((mine - theirs).abs() < 1e-5 * theirs, "{file}: {mine} vs live GTSAM {theirs}");
        }
    }
    if live == 0 {
        eprintln!("SKIPPED the live GTSAM comparison: python3 cannot import gtsam (pinned values checked)");
    }
}
