//! SLAM stages on simulated data: ICP recovers known transforms from real synthetic pings, the
//! whole baseline is deterministic, and bad input gives warnings and a sensible result.

mod common;

use oislam::autopilot::intake::{MavlinkFramer, sample_of};
use oislam::autopilot::{MavlinkEncoder, TelemetrySample};
use oislam::clock::NoClock;
use oislam::geometry::{Point2, Pose2};
use oislam::record::{RecordWriter, Stream};
use oislam::sim::mission::{Arrival, MissionConfig, run_mission};
use oislam::sim::sonar::{AcousticScene, PingGeometry, SonarSynthesizer};
use oislam::sim::{Trajectory, builtin_world};
use oislam::slam::cfar::Cfar;
use oislam::slam::driver::SlamConfig;
use oislam::slam::icp::{ConsensusGrid, GuessSearch, Icp, IcpConfig, ScanTarget};
use oislam::slam::offline::{OfflineRun, run_recording};
use oislam::slam::projection::Projector;
use rand::SeedableRng;
use rand_chacha::ChaCha8Rng;

/// Detections of a ping synthesised at `pose` (local frame of val-marina), vehicle frame.
fn scan(pose: Pose2, seed: u64) -> Vec<Point2> {
    let world = builtin_world("val-marina").unwrap();
    let config = MissionConfig::default();
    let scene = AcousticScene::of_mission(&world, &config.sonar);
    let synth = SonarSynthesizer::new(config.sonar, config.fire(), 1500.0);
    let g = PingGeometry { pose: config.mounting.sonar_pose(&pose), depth_m: 2.15, tilt_deg: 10.0 };
    let img = synth.synthesize(&scene, &g, &mut ChaCha8Rng::seed_from_u64(seed));
    let slam = SlamConfig::default();
    let det = Cfar::new(slam.cfar).detect(&img);
    Projector::new(slam.projection).project(&img, &det)
}

#[test]
fn icp_recovers_known_transforms_between_simulated_scans() {
    // Looking up the channel between the first two piers of val-marina, towards the seawall.
    let a = Pose2::new(49.0, 40.0, -std::f64::consts::FRAC_PI_2);
    let target_points = scan(a, 1);
    assert!(target_points.len() > 20, "{} points", target_points.len());
    let target = ScanTarget::new(target_points.clone()).unwrap();
    let grid = ConsensusGrid::new(&target_points, 0.1, 0.5).unwrap();
    let icp = Icp::new(IcpConfig::default());
    for (i, delta) in
        [Pose2::new(1.5, 0.3, 0.05), Pose2::new(-0.8, -0.6, -0.08), Pose2::new(2.0, 0.0, 0.0)].iter().enumerate()
    {
        let b = a.compose(delta);
        let source = scan(b, 10 + i as u64);
        // A dead-reckoning-like guess that is off by 0.6 m and 3 deg.
        let guess = delta.compose(&Pose2::new(0.4, -0.45, 0.05));
        let (start, _) = grid.search(&source, &guess, &GuessSearch::default());
        let r = icp.align(&source, &target, start).expect("aligned");
        let err = r.transform.between(delta);
        // Looking at a seawall, sliding along it is barely observable: the error may sit in
        // that direction, but the information matrix must say so (chi-square 3 DoF, 99.9 %).
        let e = r.transform.local(delta);
        let chi2 = (e.transpose() * r.information * e)[(0, 0)];
        assert!(chi2 < 16.27, "case {i}: error {e} is {chi2} in chi-square terms");
        assert!(err.translation().norm() < 0.35, "case {i}: {:?} vs {delta:?} (rmse {})", r.transform, r.rmse);
        assert!(err.yaw.abs() < 1.0f64.to_radians(), "case {i}: {:?}", r.transform);
        assert!(r.overlap > 0.4, "case {i}: overlap {}", r.overlap);
    }
}

