//! The simulator's commands: `oislam sim`, `oislam dataset`, `oislam world`.

use anyhow::{Context, Result, bail};
use clap::Subcommand;
use indicatif::{ProgressBar, ProgressStyle};
use oislam::eval::pictures::world_picture;
use oislam::sim::dataset::{DatasetConfig, SampleMaker, world_mask, write_dataset};
use oislam::sim::export::write_simulation;
use oislam::sim::overhead::CameraModel;
use oislam::sim::{BUILTIN_WORLDS, MissionConfig, resolve_trajectory, resolve_world};
use oislam::slam::driver::SlamConfig;
use std::path::{Path, PathBuf};

#[derive(Subcommand)]
pub enum WorldCommand {
    /// The built-in world names.
    List,
    /// A picture of a world: overhead view with underwater outlines (and a trajectory).
    Show {
        world: String,
        #[arg(long)]
        out: PathBuf,
        #[arg(long)]
        trajectory: Option<String>,
        /// Metres per pixel.
        #[arg(long, default_value_t = 0.25)]
        resolution: f64,
    },
    /// Write a world as a world file.
    Export {
        world: String,
        #[arg(long)]
        out: PathBuf,
    },
}

pub fn dataset(world: &str, config: DatasetConfig, image_resolution: f64, out: &Path) -> Result<()> {
    if !(0.02..=1.0).contains(&image_resolution) {
        bail!("--image-resolution {image_resolution} m/pixel is outside 0.02..=1");
    }
    if config.samples == 0 {
        bail!("--samples must be at least 1");
    }
    if !(0.0..=20.0).contains(&config.max_offset_m) || !(0.0..=90.0).contains(&config.max_offset_deg) {
        bail!("--max-offset-m must be within 0..=20 and --max-offset-deg within 0..=90");
    }
    let (samples, seed) = (config.samples, config.seed);
    let world = resolve_world(world)?;
    let mask = world_mask(&world, image_resolution);
    let maker = SampleMaker::new(&world, &mask, &MissionConfig::default(), &SlamConfig::default(), config);
    let threads = std::thread::available_parallelism().map_or(1, |n| n.get());
    eprintln!("{samples} samples of {:?}, seed {seed}, on {threads} threads", world.name);
    let bar = ProgressBar::new(samples as u64).with_style(
        ProgressStyle::with_template("{bar:40} {pos}/{len} {elapsed_precise} eta {eta}").expect("valid template"),
    );
    let index = write_dataset(&maker, out, threads, |done| bar.set_position(done as u64))?;
    bar.finish_and_clear();
    let points: usize = index.samples.iter().map(|s| s.points).sum();
    println!(
        "{} samples, {:.0} CFAR points each on average; wrote {} in {}",
        index.samples.len(),
        points as f64 / index.samples.len().max(1) as f64,
        index.files.join(", "),
        out.display()
    );
    Ok(())
}

pub fn simulate(
    world: &str,
    trajectory: &str,
    seed: u64,
    config: Option<&Path>,
    image_resolution: f64,
    out: &Path,
) -> Result<()> {
    if !(0.02..=5.0).contains(&image_resolution) {
        bail!("--image-resolution {image_resolution} m/pixel is outside 0.02..=5");
    }
    let world = resolve_world(world)?;
    let mut cfg: MissionConfig = match config {
        Some(p) => toml::from_str(&std::fs::read_to_string(p).with_context(|| format!("reading {}", p.display()))?)
            .with_context(|| format!("{}: invalid mission configuration", p.display()))?,
        None => MissionConfig::default(),
    };
    cfg.seed = seed;
    let trajectory = resolve_trajectory(trajectory, &world, seed)?;
    eprintln!(
        "simulating {:?} in {:?}: {:.0} m at {:.1} m/s, seed {seed}",
        trajectory.name,
        world.name,
        trajectory.length(),
        trajectory.speed_mps
    );
    let bar = ProgressBar::new(1000).with_style(
        ProgressStyle::with_template("{bar:40} {percent:>3}% {elapsed_precise} eta {eta}").expect("valid template"),
    );
    let camera = CameraModel { resolution_m: image_resolution, seed, ..CameraModel::default() };
    let summary = write_simulation(&world, &trajectory, &cfg, &camera, out, |f| bar.set_position((f * 1000.0) as u64))?;
    bar.finish_and_clear();
    println!(
        "mission time {:.1} s, {:.0} m flown; {} bytes recorded",
        summary.duration_s, summary.length_m, summary.bytes
    );
    for (stream, n) in &summary.records {
        println!("  {stream:<14} {n:>8} records");
    }
    println!("wrote {} in {}", summary.files.join(", "), out.display());
    Ok(())
}

pub fn world_command(cmd: WorldCommand) -> Result<()> {
    match cmd {
        WorldCommand::List => {
            for name in BUILTIN_WORLDS {
                let w = resolve_world(name)?;
                println!("{name:<14} {} objects  {}", w.objects.len(), w.description);
            }
        }
        WorldCommand::Show { world, out, trajectory, resolution } => {
            if !(0.02..=5.0).contains(&resolution) {
                bail!("--resolution {resolution} m/pixel is outside 0.02..=5");
            }
            let w = resolve_world(&world)?;
            let route = trajectory.map(|t| resolve_trajectory(&t, &w, 0)).transpose()?.map(|t| t.route());
            world_picture(&w, resolution, route.as_deref())
                .save(&out)
                .with_context(|| format!("writing {}", out.display()))?;
            println!("wrote {}", out.display());
        }
        WorldCommand::Export { world, out } => {
            let w = resolve_world(&world)?;
            std::fs::write(&out, w.to_toml()).with_context(|| format!("writing {}", out.display()))?;
            println!("wrote {}", out.display());
        }
    }
    Ok(())
}
