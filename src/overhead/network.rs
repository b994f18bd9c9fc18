//! The paper's registration (section IV-B): a U-Net turns the candidate overhead image and the
//! keyframe's CFAR image (two channels on the candidate grid) into the synthetic overhead image,
//! the static structure as seen from the sonar's true pose; the outlines of the synthetic image
//! inside the fan are then aligned to the candidate's outlines like the direct registration's
//! sonar points. The network runs in ONNX Runtime through `ort`, loading the library from the
//! `onnxruntime` Python wheel at run time.

use super::candidate::{CANDIDATE_COLUMNS, CANDIDATE_ROWS, CandidateImage, outline_points};
use super::registration::{
    AlignmentConfig, OutlineAlignment, Outlines, OverheadRegistration, Registration, Rejection, StageSeconds,
};
use crate::clock::{StageClock, timed};
use crate::geometry::{Mat3, Tangent};
use crate::slam::projection::voxel_downsample;
use ort::session::Session;
use ort::value::Tensor;
use serde::{Deserialize, Serialize};
use std::path::{Path, PathBuf};
use std::sync::{Mutex, OnceLock};
use thiserror::Error;

/// The ONNX Runtime release whose library `ort`'s API level (`api-31`) needs.
pub const ONNXRUNTIME_VERSION: &str = "1.31.1";
/// The shipped model's file name under `models/`.
pub const SHIPPED_MODEL: &str = "oislam-unet.onnx";

#[derive(Debug, Error)]
pub enum NetworkError {
    #[error(
        "the ONNX Runtime library (libonnxruntime.so, version {ONNXRUNTIME_VERSION}) was not found in {}; \
         install it with `.ci/setup` or `python3 -m pip install onnxruntime=={ONNXRUNTIME_VERSION}`, \
         or point ORT_DYLIB_PATH at the library; `--registration direct` needs no network",
        searched.join(", ")
    )]
    RuntimeMissing { searched: Vec<String> },
    #[error("ONNX Runtime: {0}")]
    Runtime(String),
    #[error("the network model {SHIPPED_MODEL} was not found in {}; train it with models/train/train.py or name it in `[overhead.network] model`", searched.join(", "))]
    ModelMissing { searched: Vec<String> },
    #[error("{path}: {message}")]
    Model { path: PathBuf, message: String },
    #[error("network inference: {0}")]
    Inference(String),
}

#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields, default)]
pub struct NetworkConfig {
    /// The ONNX model; the shipped `models/oislam-unet.onnx` when not given.
    pub model: Option<PathBuf>,
    /// Cells of the synthetic image at or above this structure probability are structure
    /// (0.7: on the val-marina fly-throughs, 0.5 gave more factors that were further off).
    pub structure_probability: f32,
    /// Threads of one inference (the SLAM and the runtime keep the rest).
    pub threads: usize,
    /// CFAR points a keyframe needs: a network shown (nearly) no sonar returns can only echo
    /// the candidate back, which would confirm any estimate.
    pub min_sonar_points: usize,
    /// Added to the alignment's covariance (sigmas: m, m, rad): the synthetic image is the
    /// network's guess, and the outline ICP's information does not know how good it is. What
    /// the shipped network's accepted factors err by on the val-marina fly-throughs.
    pub sigma_floor: [f64; 3],
}

impl Default for NetworkConfig {
    fn default() -> Self {
        Self {
            model: None,
            structure_probability: 0.7,
            threads: 2,
            min_sonar_points: 10,
            sigma_floor: [0.3, 0.3, 0.012],
        }
    }
}

/// Folders the shipped model may sit under: the working directory, the executable's folder and
/// its parents (a `target/release/oislam` in a checkout), and the checkout it was built in.
fn project_folders() -> Vec<PathBuf> {
    let mut dirs = vec![PathBuf::from(".")];
    if let Ok(exe) = std::env::current_exe() {
        dirs.extend(exe.ancestors().skip(1).take(4).map(Path::to_path_buf));
    }
    dirs.push(PathBuf::from(env!("CARGO_MANIFEST_DIR")));
    dirs
}