fn short_mission(seed: u64) -> Vec<Arrival> {
    let world = builtin_world("val-marina").unwrap();
    let trajectory = Trajectory::through(
        "channel",
        2.0,
        0.8,
        vec![
            Point2::new(30.0, 52.0),
            Point2::new(47.0, 46.0),
            Point2::new(47.0, 16.0),
            Point2::new(51.0, 16.0),
            Point2::new(51.0, 46.0),
        ],
    );
    let config = MissionConfig { seed, sonar_beams: 256, ..MissionConfig::default() };
    let mut out = Vec::new();
    run_mission(&world, &trajectory, &config, |a| out.push(a), |_| {});
    out
}

fn run(arrivals: &[Arrival], name: &str) -> OfflineRun {
    let path = common::scratch_dir(&format!("slam-{name}")).join("run.oisrec");
    let mut w =
        RecordWriter::new(std::io::BufWriter::new(std::fs::File::create(&path).unwrap()), name, 0, Default::default())
            .unwrap();
    for a in arrivals {
        w.write(a.stream, a.t_ns, &a.bytes).unwrap();
    }
    drop(w);
    let run = run_recording(&path, SlamConfig::default(), None, Box::new(NoClock), |_| {}).unwrap();
    std::fs::remove_file(&path).ok();
    run
}

fn finite(run: &OfflineRun) -> bool {
    run.slam.values().poses.iter().all(|p| p.is_finite()) && run.dead_reckoning.poses.iter().all(|p| p.is_finite())
}

/// Rewrites the MAVLink samples of a mission through `edit` (None drops the sample).
fn edit_mavlink(
    arrivals: &[Arrival],
    mut edit: impl FnMut(f64, TelemetrySample) -> Option<TelemetrySample>,
) -> Vec<Arrival> {
    let mut enc = MavlinkEncoder::new();
    arrivals
        .iter()
        .filter_map(|a| {
            if a.stream != Stream::Mavlink {
                return Some(a.clone());
            }
            let mut f = MavlinkFramer::new();
            f.push(&a.bytes);
            let (_, m) = f.next_message()?;
            let sample = edit(a.t_ns as f64 * 1e-9, sample_of(&m)?)?;
            Some(Arrival { bytes: enc.encode(&sample), ..a.clone() })
        })
        .collect()
}

#[test]
fn the_baseline_is_deterministic_and_beats_dead_reckoning_up_a_channel() {
    let arrivals = short_mission(3);
    let a = run(&arrivals, "a");
    let b = run(&arrivals, "b");
    assert_eq!(a.slam.values(), b.slam.values());
    assert!(a.slam.keyframes().len() > 20);
    assert!(a.slam.stats().ssm_accepted > 5, "{:?}", a.slam.stats());
    // The estimate between keyframes (last keyframe plus dead reckoning since) and the newest
    // keyframe's marginal covariance, as the runtime will send them to the autopilot.
    let mut a = a;
    let last = a.slam.keyframes().last().unwrap().time;
    let now = a.slam.estimate_at(last + 1.0).unwrap();
    assert!(now.translation().distance(a.slam.values().at(a.slam.keyframes().len() - 1).translation()) < 2.0);
    let cov = a.slam.latest_covariance().unwrap();
    assert!(cov[(0, 0)] > 0.0 && cov[(1, 1)] > 0.0 && cov[(2, 2)] > 0.0 && cov.iter().all(|v| v.is_finite()), "{cov}");
    let dr = oislam::eval::metrics::evaluate(&a.dead_reckoning_at_keyframes(), &a.truth).unwrap();
    let slam = oislam::eval::metrics::evaluate(&a.keyframe_trajectory(), &a.truth).unwrap();
    assert!(slam.position_mae_m < 1.0 && dr.position_mae_m < 2.0, "dr {dr:?} slam {slam:?}");
}

