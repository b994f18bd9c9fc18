//! Simulator speed, printed as figures: `cargo bench --bench simulator`.
//!
//! Baseline: real time, i.e. the sonar at 5 Hz (200 ms per ping) with all other sensors at
//! their rates. Target: the whole mission at least 20x faster than real time on 2 cores.

use oislam::sim::mission::{MissionConfig, run_mission};
use oislam::sim::sonar::{AcousticScene, PingGeometry, SonarSynthesizer};
use oislam::sim::vehicle::{Vehicle, VehicleLimits};
use oislam::sim::{builtin_world, resolve_trajectory};
use rand::SeedableRng;
use rand_chacha::ChaCha8Rng;
use std::time::Instant;

fn median(mut v: Vec<f64>) -> f64 {
    v.sort_by(f64::total_cmp);
    v[v.len() / 2]
}

fn main() {
    let world = builtin_world("val-marina").expect("built-in");
    let mut trajectory = resolve_trajectory("fly-through-lr", &world, 0).expect("named");
    let config = MissionConfig::default();

    // One ping at a time along the route: 512 beams at 30 m.
    let scene = AcousticScene::of_mission(&world, &config.sonar);
    let synth = SonarSynthesizer::new(config.sonar, config.fire(), 1500.0);
    let mut vehicle = Vehicle::new(&trajectory, VehicleLimits::default());
    let mut rng = ChaCha8Rng::seed_from_u64(1);
    let mut per_ping = Vec::new();
    while !vehicle.finished() && per_ping.len() < 400 {
        for _ in 0..40 {
            vehicle.step(0.01);
        }
        let s = vehicle.state;
        let g = PingGeometry { pose: config.mounting.sonar_pose(&s.pose), depth_m: s.depth + 0.15, tilt_deg: 10.0 };
        let t = Instant::now();
        std::hint::black_box(synth.synthesize(&scene, &g, &mut rng));
        per_ping.push(t.elapsed().as_secs_f64() * 1e3);
    }
    let ping_ms = median(per_ping.clone());
    let p90 = {
        let mut v = per_ping;
        v.sort_by(f64::total_cmp);
        v[v.len() * 9 / 10]
    };

    // The whole mission (sensors, MAVLink and Oculus encoding included) over its first legs.
    trajectory.waypoints.truncate(7);
    let t = Instant::now();
    let mut last_ns = 0;
    let mut first_ns = None;
    let mut bytes = 0usize;
    run_mission(
        &world,
        &trajectory,
        &config,
        |a| {
            first_ns.get_or_insert(a.t_ns);
            last_ns = a.t_ns;
            bytes += a.bytes.len();
        },
        |_| {},
    );
    let wall = t.elapsed().as_secs_f64();
    let mission_s = (last_ns - first_ns.unwrap_or(0)) as f64 * 1e-9;

    println!("simulator benchmark (val-marina, fly-through-lr, 512 beams, 30 m, 5 Hz sonar)");
    println!(
        "  sonar synthesis     median {ping_ms:7.2} ms/ping   p90 {p90:7.2} ms   real-time budget 200 ms: {:6.1}x",
        200.0 / ping_ms
    );
    println!(
        "  whole mission       {mission_s:7.1} s simulated in {wall:6.2} s: {:6.1}x real time (target >= 20x), {:.0} MB produced",
        mission_s / wall,
        bytes as f64 / 1e6
    );
}