/// Where the ONNX Runtime library is: ORT_DYLIB_PATH, beside the executable, or in the
/// `onnxruntime` package that `python3` imports (what `.ci/setup` installs).
pub fn find_onnxruntime() -> Result<PathBuf, NetworkError> {
    let mut searched = Vec::new();
    if let Some(p) = std::env::var_os("ORT_DYLIB_PATH") {
        let p = PathBuf::from(p);
        if p.is_file() {
            return Ok(p);
        }
        searched.push(format!("ORT_DYLIB_PATH={}", p.display()));
    }
    let in_folder = |dir: &Path| -> Option<PathBuf> {
        let mut names: Vec<PathBuf> = std::fs::read_dir(dir)
            .ok()?
            .filter_map(|e| e.ok().map(|e| e.path()))
            .filter(|p| p.file_name().and_then(|n| n.to_str()).is_some_and(|n| n.starts_with("libonnxruntime.so")))
            .collect();
        names.sort();
        names.pop()
    };
    if let Some(dir) = std::env::current_exe().ok().as_deref().and_then(Path::parent) {
        if let Some(p) = in_folder(dir) {
            return Ok(p);
        }
        searched.push(dir.display().to_string());
    }
    let package = std::process::Command::new("python3")
        .args(["-c", "import onnxruntime, os; print(os.path.dirname(onnxruntime.__file__))"])
        .output()
        .ok()
        .filter(|o| o.status.success())
        .map(|o| PathBuf::from(String::from_utf8_lossy(&o.stdout).trim()).join("capi"));
    if let Some(p) = package.as_deref().and_then(in_folder) {
        return Ok(p);
    }
    searched.push("python3's onnxruntime package".into());
    Err(NetworkError::RuntimeMissing { searched })
}

/// The shipped model, or the configured one.
pub fn find_model(config: &NetworkConfig) -> Result<PathBuf, NetworkError> {
    if let Some(p) = &config.model {
        return if p.is_file() {
            Ok(p.clone())
        } else {
            Err(NetworkError::ModelMissing { searched: vec![p.display().to_string()] })
        };
    }
    let candidates: Vec<PathBuf> =
        project_folders().into_iter().map(|d| d.join("models").join(SHIPPED_MODEL)).collect();
    candidates.iter().find(|p| p.is_file()).cloned().ok_or_else(|| NetworkError::ModelMissing {
        searched: candidates.iter().map(|p| p.display().to_string()).collect(),
    })
}

/// The ONNX Runtime environment: one per process (the library is loaded once), made on first use.
fn environment() -> Result<&'static ort::environment::Environment, NetworkError> {
    static ENVIRONMENT: OnceLock<Result<ort::environment::Environment, String>> = OnceLock::new();
    let made = ENVIRONMENT.get_or_init(|| {
        let path = find_onnxruntime().map_err(|e| e.to_string())?;
        let at = |e: &dyn std::fmt::Display| format!("{}: {e}", path.display());
        ort::init_from(&path).map_err(|e| at(&e))?.with_name("oislam").build().map_err(|e| at(&e))
    });
    made.as_ref().map_err(|message| NetworkError::Runtime(message.clone()))
}

/// The U-Net in an ONNX Runtime session: `(N, 2, 128, 256)` inputs (candidate structure, CFAR
/// image, as 0/1) to the `(N, 2, 128, 256)` two-class softmax.
pub struct SyntheticImageNetwork {
    session: Mutex<Session>,
}

impl SyntheticImageNetwork {
    pub fn load(model: &Path, threads: usize) -> Result<Self, NetworkError> {
        // The library first: a missing library is the likelier problem and its error says more.
        let env = environment()?;
        let bad = |e: ort::Error| NetworkError::Model { path: model.into(), message: e.to_string() };
        let session = Session::builder(env)
            .map_err(bad)?
            .with_intra_threads(threads.max(1))
            .map_err(|e| bad(e.into()))?
            .with_inter_threads(1)
            .map_err(|e| bad(e.into()))?
            .commit_from_file(model)
            .map_err(bad)?;
        // The input's shape is fixed but for the batch; the output's is checked on each run (an
        // exported bilinear resize leaves it symbolic).
        let shape = |o: &ort::value::Outlet| o.dtype().tensor_shape().map(|s| s.iter().copied().collect::<Vec<i64>>());
        let input = session.inputs().first().and_then(shape);
        let grid = [2, CANDIDATE_ROWS as i64, CANDIDATE_COLUMNS as i64];
        let fits = input.as_deref().is_some_and(|s| s.len() == 4 && s[1..] == grid);
        if session.inputs().len() != 1 || session.outputs().len() != 1 || !fits {
            return Err(NetworkError::Model {
                path: model.into(),
                message: format!(
                    "expected one input of shape (N, 2, {CANDIDATE_ROWS}, {CANDIDATE_COLUMNS}) and one output, found inputs {:?} and {} outputs",
                    session.inputs().iter().map(shape).collect::<Vec<_>>(),
                    session.outputs().len()
                ),
            });
        }
        Ok(Self { session: Mutex::new(session) })
    }