#[test]
fn bad_input_gives_warnings_and_a_sensible_result() {
    let arrivals = short_mission(4);
    let t0 = arrivals[0].t_ns as f64 * 1e-9;

    // No sonar at all: dead reckoning only, said clearly.
    let no_sonar: Vec<Arrival> = arrivals.iter().filter(|a| a.stream != Stream::OculusTcp).cloned().collect();
    let r = run(&no_sonar, "nosonar");
    assert!(r.warnings.iter().any(|w| w.contains("no sonar")), "{:?}", r.warnings);
    assert!(r.slam.keyframes().is_empty() && r.dead_reckoning.len() > 100 && finite(&r));

    // The DVL silent for a minute: the report after the gap covers it, as the DVL's own
    // interval field does.
    let mut last_kept = None::<f64>;
    let gap = edit_mavlink(&arrivals, |t, s| match s {
        TelemetrySample::Dvl(mut d) => {
            if (t0 + 20.0..t0 + 80.0).contains(&t) {
                return None;
            }
            if let Some(l) = last_kept
                && t - l > 1.0
            {
                let v = [d.position_delta[0] / d.dt_s, d.position_delta[1] / d.dt_s, 0.0];
                d.dt_s = t - l;
                d.position_delta = [v[0] * d.dt_s, v[1] * d.dt_s, 0.0];
            }
            last_kept = Some(t);
            Some(TelemetrySample::Dvl(d))
        }
        other => Some(other),
    });
    let r = run(&gap, "gap");
    assert!(r.warnings.iter().any(|w| w.contains("DVL was silent")), "{:?}", r.warnings);
    assert!(finite(&r));
    // What happened during the gap (the route turns back up the channel) is lost; the error
    // stays below the distance flown in it (0.8 m/s for 60 s).
    let m = oislam::eval::metrics::evaluate(&r.keyframe_trajectory(), &r.truth).unwrap();
    assert!(m.final_position_error_m < 48.0, "{m:?}");

    // The DVL losing bottom lock for 8 s: no reports, none covering the silence. Dead
    // reckoning holds the velocity across it; the run ends about where the undisturbed one does.
    let whole = run(&arrivals, "whole");
    let lost = edit_mavlink(&arrivals, |t, s| match s {
        TelemetrySample::Dvl(_) if (t0 + 30.0..t0 + 38.0).contains(&t) => None,
        other => Some(other),
    });
    let r = run(&lost, "dropout");
    // The 8 s silence is the longest; the mission's own DVL dropouts (a report covering each)
    // are bridged the same way.
    assert!(
        r.warnings.iter().any(|w| w.contains("silent for up to 8.0 s") && w.contains("held the velocity across")),
        "{:?}",
        r.warnings
    );
    let end = |r: &OfflineRun| *r.dead_reckoning.poses.last().unwrap();
    let moved_apart = end(&r).translation().distance(end(&whole).translation());
    assert!(moved_apart < 0.5, "{moved_apart} m apart ({:?})", r.slam.dead_reckoning().stats);

    // NaN in attitude messages.
    let mut k = 0;
    let nan = edit_mavlink(&arrivals, |_, s| match s {
        TelemetrySample::Attitude(mut a) => {
            k += 1;
            if k % 50 == 0 {
                a.yaw = f64::NAN;
            }
            Some(TelemetrySample::Attitude(a))
        }
        other => Some(other),
    });
    let r = run(&nan, "nan");
    assert!(r.warnings.iter().any(|w| w.contains("non-finite")), "{:?}", r.warnings);
    assert!(finite(&r) && r.slam.keyframes().len() > 20);

    // A time jump backwards in the middle of the recording.
    let mut jumped = arrivals.clone();
    let n = jumped.len();
    for a in &mut jumped[n / 2..n / 2 + 300] {
        a.t_ns -= 10_000_000_000;
    }
    let r = run(&jumped, "jump");
    assert!(r.warnings.iter().any(|w| w.contains("back in time")), "{:?}", r.warnings);
    assert!(finite(&r) && r.slam.keyframes().len() > 10);
}
