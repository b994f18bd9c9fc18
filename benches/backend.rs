//! The back end on the standard 2-D pose-graph sets: `cargo bench --bench backend [FILES...]`.
//! Prints initial and final error (GTSAM's `graph.error`, a prior on the first pose
//! included), iterations and solve time, one line per file, in a form that
//! `benches/compare_gtsam.py` reads to put GTSAM's numbers beside ours.

use oislam::slam::g2o;
use oislam::slam::{LmParams, NoiseModel};
use std::path::PathBuf;
use std::time::Instant;

fn main() {
    let args: Vec<String> = std::env::args().skip(1).filter(|a| !a.starts_with("--")).collect();
    let data = PathBuf::from(env!("CARGO_MANIFEST_DIR")).join("../shared/data/posegraph");
    let files: Vec<PathBuf> = if args.is_empty() {
        [
            "input_M3500_g2o.g2o",
            "M3500_P_toro.graph",
            "INTEL_P_toro.graph",
            "intel.g2o",
            "input_INTEL_g2o.g2o",
            "input_MITb_g2o.g2o",
            "CSAIL_P_toro.graph",
            "FR079_P_toro.graph",
        ]
        .iter()
        .map(|f| data.join(f))
        .collect()
    } else {
        args.iter().map(PathBuf::from).collect()
    };
    println!(
        "{:<24} {:>6} {:>6} {:>14} {:>14} {:>5} {:>10}",
        "file", "poses", "edges", "initial", "final", "iters", "time_ms"
    );
    for f in files {
        if !f.exists() {
            println!("SKIPPED: {} not found", f.display());
            continue;
        }
        let mut g = g2o::read(&f).expect("readable pose graph");
        let first = g.initial.at(0);
        g.graph.add_prior(0, first, NoiseModel::from_sigmas(1e-3, 1e-3, 1e-3));
        let edges = g.graph.factors.len() - 1;
        let t = Instant::now();
        let (_, report) = g.graph.optimize(&g.initial, &LmParams::default()).expect("solvable");
        let ms = t.elapsed().as_secs_f64() * 1e3;
        println!(
            "{:<24} {:>6} {:>6} {:>14.6} {:>14.6} {:>5} {:>10.1}",
            f.file_name().unwrap().to_string_lossy(),
            g.initial.len(),
            edges,
            report.initial_error,
            report.final_error,
            report.iterations,
            ms
        );
    }
}
