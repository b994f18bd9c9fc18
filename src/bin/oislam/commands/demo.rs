//! `oislam demo`: the simulated harbour mission, proposed against baseline.

use super::map::{load_map, map_aiding};
use super::sim::simulate;
use super::slam::run_slam;
use anyhow::{Context, Result};
use oislam::eval::lettering::Lettering;
use oislam::eval::metrics::evaluate_laps;
use oislam::eval::pictures::{Overlay, Series, Shape, line_plot, save_png};
use oislam::overhead::RegistrationKind;
use oislam::sim::{resolve_trajectory, resolve_world};
use oislam::slam::driver::{Link, SlamConfig};
use oislam::slam::offline::OfflineRun;
use oislam::slam::report::{SlamReport, write_outputs};
use std::path::Path;

/// The main job on the built-in default: simulate the two fly-throughs of `val-marina` (or the
/// long-distance mission), run the proposed method (overhead-image factors) and the baseline
/// (the same SLAM without them, anchored at the same initial fix) on the same recordings,
/// print the paper's Table I and draw each mission's overlay.
pub fn demo(out: &Path, long: bool, seed: u64, registration: RegistrationKind) -> Result<()> {
    let missions: &[(&str, &str)] = if long {
        &[("val-loop", "long-distance")]
    } else {
        &[("val-marina", "fly-through-lr"), ("val-marina", "fly-through-rl")]
    };
    let mut config = SlamConfig::default();
    config.overhead.registration = registration;
    let mut rows = Vec::new();
    let mut lap_tables = Vec::new();
    let lettering = Lettering::system();
    if lettering.is_none() {
        eprintln!(
            "no DejaVu Sans font (apt install fonts-dejavu-core, or set OISLAM_FONT): the overlays have no words"
        );
    }
    for (world_name, trajectory) in missions {
        let dir = out.join(trajectory);
        simulate(world_name, trajectory, seed, None, 0.1, &dir)?;
        let map = load_map(&dir.join("map.toml"))?;
        let recording = dir.join("mission.oisrec");
        let mut reports = Vec::new();
        for (name, oi) in [("proposed", true), ("baseline", false)] {
            let aiding = map_aiding(&map, oi.then_some(&config.overhead))?;
            let (run, rep) = run_slam(&recording, config.clone(), Some(aiding))?;
            let slam_out = dir.join(name);
            write_outputs(&run, &config, &rep, &slam_out).with_context(|| format!("writing {}", slam_out.display()))?;
            std::fs::write(dir.join(format!("{name}.tum")), run.keyframe_trajectory().to_tum(0.0))?;
            reports.push((run, rep));
        }
        let world = resolve_world(world_name)?;
        let (proposed, baseline) = (&reports[0].0, &reports[1].0);
        let (kp, kb) = (proposed.keyframe_trajectory(), baseline.keyframe_trajectory());
        let map_mae = |r: &SlamReport| r.slam_absolute_metrics.as_ref().map_or(f64::NAN, |m| m.position_mae_m);
        let title = format!(
            "{trajectory}: map-frame MAE {:.2} m proposed, {:.2} m baseline",
            map_mae(&reports[0].1),
            map_mae(&reports[1].1)
        );
        let mut overlay = Overlay::new(&world, 0.2, title);
        let points = |t: &oislam::eval::metrics::Trajectory| t.poses.iter().map(|p| p.translation()).collect();
        overlay.layer("sonar map (proposed)", [90, 220, 255], Shape::Points(proposed.slam.map_points()));
        let factors = proposed.slam.global().accepted.iter();
        overlay.layer(
            "overhead-image factor (measured pose to estimate)",
            [255, 0, 255],
            Shape::Segments(
                factors.map(|m| (m.pose.translation(), proposed.slam.values().at(m.key).translation())).collect(),
            ),
        );
        let loops = proposed.slam.links().iter().filter_map(|l| match l {
            Link::Loop { from, to } => Some((kp.poses[*from].translation(), kp.poses[*to].translation())),
            _ => None,
        });
        overlay.layer("loop closure", [255, 140, 0], Shape::Segments(loops.collect()));
        overlay.layer("ground truth", [60, 255, 60], Shape::Track(points(&proposed.truth)));
        overlay.layer("baseline (no overhead-image factors)", [255, 60, 60], Shape::Track(points(&kb)));
        overlay.layer("proposed", [255, 220, 0], Shape::Track(points(&kp)));
        save_png(&overlay.to_image(lettering.as_ref()), &dir.join("overlay.png"))?;
        std::fs::write(dir.join("overlay.svg"), overlay.to_svg()?)?;
        // The error against time, in the map frame, at the keyframes.
        let start = kp.stamps.first().copied().unwrap_or(0.0);
        let error = |t: &oislam::eval::metrics::Trajectory| -> Vec<(f64, f64)> {
            let truth = &proposed.truth;
            t.stamps
                .iter()
                .zip(&t.poses)
                .filter_map(|(s, p)| truth.at(*s).map(|g| (s - start, p.translation().distance(g.translation()))))
                .collect()
        };
        // Dead reckoning from the same fix: its track moved onto the baseline's first keyframe.
        let mut dead_reckoning = baseline.dead_reckoning_at_keyframes();
        if let (Some(first), Some(fix)) = (dead_reckoning.poses.first().copied(), kb.poses.first()) {
            let onto = fix.compose(&first.inverse());
            dead_reckoning.poses.iter_mut().for_each(|p| *p = onto.compose(p));
        }
        let series = [
            Series { name: "dead reckoning", colour: [170, 170, 170], points: error(&dead_reckoning) },
            Series { name: "baseline (sonar SLAM)", colour: [255, 60, 60], points: error(&kb) },
            Series { name: "proposed (with overhead-image factors)", colour: [255, 220, 0], points: error(&kp) },
        ];
        let plot = line_plot(
            &format!("{trajectory}: position error in the map frame, at each keyframe"),
            "seconds from the first keyframe",
            "error, m",
            &series,
            lettering.as_ref(),
        );
        save_png(&plot, &dir.join("error.png"))?;
        let laps = resolve_trajectory(trajectory, &world, seed)?.loops as usize;
        if laps > 1 {
            let per = |run: &OfflineRun| evaluate_laps(&run.keyframe_trajectory(), &run.truth, laps);
            let (lp, lb) = (per(proposed)?, per(baseline)?);
            let mut csv =
                String::from("lap,keyframes,proposed_mae_m,baseline_mae_m,proposed_map_mae_m,baseline_map_mae_m\n");
            for (p, b) in lp.iter().zip(&lb) {
                csv += &format!(
                    "{},{},{:.3},{:.3},{:.3},{:.3}\n",
                    p.lap + 1,
                    p.matched,
                    p.position_mae_m,
                    b.position_mae_m,
                    p.map_position_mae_m,
                    b.map_position_mae_m
                );
            }
            std::fs::write(dir.join("laps.csv"), &csv)?;
            let lap = |v: &[oislam::eval::metrics::LapMetrics], map: bool| -> Vec<(f64, f64)> {
                v.iter()
                    .map(|m| ((m.lap + 1) as f64, if map { m.map_position_mae_m } else { m.position_mae_m }))
                    .collect()
            };
            let series = [
                Series { name: "baseline, map frame", colour: [255, 60, 60], points: lap(&lb, true) },
                Series { name: "proposed, map frame", colour: [255, 220, 0], points: lap(&lp, true) },
                Series {
                    name: "baseline, relative to the first keyframe",
                    colour: [255, 150, 150],
                    points: lap(&lb, false),
                },
                Series {
                    name: "proposed, relative to the first keyframe",
                    colour: [255, 240, 150],
                    points: lap(&lp, false),
                },
            ];
            let plot = line_plot(
                &format!("{trajectory}: position MAE lap by lap"),
                "lap",
                "MAE, m",
                &series,
                lettering.as_ref(),
            );
            save_png(&plot, &dir.join("laps.png"))?;
            lap_tables.push((trajectory.to_string(), csv));
        }
        rows.push((trajectory.to_string(), reports.into_iter().map(|(_, r)| r).collect::<Vec<_>>()));
    }
    println!();
    println!(
        "{:<16} {:<9} {:>12} | {:>9} {:>9} {:>10} {:>10}",
        "mission", "method", "map MAE m", "MAE m", "RMSE m", "MAE deg", "RMSE deg"
    );
    for (mission, reps) in &rows {
        for (name, r) in ["proposed", "baseline"].iter().zip(reps) {
            let (Some(m), Some(a)) = (&r.slam_metrics, &r.slam_absolute_metrics) else { continue };
            println!(
                "{mission:<16} {name:<9} {:>12.3} | {:>9.3} {:>9.3} {:>10.2} {:>10.2}",
                a.position_mae_m, m.position_mae_m, m.position_rmse_m, m.yaw_mae_deg, m.yaw_rmse_deg
            );
        }
    }
    println!(
        "map MAE: the error in the map's frame, which ArduSub navigates on. Right of the bar, the paper's Table I \
         metric, each pose relative to the first keyframe's: the baseline keeps the initial fix's error (sigma 1 m, \
         1 deg) all the way, which that metric does not see; the proposed method corrects it, which it counts as error."
    );
    for (mission, csv) in &lap_tables {
        println!("\n{mission}, lap by lap (MAE m relative to the first keyframe, then in the map frame):");
        println!(
            "{:>4} {:>10} {:>10} {:>10} {:>14} {:>14}",
            "lap", "keyframes", "proposed", "baseline", "proposed map", "baseline map"
        );
        for line in csv.lines().skip(1) {
            let f: Vec<&str> = line.split(',').collect();
            println!("{:>4} {:>10} {:>10} {:>10} {:>14} {:>14}", f[0], f[1], f[2], f[3], f[4], f[5]);
        }
    }
    println!(
        "in each mission folder: \
         proposed.tum, baseline.tum, ground_truth.tum, overlay.png (green truth, yellow proposed, red baseline, \
         cyan sonar map, magenta overhead-image factors from the measured pose to the estimate, orange loop closures, \
         white bar 10 m; the same as overlay.svg), error.png (the map-frame error against time) under {}",
        out.display()
    );
    Ok(())
}
