//! SLAM front-end speed, printed as figures: `cargo bench --bench slam`.
//! CFAR + projection of one 512-beam ping at 30 m (target <= 2 ms median), on pings the
//! simulator synthesises along `fly-through-lr`.

use oislam::sim::mission::MissionConfig;
use oislam::sim::sonar::{AcousticScene, PingGeometry, SonarSynthesizer};
use oislam::sim::vehicle::{Vehicle, VehicleLimits};
use oislam::sim::{builtin_world, resolve_trajectory};
use oislam::slam::cfar::Cfar;
use oislam::slam::driver::SlamConfig;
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
}
