//! `oislam sim`: a mission written to a folder: the recording, the ground truth (TUM), the
//! overhead image and mask with their world files, the world and trajectory files, and a
//! preview picture.

use super::mission::{MissionConfig, SIM_EPOCH_UNIX_NS, run_mission};
use super::overhead::{CameraModel, relief_of, render_overhead};
use super::trajectory::Trajectory;
use super::world::{ObjectClass, World};
use crate::eval::pictures::{save_png, world_picture};
use crate::overhead::{MapConfig, write_georeference_files};
use crate::record::{GroundTruth, RecordError, RecordWriter, Stream};
use rand::SeedableRng;
use rand_chacha::ChaCha8Rng;
use rand_distr::{Distribution, Normal};
use std::collections::BTreeMap;
use std::io::{BufWriter, Write};
use std::path::{Path, PathBuf};
use thiserror::Error;

#[derive(Debug, Error)]
pub enum ExportError {
    #[error("{path}: {source}")]
    Io { path: PathBuf, source: std::io::Error },
    #[error("{path}: {source}")]
    Image { path: PathBuf, source: image::ImageError },
    #[error(transparent)]
    Record(#[from] RecordError),
}

/// What a simulation wrote.
#[derive(Debug, Clone, serde::Serialize)]
pub struct SimSummary {
    pub duration_s: f64,
    pub length_m: f64,
    pub records: BTreeMap<String, u64>,
    pub bytes: u64,
    pub files: Vec<String>,
}

fn io(path: &Path) -> impl FnOnce(std::io::Error) -> ExportError + '_ {
    move |source| ExportError::Io { path: path.into(), source }
}

/// One line of a TUM trajectory: `t x y z qx qy qz qw`, NED, yaw about the down axis; `t` on
/// the companion's monotonic clock, like every time in the recording.
pub fn tum_line(t_s: f64, g: &GroundTruth) -> String {
    let (s, c) = (g.yaw / 2.0).sin_cos();
    format!("{t_s:.6} {:.6} {:.6} {:.6} 0 0 {s:.9} {c:.9}", g.north, g.east, g.depth)
}

/// The map file of a simulated mission: the mask and image written beside it, how the camera
/// took them, and the initial fix as the paper has it, the true start perturbed by sigma 1 m and
/// 1 deg (seeded).
pub fn simulated_map(world: &World, camera: &CameraModel, start: GroundTruth, seed: u64) -> MapConfig {
    let mut rng = ChaCha8Rng::seed_from_u64(seed ^ 0x0F1C_5EED);
    let unit = Normal::new(0.0, 1.0).expect("unit normal");
    let mut n = || unit.sample(&mut rng);
    MapConfig {
        georef: world.georef,
        overhead_image: Some("overhead.png".into()),
        overhead_mask: Some("overhead_mask.png".into()),
        outlines: None,
        colours: Default::default(),
        relief: Some(relief_of(world, camera)),
        initial_north_m: Some(start.north + n()),
        initial_east_m: Some(start.east + n()),
        initial_heading_deg: Some(start.yaw.to_degrees() + n()),
        initial_sigma_m: 1.0,
        initial_sigma_deg: 1.0,
    }
}

/// The world's static structures as GeoJSON in WGS84, one feature per object with its kind
/// (what an OpenStreetMap export of the harbour's piers and quays gives).
pub fn outlines_geojson(world: &World) -> String {
    use geojson::{Feature, FeatureCollection, Geometry, GeometryValue};
    let features = world
        .objects
        .iter()
        .filter(|o| o.class == ObjectClass::Structure)
        .map(|o| {
            let polygons: Vec<Vec<Vec<Vec<f64>>>> = o
                .above_water
                .iter()
                .map(|s| {
                    let mut ring: Vec<Vec<f64>> = s
                        .to_polygon(24)
                        .vertices
                        .iter()
                        .map(|v| {
                            let (lat, lon) = world.georef.ned_to_geodetic(world.georef.local_to_ned(*v));
                            vec![lon, lat]
                        })
                        .collect();
                    if let Some(first) = ring.first().cloned() {
                        ring.push(first);
                    }
                    vec![ring]
                })
                .collect();
            let mut properties = serde_json::Map::new();
            properties.insert("id".into(), o.id.clone().into());
            properties.insert("man_made".into(), o.kind.clone().into());
            Feature {
                geometry: Some(Geometry::new(GeometryValue::new_multi_polygon(polygons))),
                properties: Some(properties),
                ..Feature::default()
            }
        })
        .collect();
    FeatureCollection { features, bbox: None, foreign_members: None }.to_string()
}

