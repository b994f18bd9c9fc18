//! Localisation in the map without a good fix, on a simulated fly-through of val-marina
//! (fly-through-lr, seed 1, the direct registration): with no position at all the global
//! matcher localises once the route has broken the marina's repetition, and never on a wrong
//! hypothesis; a fix that lies by 8 m and 15 deg while stating 1 m and 1 deg is found out and
//! the graph relocalised; the right mask 30 m off and another harbour's mask are never accepted
//! and leave the estimate as the baseline's. `benches/localisation_table.py` runs the same over
//! 16 missions.

mod common;

use oislam::clock::NoClock;
use oislam::eval::metrics::evaluate_absolute;
use oislam::geometry::{Point2, wrap_angle};
use oislam::overhead::registration::{AlignmentConfig, DirectRegistration};
use oislam::overhead::{MapConfig, OverheadMap, OverheadSource};
use oislam::record::{GroundTruth, RecordReader, Stream};
use oislam::sim::builtin_world;
use oislam::sim::overhead::{CameraModel, render_overhead};
use oislam::slam::driver::SlamConfig;
use oislam::slam::global::InitialFix;
use oislam::slam::localise::{Decision, LocalisationState};
use oislam::slam::offline::{Feeder, MapAiding, OfflineRun, run_recording};
use std::path::PathBuf;
use std::sync::{Arc, OnceLock};

struct Mission {
    dir: PathBuf,
    map: MapConfig,
    mask: Arc<OverheadMap>,
}

fn mission() -> &'static Mission {
    static M: OnceLock<Mission> = OnceLock::new();
    M.get_or_init(|| {
        let dir = common::scratch_dir("localise");
        let map = common::simulate_fly_through_lr_seed_1(&dir);
        let mask = Arc::new(map.load_mask().unwrap().unwrap());
        Mission { dir, map, mask }
    })
}

fn run(m: &Mission, fix: InitialFix, mask: Option<Arc<OverheadMap>>) -> OfflineRun {
    let registration = Arc::new(DirectRegistration::new(AlignmentConfig::default(), true));
    let overhead = mask.map(|map| OverheadSource { map, registration });
    let aiding = MapAiding { fix, overhead, clock: Box::new(NoClock) };
    run_recording(&m.dir.join("mission.oisrec"), SlamConfig::default(), Some(aiding), Box::new(NoClock), |_| {})
        .unwrap()
}

/// Every accepted localisation or relocalisation within 2 m and 3 deg of the truth; the events.
fn accepted_right(run: &OfflineRun) -> Vec<(Decision, f64)> {
    let (_, report) = run.localisation.as_ref().expect("a map aided the run");
    let mut accepted = Vec::new();
    for e in &report.events {
        eprintln!("{e:?}");
        if matches!(e.decision, Decision::Localised | Decision::Relocalised) {
            let truth = run.truth.at(e.time).unwrap();
            let d = Point2::new(e.north_m, e.east_m).distance(truth.translation());
            let turn = wrap_angle(e.heading_deg.to_radians() - truth.yaw).abs().to_degrees();
            assert!(d <= 2.0 && turn <= 3.0, "{e:?} is {d:.2} m and {turn:.2} deg off the truth");
            accepted.push((e.decision, e.time));
        }
    }
    accepted
}

/// Map-frame MAE of the keyframes from `t` on.
fn mae_after(run: &OfflineRun, t: f64) -> f64 {
    let (mut sum, mut n) = (0.0, 0);
    for (k, kf) in run.slam.keyframes().iter().enumerate().filter(|(_, kf)| kf.time >= t) {
        if let Some(truth) = run.truth.at(kf.time) {
            sum += run.slam.values().at(k).translation().distance(truth.translation());
            n += 1;
        }
    }
    sum / n.max(1) as f64
}

#[test]
fn with_no_position_at_all_the_sonar_localises_in_the_map_and_only_on_the_truth() {
    let m = mission();
    let fix = InitialFix { position: None, heading_rad: None, ..m.map.initial_fix() };
    let r = run(m, fix, Some(m.mask.clone()));
    let accepted = accepted_right(&r);
    let (state, _) = r.localisation.as_ref().unwrap();
    assert_eq!(*state, LocalisationState::Localised);
    let (_, t) = accepted[0];
    let mae = mae_after(&r, t);
    eprintln!("localised at {t:.1} s; map-frame MAE after {mae:.3} m");
    assert!(r.slam.is_anchored());
    assert!(mae <= 0.6, "{mae}");
}

