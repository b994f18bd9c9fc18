//! The incremental back end as GTSAM's iSAM2 is measured: `cargo bench --bench incremental
//! [FILES...]` (default `city10000.g2o` and `w10000.graph` of `../shared/data/posegraph/`). One
//! step per pose in key order, each edge added with its later pose, the new pose's guess its
//! predecessor's estimate composed with the edge between them, a prior on the first pose
//! (sigmas 1e-3, as `benches/compare_gtsam.py` gives GTSAM). Prints the step's mean, p99 and
//! worst, the total wall and CPU time (both threads), the error at the last step and after the
//! last batch solve is taken, and the batch optimum (Levenberg-Marquardt from the file's
//! guess), one line per file, in a form that `benches/compare_gtsam.py --incremental` reads.
//! `--window N` and `--batch-every M` set the smoother's steps, `--reach R` the neighbours freed
//! around a loop closure's far end (`--hold`: none, the far end held), `--batch-iterations K` the
//! batch solve's iterations at most.

use oislam::geometry::Pose2;
use oislam::slam::g2o;
use oislam::slam::smoother::{FixedLagSmoother, SmootherConfig};
use oislam::slam::{Factor, LmParams, NoiseModel, PriorFactor, RobustKernel};
use std::path::PathBuf;
use std::time::Instant;

/// User and system CPU seconds of this process, all threads (Linux's /proc/self/stat).
fn cpu_seconds() -> Option<f64> {
    let stat = std::fs::read_to_string("/proc/self/stat").ok()?;
    let fields: Vec<&str> = stat.rsplit_once(')')?.1.split_whitespace().collect();
    let ticks: f64 = fields.get(11)?.parse::<f64>().ok()? + fields.get(12)?.parse::<f64>().ok()?;
    Some(ticks / 100.0)
}

fn percentile(sorted: &[f64], p: f64) -> f64 {
    sorted[((sorted.len() - 1) as f64 * p).round() as usize]
}

fn main() {
    let all: Vec<String> = std::env::args().skip(1).collect();
    let option = |name: &str| all.iter().position(|a| a == name).and_then(|i| all.get(i + 1)?.parse::<usize>().ok());
    let args: Vec<String> = all
        .iter()
        .enumerate()
        .filter(|(i, a)| {
            !a.starts_with("--")
                && (*i == 0
                    || !matches!(
                        all[i - 1].as_str(),
                        "--window" | "--batch-every" | "--batch-iterations" | "--reach" | "--reach-budget"
                    ))
        })
        .map(|(_, a)| a.clone())
        .collect();
    let data = PathBuf::from(env!("CARGO_MANIFEST_DIR")).join("../shared/data/posegraph");
    let files: Vec<PathBuf> = if args.is_empty() {
        ["city10000.g2o", "w10000.graph"].iter().map(|f| data.join(f)).collect()
    } else {
        args.iter().map(PathBuf::from).collect()
    };
    let defaults = SmootherConfig::default();
    let config = SmootherConfig {
        window: option("--window").unwrap_or(defaults.window),
        batch_every: option("--batch-every").unwrap_or(defaults.batch_every),
        reach: match all.iter().any(|a| a == "--hold") {
            true => None,
            false => option("--reach").or(defaults.reach),
        },
        reach_budget: option("--reach-budget").unwrap_or(defaults.reach_budget),
        ..defaults
    };
    println!(
        "smoother: window {} steps, batch every {} steps, far ends {}",
        config.window,
        config.batch_every,
        config.reach.map_or("held".into(), |r| format!("freed with {r} neighbours each side"))
    );
    println!(
        "{:<16} {:>6} {:>6} {:>8} {:>8} {:>8} {:>8} {:>8} {:>12} {:>12} {:>12}",
        "file", "poses", "edges", "mean_ms", "p99_ms", "max_ms", "total_s", "cpu_s", "last_step", "finished", "batch"
    );
    for f in files {
        if !f.exists() {
            println!("SKIPPED: {} not found", f.display());
            continue;
        }
        let file = g2o::read(&f).expect("readable pose graph");
        let n = file.initial.len();
        // Each edge with its later pose.
        let mut by_step: Vec<Vec<Factor>> = vec![Vec::new(); n];
        by_step[0].push(Factor::Prior(PriorFactor {
            key: 0,
            prior: file.initial.at(0),
            noise: NoiseModel::from_sigmas(1e-3, 1e-3, 1e-3),
            kernel: RobustKernel::None,
        }));
        for factor in &file.graph.factors {
            let (poses, _) = factor.variables();
            let later = poses.into_iter().flatten().max().expect("an edge has poses");
            by_step[later].push(*factor);
        }
        let batch_params =
            LmParams { max_iterations: option("--batch-iterations").unwrap_or(100), ..LmParams::default() };
        let mut smoother = FixedLagSmoother::new(config, batch_params);
        let mut steps_ms = Vec::with_capacity(n);
        let (cpu0, wall0) = (cpu_seconds(), Instant::now());
        for (k, factors) in by_step.iter().enumerate() {
            let guess = guess(k, factors, smoother.values().poses.as_slice()).unwrap_or(file.initial.at(k));
            let t = Instant::now();
            smoother.update(&[guess], &[], factors).expect("solvable step");
            steps_ms.push(t.elapsed().as_secs_f64() * 1e3);
        }
        let total_s = wall0.elapsed().as_secs_f64();
        let mut graph = oislam::slam::PoseGraph::new();
        graph.factors = smoother.factors().to_vec();
        let last_step = graph.error(smoother.values());
        smoother.finish().expect("solvable batch");
        let cpu_s = cpu_seconds().zip(cpu0).map_or(f64::NAN, |(a, b)| a - b);
        let finished = graph.error(smoother.values());
        let (_, batch) = graph.optimize(&file.initial, &LmParams::default()).expect("solvable");
        let mean = steps_ms.iter().sum::<f64>() / n as f64;
        steps_ms.sort_by(f64::total_cmp);
        println!(
            "{:<16} {:>6} {:>6} {:>8.3} {:>8.2} {:>8.1} {:>8.2} {:>8.2} {:>12.4} {:>12.4} {:>12.4}",
            f.file_name().unwrap().to_string_lossy(),
            n,
            file.graph.factors.len(),
            mean,
            percentile(&steps_ms, 0.99),
            steps_ms[n - 1],
            total_s,
            cpu_s,
            last_step,
            finished,
            batch.final_error
        );
    }
}

/// The new pose `k` from an earlier pose's estimate and the edge between them (the predecessor's
/// where there is one).
fn guess(k: usize, factors: &[Factor], estimate: &[Pose2]) -> Option<Pose2> {
    let from = |f: &Factor| match *f {
        Factor::Between(b) if b.key2 == k && b.key1 < k => Some((b.key1, estimate[b.key1].compose(&b.measured))),
        Factor::Between(b) if b.key1 == k && b.key2 < k => {
            Some((b.key2, estimate[b.key2].compose(&b.measured.inverse())))
        }
        _ => None,
    };
    let candidates: Vec<(usize, Pose2)> = factors.iter().filter_map(from).collect();
    candidates.iter().max_by_key(|(j, _)| *j).map(|(_, p)| *p)
}
