//! The same data in another order: the sonar's and the autopilot's links reach the core
//! through separate tasks, so live the two streams interleave differently from the recording.
//! SLAM must not care: each keyframe's dead reckoning is the same.

mod common;

use oislam::clock::NoClock;
use oislam::geometry::Pose2;
use oislam::record::Stream;
use oislam::sim::mission::Arrival;
use oislam::sim::{MissionConfig, builtin_world, run_mission};
use oislam::slam::driver::SlamConfig;
use oislam::slam::offline::Feeder;

fn mission() -> Vec<Arrival> {
    let world = builtin_world("val-marina").unwrap();
    let mut out = Vec::new();
    run_mission(
        &world,
        &common::channel_trajectory(),
        &MissionConfig { sonar_beams: 256, ..MissionConfig::default() },
        |a| out.push(a),
        |_| {},
    );
    out
}

/// Each keyframe's time, dead reckoning and optimised pose.
fn keyframes(arrivals: &[&Arrival]) -> Vec<(f64, Pose2, Pose2)> {
    let mut f = Feeder::new(SlamConfig::default(), Box::new(NoClock));
    for a in arrivals {
        f.feed(a.stream, a.t_ns, &a.bytes);
    }
    let run = f.finish(Vec::new());
    run.slam.keyframes().iter().enumerate().map(|(i, k)| (k.time, k.dead_reckoning, run.slam.values().at(i))).collect()
}

/// `arrivals` with the records of `stream` handed over after everything else of the next
/// `late_ns` (their stamps unchanged, as the core sees them when one link's task lags).
fn handed_late(arrivals: &[Arrival], stream: Stream, late_ns: u64) -> Vec<&Arrival> {
    let mut out = Vec::new();
    let mut held: std::collections::VecDeque<&Arrival> = Default::default();
    for a in arrivals {
        while held.front().is_some_and(|h| h.t_ns + late_ns <= a.t_ns) {
            out.extend(held.pop_front());
        }
        if a.stream == stream { held.push_back(a) } else { out.push(a) }
    }
    out.extend(held);
    out
}

#[test]
fn either_link_handed_over_late_makes_the_same_keyframes() {
    let arrivals = mission();
    let in_order = keyframes(&arrivals.iter().collect::<Vec<_>>());
    assert!(in_order.len() >= 20, "{} keyframes", in_order.len());
    for stream in [Stream::OculusTcp, Stream::Mavlink] {
        let late = keyframes(&handed_late(&arrivals, stream, 30_000_000));
        assert_eq!(in_order.len(), late.len(), "{stream:?} late");
        // Each ping waits for the data past its time, whichever link brought it: the same to
        // rounding (the clocks start from another first record).
        for (k, (x, y)) in in_order.iter().zip(&late).enumerate() {
            let apart = [y.0 - x.0, x.1.x - y.1.x, x.1.y - y.1.y, x.1.yaw - y.1.yaw, x.2.x - y.2.x, x.2.y - y.2.y];
            assert!(apart.iter().all(|d| d.abs() < 1e-9), "{stream:?} handed over late: keyframe {k} {apart:?}");
        }
    }
}
