//! Training data for the synthetic-overhead-image network, the paper's protocol (section IV-B):
//! at random collision-free poses, a keyframe's CFAR image and the candidate image carved at the
//! pose moved by a random in-plane offset are the two input channels; the candidate image
//! carved at the true pose is the label. The carving is the one the SLAM uses, and the points
//! go through the SLAM's own CFAR and projection, gathered over a keyframe's pings as the
//! driver gathers them.

use super::mission::MissionConfig;
use super::overhead::{CameraModel, relief_of, render_overhead};
use super::sonar::{AcousticScene, PingGeometry, SonarSynthesizer, speed_of_sound};
use super::world::World;
use crate::geometry::{Point2, Pose2};
use crate::overhead::OverheadMap;
use crate::overhead::candidate::{CANDIDATE_COLUMNS, CANDIDATE_ROWS, CandidateImage, carve};
use crate::slam::cfar::Cfar;
use crate::slam::driver::SlamConfig;
use crate::slam::projection::Projector;
use rand::{Rng, SeedableRng};
use rand_chacha::ChaCha8Rng;
use serde::{Deserialize, Serialize};
use std::io::Write;
use std::path::{Path, PathBuf};
use thiserror::Error;

#[derive(Debug, Error)]
pub enum DatasetError {
    #[error("{path}: {source}")]
    Io { path: PathBuf, source: std::io::Error },
    #[error("{world}: no collision-free pose sees structure after {tries} tries")]
    NoPose { world: String, tries: usize },
}

#[derive(Debug, Clone, Copy, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields, default)]
pub struct DatasetConfig {
    pub samples: usize,
    pub seed: u64,
    /// Largest in-plane offset of the carving pose from the true pose (the paper: 5 m, 22 deg).
    pub max_offset_m: f64,
    pub max_offset_deg: f64,
    /// Clearance of the vehicle from every structure and hull, metres.
    pub min_clearance_m: f64,
    /// Share of the fan that must be structure at the true pose: a pose looking at open water
    /// teaches nothing and is never registered.
    pub min_structure_share: f64,
    /// Vehicle depth range, metres.
    pub min_depth_m: f64,
    pub max_depth_m: f64,
    /// Vehicle speed range while the keyframe's pings were taken, m/s.
    pub min_speed_mps: f64,
    pub max_speed_mps: f64,
}

impl Default for DatasetConfig {
    fn default() -> Self {
        Self {
            samples: 5000,
            seed: 0,
            max_offset_m: 5.0,
            max_offset_deg: 22.0,
            min_clearance_m: 2.0,
            min_structure_share: 0.01,
            min_depth_m: 1.5,
            max_depth_m: 3.5,
            min_speed_mps: 0.3,
            max_speed_mps: 1.0,
        }
    }
}

/// One sample: where it was taken, where the candidate was carved, and the inputs and label.
#[derive(Debug, Clone, PartialEq)]
pub struct Sample {
    /// The sonar's true pose and the carving pose, map frame (NED).
    pub sonar_pose: Pose2,
    pub carving_pose: Pose2,
    /// Channel 0: the candidate's structure at the carving pose; channel 1: the CFAR image.
    pub candidate: CandidateImage,
    /// The candidate's structure at the true pose.
    pub label: Vec<u8>,
}

/// Everything a sample is made with, prepared once per world.
pub struct SampleMaker<'a> {
    world: &'a World,
    map: &'a OverheadMap,
    scene: AcousticScene,
    synthesizer: SonarSynthesizer,
    cfar: Cfar,
    projector: Projector,
    mounting: super::sonar::SonarMounting,
    sonar_rate_hz: f64,
    /// Pings a keyframe gathers (the driver's `aggregate_pings`).
    pings_per_keyframe: usize,
    config: DatasetConfig,
}

impl<'a> SampleMaker<'a> {
    pub fn new(
        world: &'a World,
        map: &'a OverheadMap,
        mission: &MissionConfig,
        slam: &SlamConfig,
        config: DatasetConfig,
    ) -> Self {
        let fire = mission.fire();
        let depth = 0.5 * (config.min_depth_m + config.max_depth_m);
        let sound_speed = speed_of_sound(mission.sonar.water_temperature_c, fire.salinity, depth);
        Self {
            world,
            map,
            scene: AcousticScene::of_mission(world, &mission.sonar),
            synthesizer: SonarSynthesizer::new(mission.sonar, fire, sound_speed),
            cfar: Cfar::new(slam.cfar),
            projector: Projector::new(slam.projection),
            mounting: mission.mounting,
            sonar_rate_hz: mission.sonar_rate_hz,
            pings_per_keyframe: slam.keyframe.aggregate_pings.max(1),
            config,
        }
    }

