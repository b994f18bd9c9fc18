//! Helpers shared by the integration tests.
#![allow(dead_code)]

use oislam::geometry::Point2;
use oislam::sim::Trajectory;
use std::path::{Path, PathBuf};
use std::process::{Child, Command, Stdio};
use std::time::{Duration, Instant};

/// `shared/data/<rel>` beside the checkout (or under `$OISLAM_SHARED_DATA`), or `None` with a
/// note that the calling test is skipped: a fresh clone without the data still passes.
pub fn shared_data(rel: &str) -> Option<PathBuf> {
    let base = std::env::var_os("OISLAM_SHARED_DATA")
        .map(PathBuf::from)
        .unwrap_or_else(|| PathBuf::from(env!("CARGO_MANIFEST_DIR")).join("../shared/data"));
    let p = base.join(rel);
    if p.exists() {
        Some(p)
    } else {
        eprintln!("SKIPPED: {} not found (shared data absent)", p.display());
        None
    }
}

/// An empty directory `name` under cargo's scratch space for integration tests
/// (`target/tmp`): emptied at the start of each run, so a failed run's files are there to look
/// at until the next run, and runs never pile up.
pub fn scratch_dir(name: &str) -> PathBuf {
    let dir = Path::new(env!("CARGO_TARGET_TMPDIR")).join(name);
    if dir.exists() {
        std::fs::remove_dir_all(&dir).expect("scratch directory removable");
    }
    std::fs::create_dir_all(&dir).expect("scratch directory creatable");
    dir
}

/// fly-through-lr of val-marina, seed 1, simulated into `dir` (recording, overhead image, mask,
/// `map.toml` with the perturbed fix): the mission the overhead-factor and localisation tests
/// share.
pub fn simulate_fly_through_lr_seed_1(dir: &Path) -> oislam::overhead::MapConfig {
    use oislam::sim::overhead::CameraModel;
    let world = oislam::sim::builtin_world("val-marina").unwrap();
    let trajectory = oislam::sim::resolve_trajectory("fly-through-lr", &world, 1).unwrap();
    let config = oislam::sim::MissionConfig { seed: 1, ..Default::default() };
    let camera = CameraModel { seed: 1, ..Default::default() };
    oislam::sim::export::write_simulation(&world, &trajectory, &config, &camera, dir, |_| {}).unwrap();
    oislam::overhead::MapConfig::load(&dir.join("map.toml")).unwrap()
}

/// A short run up one of val-marina's channels: about 75 s of mission, enough keyframes to
/// compare two ways of running the same recording.
pub fn channel_trajectory() -> Trajectory {
    Trajectory::through(
        "channel",
        2.0,
        0.8,
        vec![Point2::new(30.0, 52.0), Point2::new(47.0, 46.0), Point2::new(47.0, 16.0), Point2::new(51.0, 16.0)],
    )
}

/// A child process killed when the test lets go of it, passing or failing.
pub struct Reaper(pub Child);

impl Drop for Reaper {
    fn drop(&mut self) {
        let _ = self.0.kill();
        let _ = self.0.wait();
    }
}

/// The `oislam-hil` binary beside `oislam`, or `None` with a note that the test is skipped.
pub fn hil_binary() -> Option<PathBuf> {
    let p = PathBuf::from(env!("CARGO_BIN_EXE_oislam")).with_file_name("oislam-hil");
    if p.exists() {
        Some(p)
    } else {
        eprintln!("SKIPPED: {} not built (run cargo test --workspace)", p.display());
        None
    }
}

/// Waits up to 20 s for the file a harness writes once its ports are bound (then a moment for
/// the write to finish).
pub fn wait_for_file(path: &Path, writer: &str) {
    let deadline = Instant::now() + Duration::from_secs(20);
    while !path.exists() {
        assert!(Instant::now() < deadline, "{writer} wrote no {}", path.display());
        std::thread::sleep(Duration::from_millis(50));
    }
    std::thread::sleep(Duration::from_millis(100));
}

/// The real `oislam run` on `dir/companion.toml`, writing its last state to `dir/run-out`.
pub fn spawn_companion(dir: &Path) -> Reaper {
    let child = Command::new(env!("CARGO_BIN_EXE_oislam"))
        .current_dir(dir)
        .args(["run", "--config", "companion.toml", "--out", "run-out"])
        .stderr(Stdio::null())
        .spawn()
        .unwrap();
    Reaper(child)
}
