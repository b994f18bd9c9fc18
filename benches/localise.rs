//! The global matcher per query, printed as figures: `cargo bench --bench localise`.
//!
//! - val-marina: `fly-through-lr` simulated in process and run through the SLAM without aiding;
//!   at every fifth keyframe with 40 m of travel behind it, the submap of those keyframes'
//!   points (placed by the SLAM's own poses, in the newest keyframe's frame) is searched for in
//!   the mission's mask: with no prior at all, and with the heading from a compass 2 deg off
//!   (a 10 deg half-window), the whole harbour either way.
//! - A 300 m x 300 m generated marina of 12 piers, with submaps of its own structure's
//!   waterline within 40 m of poses over its basin, the same two ways.
//!
//! Each: the matcher's build time, median and p90 per query, and how often the best hypothesis
//! lies within 2 m and 3 deg of the truth (what the localisation's acceptance then has to judge).

use oislam::clock::NoClock;
use oislam::geometry::{Point2, Pose2, wrap_angle};
use oislam::overhead::matcher::{CorrelativeMatcher, Hypothesis, MatcherConfig, SearchWindow};
use oislam::overhead::{Georeference, OverheadMap};
use oislam::sim::dataset::world_mask;
use oislam::sim::generate::marina;
use oislam::sim::mission::{MissionConfig, run_mission};
use oislam::sim::{builtin_world, resolve_trajectory};
use oislam::slam::driver::SlamConfig;
use oislam::slam::offline::Feeder;
use oislam::slam::projection::voxel_downsample;
use std::time::Instant;

/// A submap: its points in its own frame and its true pose in the map frame.
struct Submap {
    points: Vec<Point2>,
    truth: Pose2,
}

fn fly_through_submaps() -> (OverheadMap, Vec<Submap>) {
    let world = builtin_world("val-marina").expect("built-in");
    let trajectory = resolve_trajectory("fly-through-lr", &world, 0).expect("named");
    let mut feeder = Feeder::new(SlamConfig::default(), Box::new(NoClock));
    run_mission(
        &world,
        &trajectory,
        &MissionConfig::default(),
        |a| drop(feeder.feed(a.stream, a.t_ns, &a.bytes)),
        |_| {},
    );
    let run = feeder.finish(Vec::new());
    let (keyframes, values) = (run.slam.keyframes(), run.slam.values());
    let mut submaps = Vec::new();
    for k in (0..keyframes.len()).step_by(5) {
        // Back along the track until 40 m of travel.
        let (mut first, mut travel) = (k, 0.0);
        while first > 0 && travel < 40.0 {
            travel += values.at(first).translation().distance(values.at(first - 1).translation());
            first -= 1;
        }
        if travel < 40.0 {
            continue;
        }
        let to_k = values.at(k).inverse();
        let points: Vec<Point2> = (first..=k)
            .flat_map(|j| {
                let t = to_k.compose(&values.at(j));
                keyframes[j].points.iter().map(move |p| t.transform_point(*p)).collect::<Vec<_>>()
            })
            .collect();
        let Some(truth) = run.truth.at(keyframes[k].time) else { continue };
        submaps.push(Submap { points: voxel_downsample(&points, 0.5), truth });
    }
    (world_mask(&world, 0.1), submaps)
}