    /// Sample `index`: its own random stream of the seed, so samples do not depend on each
    /// other or on how many threads make them.
    pub fn sample(&self, index: usize) -> Result<Sample, DatasetError> {
        let mut rng = ChaCha8Rng::seed_from_u64(self.config.seed);
        rng.set_stream(index as u64);
        let c = &self.config;
        let e = self.world.extent;
        let tries = 20_000;
        let heading = Pose2::new(0.0, 0.0, self.world.georef.x_axis_heading_deg.to_radians());
        let fan = self.synthesizer.fan();
        for _ in 0..tries {
            let local = Point2::new(rng.random_range(e.min.x..e.max.x), rng.random_range(e.min.y..e.max.y));
            if self.world.clearance(local) < c.min_clearance_m {
                continue;
            }
            let yaw_local = rng.random_range(-std::f64::consts::PI..std::f64::consts::PI);
            let vehicle_local = Pose2::new(local.x, local.y, yaw_local);
            let vehicle = heading.compose(&vehicle_local);
            let sonar_pose = self.mounting.sonar_pose(&vehicle);
            let truth = carve(self.map, sonar_pose, fan, &[]);
            if truth.on_map == 0 || truth.structure_share() < c.min_structure_share {
                continue;
            }
            let points = self.keyframe_points(&vehicle_local, &mut rng);
            let r = c.max_offset_m * rng.random::<f64>().sqrt();
            let a = rng.random_range(-std::f64::consts::PI..std::f64::consts::PI);
            let turn = rng.random_range(-c.max_offset_deg..=c.max_offset_deg).to_radians();
            let offset = Pose2::new(r * a.cos(), r * a.sin(), turn);
            let carving_pose = sonar_pose.compose(&offset);
            let candidate = carve(self.map, carving_pose, fan, &points);
            return Ok(Sample { sonar_pose, carving_pose, candidate, label: truth.structure });
        }
        Err(DatasetError::NoPose { world: self.world.name.clone(), tries })
    }

    /// A keyframe's detections in the sonar frame: the driver's gathering of its last pings,
    /// taken while the vehicle drove straight at a random speed, through the SLAM's CFAR and
    /// projection.
    fn keyframe_points(&self, vehicle_local: &Pose2, rng: &mut ChaCha8Rng) -> Vec<Point2> {
        let c = &self.config;
        let depth = rng.random_range(c.min_depth_m..=c.max_depth_m);
        let speed = rng.random_range(c.min_speed_mps..=c.max_speed_mps);
        let step = speed / self.sonar_rate_hz;
        let m = &self.mounting;
        let mut gathered = Vec::new();
        for k in (0..self.pings_per_keyframe).rev() {
            // The ping k steps back, in the keyframe's vehicle frame.
            let back = Pose2::new(-(k as f64) * step, 0.0, 0.0);
            let geometry = PingGeometry {
                pose: m.sonar_pose(&vehicle_local.compose(&back)),
                depth_m: depth + m.z_m,
                tilt_deg: m.tilt_deg,
            };
            let img = self.synthesizer.synthesize(&self.scene, &geometry, rng);
            let detections = self.cfar.detect(&img);
            gathered.extend(self.projector.points(&img, &detections).into_iter().map(|p| back.transform_point(p)));
        }
        let to_sonar = self.projector.mounting().inverse();
        self.projector.filter(&gathered).into_iter().map(|p| to_sonar.transform_point(p)).collect()
    }
}

/// The world's overhead mask as the SLAM would load it from a simulated mission's map file
/// (rendered at `resolution_m`, its relief displacement removed).
pub fn world_mask(world: &World, resolution_m: f64) -> OverheadMap {
    let camera = CameraModel { resolution_m, texture: false, ..CameraModel::default() };
    let image = render_overhead(world, &camera);
    relief_of(world, &camera).remove_from(&OverheadMap::from_mask_image(&image.mask, &image.grid, world.georef))
}

fn npy_header(shape: &[usize]) -> Vec<u8> {
    let dims: Vec<String> = shape.iter().map(|d| d.to_string()).collect();
    let dims = if dims.len() == 1 { format!("{},", dims[0]) } else { dims.join(", ") };
    let mut dict = format!("{{'descr': '|u1', 'fortran_order': False, 'shape': ({dims}), }}");
    // NPY 1.0: magic, version, u16 header length; the whole header padded to 64 bytes.
    while (10 + dict.len() + 1) % 64 != 0 {
        dict.push(' ');
    }
    dict.push('\n');
    let mut h = b"\x93NUMPY\x01\x00".to_vec();
    h.extend_from_slice(&(dict.len() as u16).to_le_bytes());
    h.extend_from_slice(dict.as_bytes());
    h
}

/// An NPY file of `u8` written one sample at a time.
struct NpyWriter {
    path: PathBuf,
    file: std::io::BufWriter<std::fs::File>,
}

impl NpyWriter {
    fn create(path: PathBuf, shape: &[usize]) -> Result<Self, DatasetError> {
        let io = |source| DatasetError::Io { path: path.clone(), source };
        let mut file = std::io::BufWriter::new(std::fs::File::create(&path).map_err(io)?);
        file.write_all(&npy_header(shape)).map_err(io)?;
        Ok(Self { path, file })
    }