    /// Runs `batch` samples laid out as the model's input (N, 2, rows, columns); returns the
    /// softmax in the same layout.
    pub fn run(&self, input: Vec<f32>, batch: usize) -> Result<Vec<f32>, NetworkError> {
        let n = 2 * CANDIDATE_ROWS * CANDIDATE_COLUMNS;
        if input.len() != batch * n {
            return Err(NetworkError::Inference(format!("{} input values for {batch} samples", input.len())));
        }
        let bad = |e: ort::Error| NetworkError::Inference(e.to_string());
        let tensor = Tensor::from_array(([batch, 2, CANDIDATE_ROWS, CANDIDATE_COLUMNS], input)).map_err(bad)?;
        let mut session = self.session.lock().map_err(|_| NetworkError::Inference("session poisoned".into()))?;
        let outputs = session.run(ort::inputs![tensor]).map_err(bad)?;
        let (_, data) = outputs[0].try_extract_tensor::<f32>().map_err(bad)?;
        if data.len() != batch * n {
            return Err(NetworkError::Inference(format!("{} output values for {batch} samples", data.len())));
        }
        Ok(data.to_vec())
    }

    /// The synthetic overhead image of `candidate`: structure probability per cell, row-major.
    pub fn synthesize(&self, candidate: &CandidateImage) -> Result<Vec<f32>, NetworkError> {
        let cells = CANDIDATE_ROWS * CANDIDATE_COLUMNS;
        let mut input = Vec::with_capacity(2 * cells);
        input.extend(candidate.structure.iter().map(|&v| v as f32));
        input.extend(candidate.cfar.iter().map(|&v| v as f32));
        let mut out = self.run(input, 1)?;
        Ok(out.split_off(cells))
    }
}

/// The paper's registration: outlines of the synthetic image inside the fan, aligned to the
/// candidate's outlines.
pub struct NetworkRegistration {
    network: SyntheticImageNetwork,
    alignment: OutlineAlignment,
    structure_probability: f32,
    min_sonar_points: usize,
    sigma_floor: [f64; 3],
}

impl NetworkRegistration {
    pub fn load(config: &NetworkConfig, alignment: AlignmentConfig) -> Result<Self, NetworkError> {
        let model = find_model(config)?;
        Ok(Self {
            network: SyntheticImageNetwork::load(&model, config.threads)?,
            alignment: OutlineAlignment::new(alignment),
            structure_probability: config.structure_probability,
            min_sonar_points: config.min_sonar_points,
            sigma_floor: config.sigma_floor,
        })
    }
}

impl OverheadRegistration for NetworkRegistration {
    fn name(&self) -> &'static str {
        "network"
    }

    fn register(
        &self,
        candidate: &CandidateImage,
        clock: &dyn StageClock,
    ) -> (Result<Registration, Rejection>, StageSeconds) {
        let mut seconds = Vec::new();
        if candidate.points.len() < self.min_sonar_points {
            return (Err("too few sonar points"), seconds);
        }
        let (probability, dt) = timed(clock, || self.network.synthesize(candidate));
        let Ok(probability) = probability else { return (Err("network failed"), seconds) };
        seconds.push(("network", dt));
        let (source, dt) = timed(clock, || {
            let synthetic: Vec<u8> = probability.iter().map(|&p| (p >= self.structure_probability) as u8).collect();
            voxel_downsample(
                &outline_points(&candidate.grid, &synthetic, Some(&candidate.inside)),
                self.alignment.config().voxel_size_m,
            )
        });
        seconds.push(("synthetic outline", dt));
        let r = self
            .alignment
            .align(self.name(), &source, candidate, Outlines::Structure, clock, &mut seconds)
            .and_then(|mut r| {
                let f = self.sigma_floor;
                let floor = Mat3::from_diagonal(&Tangent::new(f[0] * f[0], f[1] * f[1], f[2] * f[2]));
                let covariance =
                    (r.information + Mat3::identity() * 1e-9).try_inverse().ok_or("degenerate information")?;
                r.information = (covariance + floor).try_inverse().ok_or("degenerate information")?;
                Ok(r)
            });
        (r, seconds)
    }
}
