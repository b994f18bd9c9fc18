//! The overhead-image factor step per keyframe, printed as figures: `cargo bench --bench
//! overhead`. Keyframes of `fly-through-lr` in val-marina (simulated in process, SLAM without
//! aiding), each queried against the mission's own mask at its estimate, with each
//! registration: carve, (network, synthetic outline,) outline, ICP and overlap; median and p90,
//! the rate against the 100 Hz target, and each stage's share.

use oislam::clock::{MonotonicClock, NoClock};
use oislam::geometry::Pose2;
use oislam::overhead::{OverheadAiding, OverheadConfig, OverheadMap, OverheadQuery, OverheadSource, RegistrationKind};
use oislam::sim::mission::{MissionConfig, run_mission};
use oislam::sim::overhead::{CameraModel, render_overhead};
use oislam::sim::{builtin_world, resolve_trajectory};
use oislam::slam::driver::SlamConfig;
use oislam::slam::offline::Feeder;
use std::collections::BTreeMap;
use std::sync::Arc;
use std::time::Instant;

fn main() {
    let world = builtin_world("val-marina").expect("built-in");
    let trajectory = resolve_trajectory("fly-through-lr", &world, 0).expect("named");
    let config = SlamConfig::default();
    let mut feeder = Feeder::new(config.clone(), Box::new(NoClock));
    run_mission(
        &world,
        &trajectory,
        &MissionConfig::default(),
        |a| drop(feeder.feed(a.stream, a.t_ns, &a.bytes)),
        |_| {},
    );
    let ov = render_overhead(&world, &CameraModel::default());
    let t = Instant::now();
    let map = Arc::new(OverheadMap::from_mask_image(&ov.mask, &ov.grid, world.georef));
    let load_ms = t.elapsed().as_secs_f64() * 1e3;
    let p = &config.projection;
    let mount = Pose2::new(p.sonar_x_m, p.sonar_y_m, p.sonar_yaw_deg.to_radians());
    // The SLAM frame starts at the true start; put it in the map frame with the truth's first pose.
    let run = feeder.finish(Vec::new());
    let to_map = run.truth.poses[0].compose(&run.slam.values().at(0).inverse());
    println!(
        "overhead-image factor step ({} keyframes x 5; map of {} x {} px built in {load_ms:.0} ms)",
        run.slam.keyframes().len(),
        ov.grid.width,
        ov.grid.height
    );
    for kind in [RegistrationKind::Direct, RegistrationKind::Network, RegistrationKind::Hybrid] {
        let overhead = OverheadConfig { registration: kind, ..OverheadConfig::default() };
        let registration = match overhead.registration() {
            Ok(r) => r,
            Err(e) => {
                println!("  {kind:?}: skipped: {e}");
                continue;
            }
        };
        let source = OverheadSource { map: map.clone(), registration };
        let aiding = OverheadAiding::new(source, mount, Box::new(MonotonicClock::start()));
        let (mut totals, mut shares, mut registered) = (Vec::new(), BTreeMap::<&str, f64>::new(), 0);
        for round in 0..5 {
            for (k, kf) in run.slam.keyframes().iter().enumerate() {
                let q = OverheadQuery {
                    key: k,
                    estimate: to_map.compose(&run.slam.values().at(k)),
                    points: kf.points.clone(),
                    fan: kf.fan,
                };
                let t = Instant::now();
                let o = aiding.measure(&q);
                let ms = t.elapsed().as_secs_f64() * 1e3;
                if round == 0 {
                    registered += o.result.is_ok() as usize;
                }
                totals.push(ms);
                for (stage, s) in o.seconds {
                    *shares.entry(stage).or_default() += s * 1e3;
                }
            }
        }
        totals.sort_by(f64::total_cmp);
        let (med, p90) = (totals[totals.len() / 2], totals[totals.len() * 9 / 10]);
        let sum: f64 = totals.iter().sum();
        println!(
            "  {kind:?} ({registered} registered): median {med:6.3} ms  p90 {p90:6.3} ms  = {:.0} Hz at the median, \
             target >= 100 Hz: {:4.1}x",
            1e3 / med,
            10.0 / med
        );
        for (stage, ms) in shares {
            println!("    {stage:<18} {:5.1} % of the time", 100.0 * ms / sum);
        }
    }
}