fn large_marina_submaps() -> (OverheadMap, Vec<Submap>) {
    let georef = Georeference { latitude_deg: 40.70, longitude_deg: -74.01, x_axis_heading_deg: 0.0 };
    let world = marina("bench-300", 7, georef, 285.0, 285.0, 12);
    let map = world_mask(&world, 0.1);
    let mut submaps = Vec::new();
    for i in 0..40 {
        // Poses on a grid over the basin, headings turning; the structure within 40 m.
        let p = Point2::new(20.0 + (i % 8) as f64 * 33.0, 150.0 + (i / 8) as f64 * 25.0);
        let pose = Pose2::new(p.x, p.y, (i as f64 * 0.7).sin() * 3.0);
        let ned = world.georef.local_to_ned(p);
        let truth = Pose2::new(ned.x, ned.y, pose.yaw + world.georef.x_axis_heading_deg.to_radians());
        let inv = truth.inverse();
        let mut points = Vec::new();
        for dn in -80..=80 {
            for de in -80..=80 {
                let d = Point2::new(dn as f64 * 0.5, de as f64 * 0.5);
                let q = truth.translation() + d;
                // What the sonar hears: structure beside water (its waterline), not inside it.
                let beside_water = [(0.5, 0.0), (-0.5, 0.0), (0.0, 0.5), (0.0, -0.5)]
                    .iter()
                    .any(|&(a, b)| !map.structure_at(q + Point2::new(a, b)));
                if d.norm() <= 40.0 && map.structure_at(q) && beside_water {
                    points.push(inv.transform_point(q));
                }
            }
        }
        if points.len() >= 50 {
            submaps.push(Submap { points, truth });
        }
    }
    (map, submaps)
}

fn percentile(sorted: &[f64], q: f64) -> f64 {
    sorted[((sorted.len() - 1) as f64 * q).round() as usize]
}

fn report(name: &str, map: &OverheadMap, submaps: &[Submap]) {
    let t = Instant::now();
    let matcher = CorrelativeMatcher::new(map, MatcherConfig::default());
    let build_ms = t.elapsed().as_secs_f64() * 1e3;
    let size = {
        let c = map.corners();
        let span = |f: fn(&Point2) -> f64| {
            c.iter().map(f).fold(f64::NEG_INFINITY, f64::max) - c.iter().map(f).fold(f64::INFINITY, f64::min)
        };
        (span(|p| p.x), span(|p| p.y))
    };
    println!(
        "{name}: {:.0} m x {:.0} m map, matcher built in {build_ms:.0} ms; {} submaps of {:.0} points on average",
        size.0,
        size.1,
        submaps.len(),
        submaps.iter().map(|s| s.points.len()).sum::<usize>() as f64 / submaps.len().max(1) as f64
    );
    for (label, compass) in [("no prior, every heading", false), ("compass 2 deg off, +-10 deg", true)] {
        let mut times = Vec::new();
        let (mut right, mut clear) = (0, 0);
        for s in submaps {
            let window = if compass {
                SearchWindow {
                    centre: Pose2::new(0.0, 0.0, s.truth.yaw + 2f64.to_radians()),
                    half_extent_m: None,
                    half_angle_rad: Some(10f64.to_radians()),
                }
            } else {
                SearchWindow::everywhere()
            };
            let t = Instant::now();
            let found: Vec<Hypothesis> = matcher.search(&s.points, &window);
            times.push(t.elapsed().as_secs_f64() * 1e3);
            if let Some(best) = found.first() {
                let d = best.pose.translation().distance(s.truth.translation());
                let turn = wrap_angle(best.pose.yaw - s.truth.yaw).abs().to_degrees();
                right += (d < 2.0 && turn < 3.0) as usize;
                clear += found.get(1).is_none_or(|second| second.score < 0.9 * best.score) as usize;
            }
        }
        times.sort_by(f64::total_cmp);
        if times.is_empty() {
            continue;
        }
        println!(
            "  {label}: median {:.1} ms, p90 {:.1} ms per query; best within 2 m / 3 deg in {right} of {}; best 10 % above the second in {clear}",
            percentile(&times, 0.5),
            percentile(&times, 0.9),
            submaps.len()
        );
    }
}

fn main() {
    let (map, submaps) = fly_through_submaps();
    report("val-marina, fly-through-lr submaps (SLAM poses, 40 m of travel)", &map, &submaps);
    let (map, submaps) = large_marina_submaps();
    report("300 m generated marina, structure within 40 m", &map, &submaps);
}