/// The files `write_overhead_map` writes.
pub const MAP_FILES: [&str; 8] = [
    "overhead.png",
    "overhead.pgw",
    "overhead.prj",
    "overhead_mask.png",
    "overhead_mask.pgw",
    "overhead_mask.prj",
    "outlines.geojson",
    "map.toml",
];

/// Renders the world's overhead image and mask into `dir` with their world files, and returns
/// the map (paths relative to `dir`) with the perturbed initial fix of a mission starting at
/// `start`.
pub fn write_overhead_map(
    world: &World,
    camera: &CameraModel,
    start: GroundTruth,
    seed: u64,
    dir: &Path,
) -> Result<MapConfig, ExportError> {
    let overhead = render_overhead(world, camera);
    for (name, img) in [("overhead.png", &overhead.rgb), ("overhead_mask.png", &overhead.mask)] {
        let p = dir.join(name);
        img.save(&p).map_err(|source| ExportError::Image { path: p.clone(), source })?;
        write_georeference_files(&p, &overhead.grid, &world.georef).map_err(io(&p))?;
    }
    let p = dir.join("outlines.geojson");
    std::fs::write(&p, outlines_geojson(world)).map_err(io(&p))?;
    Ok(simulated_map(world, camera, start, seed))
}

pub fn write_simulation(
    world: &World,
    trajectory: &Trajectory,
    config: &MissionConfig,
    camera: &CameraModel,
    out: &Path,
    progress: impl FnMut(f64),
) -> Result<SimSummary, ExportError> {
    std::fs::create_dir_all(out).map_err(io(out))?;
    let mut files = Vec::new();
    let mut file = |name: &str| {
        files.push(name.to_string());
        out.join(name)
    };
    let rec_path = file("mission.oisrec");
    let mut meta = serde_json::Map::new();
    meta.insert("world".into(), world.name.clone().into());
    meta.insert("trajectory".into(), trajectory.name.clone().into());
    meta.insert("seed".into(), config.seed.into());
    meta.insert("georef".into(), serde_json::to_value(world.georef).expect("georef serialises"));
    meta.insert("mission".into(), serde_json::to_value(config).expect("config serialises"));
    let f = std::fs::File::create(&rec_path).map_err(io(&rec_path))?;
    let name = rec_path.display().to_string();
    let mut writer = RecordWriter::new(BufWriter::with_capacity(1 << 20, f), &name, SIM_EPOCH_UNIX_NS, meta)?;
    let tum_path = file("ground_truth.tum");
    let mut tum = BufWriter::new(std::fs::File::create(&tum_path).map_err(io(&tum_path))?);
    let mut records: BTreeMap<String, u64> = BTreeMap::new();
    let mut bytes = 0u64;
    let mut first_t: Option<u64> = None;
    let mut start: Option<GroundTruth> = None;
    let mut last_t = 0u64;
    let mut error: Option<ExportError> = None;
    run_mission(
        world,
        trajectory,
        config,
        |a| {
            if error.is_some() {
                return;
            }
            first_t.get_or_insert(a.t_ns);
            last_t = a.t_ns;
            *records.entry(format!("{:?}", a.stream)).or_default() += 1;
            bytes += a.bytes.len() as u64;
            if a.stream == Stream::GroundTruth
                && let Some(g) = GroundTruth::decode(&a.bytes)
            {
                start.get_or_insert(g);
                if let Err(e) = writeln!(tum, "{}", tum_line(a.t_ns as f64 * 1e-9, &g)) {
                    error = Some(ExportError::Io { path: tum_path.clone(), source: e });
                }
            }
            if let Err(e) = writer.write(a.stream, a.t_ns, &a.bytes) {
                error = Some(e.into());
            }
        },
        progress,
    );
    if let Some(e) = error {
        return Err(e);
    }
    writer.flush()?;
    tum.flush().map_err(io(&tum_path))?;

    let map = write_overhead_map(world, camera, start.unwrap_or_default(), config.seed, out)?;
    MAP_FILES.iter().for_each(|f| {
        file(f);
    });
    let map_path = out.join("map.toml");
    std::fs::write(&map_path, toml::to_string(&map).expect("map serialises")).map_err(io(&map_path))?;
    let world_path = file("world.toml");
    std::fs::write(&world_path, world.to_toml()).map_err(io(&world_path))?;
    let traj_path = file("trajectory.toml");
    std::fs::write(&traj_path, toml::to_string(trajectory).expect("trajectory serialises")).map_err(io(&traj_path))?;
    let preview = file("preview.png");
    save_png(&world_picture(world, 0.25, Some(&trajectory.route())), &preview)
        .map_err(|source| ExportError::Image { path: preview.clone(), source })?;
    let duration_s = first_t.map_or(0.0, |f| (last_t - f) as f64 * 1e-9);
    Ok(SimSummary { duration_s, length_m: trajectory.length(), records, bytes, files })
}
