//! Overhead-image factors on a simulated fly-through of val-marina: with the right map they
//! bring the map-frame error well below the baseline's; with a wrong map (shifted, rotated,
//! another harbour's, one with a pier missing) they are rejected and the result is no worse than
//! the baseline's. The baseline is the same SLAM anchored at the same perturbed initial fix.

mod common;

use oislam::clock::NoClock;
use oislam::eval::metrics::{AbsoluteMetrics, evaluate_absolute};
use oislam::geometry::Point2;
use oislam::overhead::registration::{AlignmentConfig, DirectRegistration, OverheadRegistration};
use oislam::overhead::{MapConfig, OverheadConfig, OverheadMap, OverheadSource, RegistrationKind};
use oislam::sim::overhead::{CameraModel, render_overhead};
use oislam::sim::{World, builtin_world};
use oislam::slam::driver::SlamConfig;
use oislam::slam::offline::{MapAiding, OfflineRun, run_recording};
use std::path::PathBuf;
use std::sync::{Arc, OnceLock};

struct Mission {
    dir: PathBuf,
    map: MapConfig,
    mask: Arc<OverheadMap>,
    baseline: AbsoluteMetrics,
}

fn world() -> World {
    builtin_world("val-marina").unwrap()
}

/// fly-through-lr, seed 1, simulated once for every test of this file.
fn mission() -> &'static Mission {
    static M: OnceLock<Mission> = OnceLock::new();
    M.get_or_init(|| {
        let dir = common::scratch_dir("oi");
        let map = common::simulate_fly_through_lr_seed_1(&dir);
        let mask = Arc::new(map.load_mask().unwrap().unwrap());
        let mut m = Mission { dir, map, mask, baseline: AbsoluteMetrics::default() };
        m.baseline = absolute(&run(&m, None));
        m
    })
}

/// A run with the direct registration.
fn run(m: &Mission, mask: Option<Arc<OverheadMap>>) -> OfflineRun {
    run_with(m, mask, Arc::new(DirectRegistration::new(AlignmentConfig::default(), true)))
}

