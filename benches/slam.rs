//! SLAM speed, printed as figures: `cargo bench --bench slam`.
//! - CFAR + projection of one 512-beam ping at 30 m (target <= 2 ms median), on pings the
//!   simulator synthesises along `fly-through-lr`;
//! - one whole keyframe step (CFAR, projection, SSM, optimisation, NSSM and PCM) as the graph
//!   grows past 1,500 keyframes (target <= 20 ms median), on 14 laps of `val-loop` simulated in
//!   process (about four minutes on two cores).

use oislam::sim::mission::{MissionConfig, run_mission};
use oislam::sim::sonar::{AcousticScene, PingGeometry, SonarSynthesizer};
use oislam::sim::vehicle::{Vehicle, VehicleLimits};
use oislam::sim::{builtin_world, resolve_trajectory};
use oislam::slam::cfar::Cfar;
use oislam::slam::driver::SlamConfig;
use oislam::slam::offline::Feeder;
use oislam::slam::projection::Projector;
use rand::SeedableRng;
use rand_chacha::ChaCha8Rng;
use std::time::Instant;

fn main() {
    let world = builtin_world("val-marina").expect("built-in");
    let trajectory = resolve_trajectory("fly-through-lr", &world, 0).expect("named");
    let config = MissionConfig::default();
    let scene = AcousticScene::of_mission(&world, &config.sonar);
    let synth = SonarSynthesizer::new(config.sonar, config.fire(), 1500.0);
    let slam = SlamConfig::default();
    let (cfar, projector) = (Cfar::new(slam.cfar), Projector::new(slam.projection));
    let mut vehicle = Vehicle::new(&trajectory, VehicleLimits::default());
    let mut rng = ChaCha8Rng::seed_from_u64(1);
    let (mut times, mut points, mut cfar_only) = (Vec::new(), 0usize, Vec::new());
    while !vehicle.finished() && times.len() < 300 {
        for _ in 0..100 {
            vehicle.step(0.01);
        }
        let s = vehicle.state;
        let g = PingGeometry { pose: config.mounting.sonar_pose(&s.pose), depth_m: s.depth + 0.15, tilt_deg: 10.0 };
        let img = synth.synthesize(&scene, &g, &mut rng);
        let t = Instant::now();
        let det = cfar.detect(&img);
        let c = t.elapsed().as_secs_f64();
        let pts = projector.project(&img, &det);
        times.push(t.elapsed().as_secs_f64() * 1e3);
        cfar_only.push(c * 1e3);
        points += pts.len();
    }
    let median = |mut v: Vec<f64>| {
        v.sort_by(f64::total_cmp);
        v[v.len() / 2]
    };
    let n = times.len();
    println!("slam front-end benchmark ({n} pings, 512 beams x 375 rows, val-marina fly-through-lr)");
    println!(
        "  CFAR + projection   median {:6.3} ms/ping (CFAR alone {:6.3} ms)   target <= 2 ms: {:5.1}x margin   {:.0} points/ping",
        median(times.clone()),
        median(cfar_only),
        2.0 / median(times),
        points as f64 / n as f64
    );
    keyframe_steps();
}

fn keyframe_steps() {
    let world = builtin_world("val-loop").expect("built-in");
    let mut trajectory = resolve_trajectory("long-distance", &world, 0).expect("named");
    trajectory.loops = 14;
    let mut feeder = Feeder::new(SlamConfig::default(), Box::new(oislam::clock::NoClock));
    let mut steps: Vec<(usize, f64)> = Vec::new();
    run_mission(
        &world,
        &trajectory,
        &MissionConfig::default(),
        |a| {
            let t = Instant::now();
            let made = feeder.feed(a.stream, a.t_ns, &a.bytes);
            let ms = t.elapsed().as_secs_f64() * 1e3;
            if let Some(&k) = made.keyframes.last() {
                steps.push((k, ms));
            }
        },
        |_| {},
    );
    let band = |lo: usize, hi: usize| {
        let mut v: Vec<f64> = steps.iter().filter(|(k, _)| (lo..hi).contains(k)).map(|s| s.1).collect();
        v.sort_by(f64::total_cmp);
        if v.is_empty() { (0, f64::NAN, f64::NAN) } else { (v.len(), v[v.len() / 2], v[v.len() * 9 / 10]) }
    };
    println!("keyframe step ({} keyframes over {} laps of val-loop)", steps.len(), trajectory.loops);
    for (lo, hi) in [(0, 100), (500, 600), (1000, 1100), (1500, 1600), (1800, 1900)] {
        let (n, med, p90) = band(lo, hi);
        if n > 0 {
            println!(
                "  keyframes {lo:>4}..{hi:<4}  median {med:6.2} ms  p90 {p90:6.2} ms   target <= 20 ms: {:5.1}x margin",
                20.0 / med
            );
        }
    }
}