    fn write(&mut self, bytes: &[u8]) -> Result<(), DatasetError> {
        self.file.write_all(bytes).map_err(|source| DatasetError::Io { path: self.path.clone(), source })
    }

    fn finish(mut self) -> Result<(), DatasetError> {
        self.file.flush().map_err(|source| DatasetError::Io { path: self.path.clone(), source })
    }
}

/// What `write_dataset` wrote, also saved as `index.json`.
#[derive(Debug, Clone, Serialize)]
pub struct DatasetIndex {
    pub world: String,
    pub config: DatasetConfig,
    pub rows: usize,
    pub columns: usize,
    /// Range of the grid and its cell sizes, metres.
    pub range_m: f64,
    pub cell_x_m: f64,
    pub cell_y_m: f64,
    pub files: Vec<&'static str>,
    /// Per sample: true sonar pose and carving pose (north, east, yaw rad), CFAR points.
    pub samples: Vec<SampleEntry>,
}

#[derive(Debug, Clone, Serialize)]
pub struct SampleEntry {
    pub sonar_pose: [f64; 3],
    pub carving_pose: [f64; 3],
    pub points: usize,
}

/// Writes `inputs.npy` (N, 2, rows, columns), `labels.npy` (N, rows, columns), `fan.npy`
/// (rows, columns: 1 inside the fan) and `index.json` to `out`, making samples on `threads`
/// threads; `progress` gets the count done.
pub fn write_dataset(
    maker: &SampleMaker,
    out: &Path,
    threads: usize,
    mut progress: impl FnMut(usize),
) -> Result<DatasetIndex, DatasetError> {
    let io = |path: &Path| {
        let path = path.to_path_buf();
        move |source| DatasetError::Io { path, source }
    };
    std::fs::create_dir_all(out).map_err(io(out))?;
    let n = maker.config.samples;
    let (rows, cols) = (CANDIDATE_ROWS, CANDIDATE_COLUMNS);
    let mut inputs = NpyWriter::create(out.join("inputs.npy"), &[n, 2, rows, cols])?;
    let mut labels = NpyWriter::create(out.join("labels.npy"), &[n, rows, cols])?;
    let mut entries = Vec::with_capacity(n);
    let mut fan_cells: Option<Vec<u8>> = None;
    let threads = threads.max(1);
    // Batches in index order: each thread makes every `threads`-th sample of the batch.
    let batch = 64 * threads;
    for start in (0..n).step_by(batch) {
        let end = (start + batch).min(n);
        let made: Vec<Result<Sample, DatasetError>> = std::thread::scope(|s| {
            let handles: Vec<_> = (0..threads)
                .map(|t| {
                    s.spawn(move || (start + t..end).step_by(threads).map(|i| maker.sample(i)).collect::<Vec<_>>())
                })
                .collect();
            let mut per_thread: Vec<std::vec::IntoIter<_>> =
                handles.into_iter().map(|h| h.join().expect("sample threads do not panic").into_iter()).collect();
            (start..end).map(|i| per_thread[(i - start) % threads].next().expect("one per index")).collect()
        });
        for sample in made {
            let s = sample?;
            inputs.write(&s.candidate.structure)?;
            inputs.write(&s.candidate.cfar)?;
            labels.write(&s.label)?;
            fan_cells.get_or_insert_with(|| s.candidate.inside.clone());
            let pose = |p: Pose2| [p.x, p.y, p.yaw];
            entries.push(SampleEntry {
                sonar_pose: pose(s.sonar_pose),
                carving_pose: pose(s.carving_pose),
                points: s.candidate.points.len(),
            });
        }
        progress(end);
    }
    inputs.finish()?;
    labels.finish()?;
    let mut fan = NpyWriter::create(out.join("fan.npy"), &[rows, cols])?;
    fan.write(&fan_cells.unwrap_or_else(|| vec![0; rows * cols]))?;
    fan.finish()?;
    let grid = crate::overhead::candidate::SonarGrid::new(maker.synthesizer.fan());
    let index = DatasetIndex {
        world: maker.world.name.clone(),
        config: maker.config,
        rows,
        columns: cols,
        range_m: grid.fan.range_m,
        cell_x_m: grid.cell_x,
        cell_y_m: grid.cell_y,
        files: vec!["inputs.npy", "labels.npy", "fan.npy", "index.json"],
        samples: entries,
    };
    let path = out.join("index.json");
    std::fs::write(&path, serde_json::to_string_pretty(&index).expect("index serialises")).map_err(io(&path))?;
    Ok(index)
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn npy_headers_are_aligned_and_name_the_shape() {
        let h = npy_header(&[3, 2, 128, 256]);
        assert_eq!(h.len() % 64, 0);
        let text = String::from_utf8_lossy(&h[10..]);
        assert!(text.contains("'shape': (3, 2, 128, 256)"), "{text}");
        assert!(npy_header(&[7]).ends_with(b"\n") && String::from_utf8_lossy(&npy_header(&[7])).contains("(7,)"));
    }
}