/// The registrations a map's tests run with: the direct one (the factor without a network) and
/// the default hybrid, where ONNX Runtime is installed (else it says SKIPPED).
fn registrations() -> Vec<(&'static str, Arc<dyn OverheadRegistration>)> {
    let mut all: Vec<(&'static str, Arc<dyn OverheadRegistration>)> =
        vec![("direct", Arc::new(DirectRegistration::new(AlignmentConfig::default(), true)))];
    match OverheadConfig::default().registration() {
        Ok(r) => all.push(("hybrid", r)),
        Err(e) => eprintln!("SKIPPED the hybrid registration: {e}"),
    }
    all
}

fn run_with(m: &Mission, mask: Option<Arc<OverheadMap>>, registration: Arc<dyn OverheadRegistration>) -> OfflineRun {
    let overhead = mask.map(|map| OverheadSource { map, registration });
    let aiding = MapAiding { fix: m.map.initial_fix(), overhead, clock: Box::new(NoClock) };
    run_recording(&m.dir.join("mission.oisrec"), SlamConfig::default(), Some(aiding), Box::new(NoClock), |_| {})
        .unwrap()
}

fn absolute(run: &OfflineRun) -> AbsoluteMetrics {
    evaluate_absolute(&run.keyframe_trajectory(), &run.truth).unwrap()
}

/// A mask rendered from `world` but placed on the grid of val-marina's (what a wrong file gives).
fn mask_of(world: &World, m: &Mission) -> Arc<OverheadMap> {
    let ov = render_overhead(world, &CameraModel::default());
    Arc::new(OverheadMap::from_mask_image(&ov.mask, &ov.grid, m.map.georef))
}

/// Runs the mission against `mask` with each registration: no worse than `bound` times the
/// baseline.
fn check_no_worse(name: &str, mask: Arc<OverheadMap>, m: &Mission, bound: f64) {
    for (by, registration) in registrations() {
        let name = format!("{name}, {by}");
        no_worse(&name, &run_with(m, Some(mask.clone()), registration), m, bound);
    }
}

fn no_worse(name: &str, run: &OfflineRun, m: &Mission, bound: f64) {
    let a = absolute(run);
    let g = &run.slam.global().stats;
    if let Some((state, report)) = &run.localisation {
        eprintln!("{name}: localisation {state:?}, {:?}", report.events);
    }
    eprintln!(
        "{name}: map-frame MAE {:.3} m (baseline {:.3} m); OI accepted {}, rejected {:?}, registrations {:?}",
        a.position_mae_m,
        m.baseline.position_mae_m,
        g.accepted,
        g.rejected,
        run.overhead.as_ref().map(|o| &o.rejected)
    );
    assert!(
        a.position_mae_m <= m.baseline.position_mae_m * bound,
        "{name}: {:.3} m against the baseline's {:.3} m",
        a.position_mae_m,
        m.baseline.position_mae_m
    );
}

#[test]
fn the_right_map_brings_the_map_frame_error_well_below_the_baseline() {
    let m = mission();
    for (by, registration) in registrations() {
        let r = run_with(m, Some(m.mask.clone()), registration.clone());
        let a = absolute(&r);
        let g = &r.slam.global().stats;
        eprintln!(
            "right map, {by}: map-frame MAE {:.3} m, baseline {:.3} m; OI accepted {} of {} received",
            a.position_mae_m, m.baseline.position_mae_m, g.accepted, g.received
        );
        assert!(g.accepted >= 5, "{by}: {g:?}");
        // Seed 1 is the baseline's best fly-through of the eight (0.73 m; their mean is 1.93 m and
        // the aided mean 0.71 m, docs/results.md), so the margin here is the smallest of them.
        assert!(a.position_mae_m <= 0.85 * m.baseline.position_mae_m, "{by}: {a:?} vs {:?}", m.baseline);
        // The same recording and map give the same bytes, whatever the aiding thread's timing.
        let again = run_with(m, Some(m.mask.clone()), registration);
        assert_eq!(again.keyframe_trajectory().to_tum(0.0), r.keyframe_trajectory().to_tum(0.0), "{by}");
    }
}

#[test]
fn the_shipped_network_brings_the_map_frame_error_well_below_the_baseline() {
    let config = OverheadConfig { registration: RegistrationKind::Network, ..OverheadConfig::default() };
    let registration = match config.registration() {
        Ok(r) => r,
        Err(e) => {
            eprintln!("SKIPPED: {e}");
            return;
        }
    };
    let m = mission();
    let r = run_with(m, Some(m.mask.clone()), registration.clone());
    let a = absolute(&r);
    let g = &r.slam.global().stats;
    eprintln!(
        "network: map-frame MAE {:.3} m, baseline {:.3} m; OI accepted {} of {} received; registrations {:?}",
        a.position_mae_m,
        m.baseline.position_mae_m,
        g.accepted,
        g.received,
        r.overhead.as_ref().map(|o| &o.rejected)
    );
    assert!(g.accepted >= 5, "{g:?}");
    assert!(a.position_mae_m <= 0.85 * m.baseline.position_mae_m, "{a:?} vs {:?}", m.baseline);
    // Inference included, the same recording and map give the same bytes.
    let again = run_with(m, Some(m.mask.clone()), registration);
    assert_eq!(again.keyframe_trajectory().to_tum(0.0), r.keyframe_trajectory().to_tum(0.0));
}

/// 30 m: beyond the reach of a search for the way back (`relocalise_within_m`). A map 10 m off
/// cannot be told from a fix 10 m off, which is found out and corrected (tests/localisation.rs).
#[test]
fn a_map_shifted_by_30_m_is_rejected() {
    let m = mission();
    let shifted = Arc::new(m.mask.moved(Point2::new(21.3, 21.3), 0.0, Point2::default()));
    check_no_worse("shifted 30 m", shifted, m, 1.05);
}

#[test]
fn a_map_rotated_by_5_deg_is_rejected() {
    let m = mission();
    let corners = m.mask.corners();
    let centre = corners.iter().fold(Point2::default(), |a, c| a + *c).scale(0.25);
    let rotated = Arc::new(m.mask.moved(Point2::default(), 5f64.to_radians(), centre));
    check_no_worse("rotated 5 deg", rotated, m, 1.05);
}

#[test]
fn another_harbours_mask_is_rejected() {
    let m = mission();
    let other = mask_of(&builtin_world("train-marina").unwrap(), m);
    check_no_worse("another harbour", other, m, 1.05);
}

#[test]
fn a_map_with_a_pier_missing_stays_within_the_baseline() {
    let m = mission();
    let mut w = world();
    w.objects.retain(|o| !(o.id == "pier-1" || o.id.starts_with("pier-1-")));
    let outdated = mask_of(&w, m);
    check_no_worse("pier-1 missing", outdated, m, 1.0);
}

#[test]
fn a_mask_rasterised_from_geojson_outlines_agrees_with_the_image_mask_and_aids_as_well() {
    let m = mission();
    let mut config = m.map.clone();
    config.overhead_mask = None;
    config.overhead_image = None;
    config.outlines = Some(oislam::overhead::OutlineSource {
        file: m.dir.join("outlines.geojson").display().to_string(),
        resolution_m: 0.1,
        width_m: 1.0,
    });
    let outlines = Arc::new(config.load_mask().unwrap().unwrap());
    // Cell by cell over the image mask's extent, every 0.5 m: the image shows the tops of the
    // structures a little displaced (relief, the camera's height), the outlines their footprint.
    let (mut both, mut either) = (0usize, 0usize);
    let corners = m.mask.corners();
    let lo =
        corners.iter().fold(Point2::new(f64::INFINITY, f64::INFINITY), |a, p| Point2::new(a.x.min(p.x), a.y.min(p.y)));
    let hi = corners
        .iter()
        .fold(Point2::new(f64::NEG_INFINITY, f64::NEG_INFINITY), |a, p| Point2::new(a.x.max(p.x), a.y.max(p.y)));
    let mut n = lo.x;
    while n < hi.x {
        let mut e = lo.y;
        while e < hi.y {
            let p = Point2::new(n, e);
            let (a, b) = (m.mask.structure_at(p), outlines.structure_at(p));
            both += (a && b) as usize;
            either += (a || b) as usize;
            e += 0.5;
        }
        n += 0.5;
    }
    let iou = both as f64 / either.max(1) as f64;
    eprintln!("outlines against the image mask: intersection over union {iou:.3} ({either} structure cells)");
    assert!(iou > 0.7, "{iou}");
    let r = run(m, Some(outlines));
    let a = absolute(&r);
    eprintln!("outlines: map-frame MAE {:.3} m, baseline {:.3} m", a.position_mae_m, m.baseline.position_mae_m);
    assert!(a.position_mae_m < m.baseline.position_mae_m, "{a:?}");
}
