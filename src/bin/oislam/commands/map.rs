//! `oislam map check` and the map files the SLAM commands share.

use super::record::file_stem;
use anyhow::{Context, Result};
use clap::Subcommand;
use oislam::clock::MonotonicClock;
use oislam::eval::pictures::save_png;
use oislam::geometry::Point2;
use oislam::overhead::{MapConfig, OverheadConfig, OverheadMap, OverheadSource};
use oislam::slam::offline::MapAiding;
use std::path::{Path, PathBuf};
use std::sync::Arc;

#[derive(Subcommand)]
pub enum MapCommand {
    /// Load a map file and its mask, print what they hold and write a preview PNG.
    Check {
        file: PathBuf,
        /// Where the preview goes (default: beside the map file, `<name>-preview.png`).
        #[arg(long)]
        preview: Option<PathBuf>,
    },
}

pub fn map_check(file: &Path, preview: Option<PathBuf>) -> Result<()> {
    let map = load_map(file)?;
    let (c, m) = (&map.config, &map.mask);
    let corners = m.corners();
    let (lo, hi) = corners.iter().fold(
        (Point2::new(f64::INFINITY, f64::INFINITY), Point2::new(f64::NEG_INFINITY, f64::NEG_INFINITY)),
        |(a, b), p| (Point2::new(a.x.min(p.x), a.y.min(p.y)), Point2::new(b.x.max(p.x), b.y.max(p.y))),
    );
    let total = m.class_counts.iter().sum::<u64>().max(1) as f64;
    let share = |i: usize| 100.0 * m.class_counts[i] as f64 / total;
    let (stored, tiles) = m.stored_tiles();
    let g = &c.georef;
    println!("{}: ok", file.display());
    let source = match (&c.outlines, &c.overhead_mask) {
        (Some(o), _) => format!("rasterised from the outlines {}", o.file),
        (None, Some(mask)) => mask.clone(),
        (None, None) => "-".into(),
    };
    println!(
        "  mask {} ({} x {} px, {:.3} m/px, rotated {:.2} deg from north-up)",
        source,
        m.width,
        m.height,
        m.transform.resolution(),
        m.transform.rotation_deg()
    );
    println!(
        "  extent north {:.1}..{:.1} m, east {:.1}..{:.1} m from the georeference ({:.0} x {:.0} m)",
        lo.x,
        hi.x,
        lo.y,
        hi.y,
        hi.x - lo.x,
        hi.y - lo.y
    );
    println!(
        "  georeference {:.6}, {:.6} (UTM zone {}{})",
        g.latitude_deg,
        g.longitude_deg,
        oislam::overhead::utm_zone(g.longitude_deg),
        if g.latitude_deg >= 0.0 { 'N' } else { 'S' }
    );
    println!(
        "  classes: water {:.1} %, structure {:.1} %, vessel {:.1} % \
         (vessels move: they only check the direct registration)",
        share(0),
        share(1),
        share(2)
    );
    println!("  {stored} of {tiles} tiles of {} px hold structure", oislam::overhead::mask::TILE);
    if let Some(r) = &c.relief {
        let as_painted = MapConfig { relief: None, ..c.clone() }.load_mask()?.map_or([0; 3], |m| m.class_counts);
        let removed = |class: usize| {
            100.0 * as_painted[class].saturating_sub(m.class_counts[class]) as f64 / as_painted[class].max(1) as f64
        };
        println!(
            "  relief displacement removed (camera {:.0} m above north {:.1} m, east {:.1} m; tops {:.2} m up): \
             {:.1} % of the painted structure, {:.1} % of the vessels",
            r.camera_altitude_m,
            r.nadir_north_m,
            r.nadir_east_m,
            r.height_m,
            removed(1),
            removed(2)
        );
    }
    let heading = c.initial_heading_deg.map_or("the compass's".to_string(), |h| format!("{h:.1} deg"));
    match c.initial_north_m.zip(c.initial_east_m) {
        Some((north, east)) => {
            println!(
                "  initial fix north {north:.2} m, east {east:.2} m, heading {heading} (sigma {} m, {} deg)",
                c.initial_sigma_m, c.initial_sigma_deg
            );
            if !m.contains(Point2::new(north, east)) {
                println!("  warning: the initial fix lies outside the mask");
            }
        }
        None => println!("  no initial position: the sonar localises in the whole map first; heading {heading}"),
    }
    let preview = preview.unwrap_or_else(|| file.with_file_name(format!("{}-preview.png", file_stem(file))));
    save_png(&m.preview(1024), &preview)?;
    println!("wrote {}", preview.display());
    Ok(())
}

/// A map file and its structure mask.
pub struct LoadedMap {
    config: MapConfig,
    mask: Arc<OverheadMap>,
}

pub fn load_map(path: &Path) -> Result<LoadedMap> {
    let config = MapConfig::load(path)?;
    let mask = config
        .load_mask()?
        .with_context(|| format!("{}: names neither overhead_mask nor [outlines]", path.display()))?;
    Ok(LoadedMap { config, mask: Arc::new(mask) })
}

/// Anchoring at the map's fix, with the overhead-image factors of `overhead` or without them
/// (the baseline).
pub fn map_aiding(map: &LoadedMap, overhead: Option<&OverheadConfig>) -> Result<MapAiding> {
    let source = match overhead {
        Some(c) => {
            if let (_, Some(note)) = c.effective() {
                eprintln!("note: {note}");
            }
            Some(OverheadSource { map: map.mask.clone(), registration: c.registration()? })
        }
        None => None,
    };
    Ok(MapAiding { fix: map.config.initial_fix(), overhead: source, clock: Box::new(MonotonicClock::start()) })
}