#[test]
fn a_fix_that_lies_by_8_m_and_15_deg_stating_1_m_is_found_out_and_relocalised() {
    let m = mission();
    let f = m.map.initial_fix();
    let p = f.position.unwrap();
    let lying = InitialFix {
        position: Some(Point2::new(p.x + 8.0 * 0.6, p.y - 8.0 * 0.8)),
        heading_rad: f.heading_rad.map(|h| h + 15f64.to_radians()),
        sigmas: [1.0, 1.0, 1f64.to_radians()],
    };
    let r = run(m, lying, Some(m.mask.clone()));
    let accepted = accepted_right(&r);
    let (_, t) = *accepted.iter().find(|(d, _)| *d == Decision::Relocalised).expect("relocalised");
    let mae = mae_after(&r, t);
    eprintln!("relocalised at {t:.1} s; map-frame MAE after {mae:.3} m");
    assert!(mae <= 0.6, "{mae}");
}

#[test]
fn a_map_30_m_off_or_of_another_harbour_is_never_accepted_and_leaves_the_baseline() {
    let m = mission();
    let b = run(m, m.map.initial_fix(), None);
    let baseline = evaluate_absolute(&b.keyframe_trajectory(), &b.truth).unwrap();
    let shifted = Arc::new(m.mask.moved(Point2::new(30.0, 0.0), 0.0, Point2::default()));
    let other = {
        let ov = render_overhead(&builtin_world("train-marina").unwrap(), &CameraModel::default());
        Arc::new(OverheadMap::from_mask_image(&ov.mask, &ov.grid, m.map.georef))
    };
    for (name, mask) in [("30 m off", shifted), ("another harbour", other)] {
        let r = run(m, m.map.initial_fix(), Some(mask));
        assert!(accepted_right(&r).is_empty(), "{name}: a localisation was accepted");
        let a = evaluate_absolute(&r.keyframe_trajectory(), &r.truth).unwrap();
        eprintln!("{name}: map-frame MAE {:.3} m, the baseline's {:.3} m", a.position_mae_m, baseline.position_mae_m);
        assert!(a.position_mae_m <= baseline.position_mae_m * 1.05, "{name}");
    }
}

#[test]
fn a_coarse_start_from_the_page_is_followed_from_the_recording_and_localises_within_it() {
    let m = mission();
    let registration = Arc::new(DirectRegistration::new(AlignmentConfig::default(), true));
    let fix = InitialFix { position: None, heading_rad: None, ..m.map.initial_fix() };
    let mut feeder = Feeder::new(SlamConfig::default(), Box::new(NoClock));
    feeder.aid(MapAiding {
        fix,
        overhead: Some(OverheadSource { map: m.mask.clone(), registration }),
        clock: Box::new(NoClock),
    });
    // 100 s into the mission the pilot taps the map 5 m from the vehicle, with a 15 m radius:
    // the request as the page's endpoint records it, among the recording's records.
    let (mut first, mut asked) = (None, false);
    for r in RecordReader::open(&m.dir.join("mission.oisrec")).unwrap() {
        let r = r.unwrap();
        feeder.feed(r.stream, r.t_ns, &r.payload);
        let t0 = *first.get_or_insert(r.t_ns);
        if !asked
            && r.stream == Stream::GroundTruth
            && r.t_ns >= t0 + 100_000_000_000
            && let Some(g) = GroundTruth::decode(&r.payload)
        {
            let body = format!(r#"{{"north_m": {}, "east_m": {}, "radius_m": 15.0}}"#, g.north + 3.0, g.east - 4.0);
            feeder.feed(Stream::PilotRequest, r.t_ns, body.as_bytes());
            asked = true;
        }
    }
    let run = feeder.finish(Vec::new());
    assert!(run.warnings.iter().all(|w| !w.contains("request")), "{:?}", run.warnings);
    let (_, report) = run.localisation.as_ref().unwrap();
    let asked_at = report.events.iter().find(|e| e.decision == Decision::CoarseStart).expect("followed").time;
    let accepted = accepted_right(&run);
    let (_, t) = *accepted.iter().find(|(d, _)| *d == Decision::Localised).expect("localised");
    eprintln!("coarse start at {asked_at:.1} s, localised at {t:.1} s; MAE after {:.3} m", mae_after(&run, t));
    assert!(t > asked_at);
    assert!(mae_after(&run, t) <= 0.6);
}
