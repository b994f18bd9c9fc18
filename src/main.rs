//! The `oislam` command line.

use anyhow::{Context, Result, bail};
use clap::{Parser, Subcommand};
use indicatif::{ProgressBar, ProgressStyle};
use oislam::clock::{MonotonicClock, StageClock};
use oislam::companion::config::CompanionConfig;
use oislam::companion::replay::Aided;
use oislam::companion::view::LiveView;
use oislam::companion::web;
use oislam::eval::metrics::{Trajectory, evaluate, evaluate_laps};
use oislam::eval::pictures::{Track, overlay_picture, ping_fan_picture, ping_polar_picture, save_png, world_picture};
use oislam::geometry::Point2;
use oislam::overhead::tiles::MapTiles;
use oislam::overhead::{MapConfig, OverheadConfig, OverheadMap, OverheadSource, RegistrationKind};
use oislam::record::import::{import_mavlink_raw, import_oculus_dump, import_tlog};
use oislam::record::{RecordReader, RecordWriter, Stream};
use oislam::sim::dataset::{DatasetConfig, SampleMaker, world_mask, write_dataset};
use oislam::sim::export::write_simulation;
use oislam::sim::overhead::CameraModel;
use oislam::sim::{BUILTIN_WORLDS, MissionConfig, resolve_trajectory, resolve_world};
use oislam::slam::driver::{Link, SlamConfig};
use oislam::slam::offline::{MapAiding, OfflineRun, run_recording};
use oislam::slam::report::{SlamReport, report, write_outputs};
use oislam::sonar::protocol::Message;
use oislam::sonar::{Framer, PolarImage};
use std::path::{Path, PathBuf};
use std::sync::Arc;

#[derive(Parser)]
#[command(name = "oislam", version, about = "Overhead-image-aided sonar SLAM for a BlueROV2")]
struct Cli {
    #[command(subcommand)]
    command: Command,
}

#[derive(Subcommand)]
enum Command {
    /// The built-in default: simulate the `fly-through-lr` mission in `val-marina` and write
    /// its recording, ground truth, overhead imagery and pictures.
    Demo {
        #[arg(long, default_value = "out/demo")]
        out: PathBuf,
        /// The 2.7 km long-distance mission (ten laps of `val-loop`) instead of the fly-throughs.
        #[arg(long)]
        long: bool,
        #[arg(long, default_value_t = 0)]
        seed: u64,
        /// How the proposed method registers keyframes to the map.
        #[arg(long, value_enum, default_value_t)]
        registration: RegistrationKind,
    },
    /// Simulate a mission and write its recording and ground truth.
    Sim {
        /// Built-in world name or world file.
        #[arg(long, default_value = "val-marina")]
        world: String,
        /// Named trajectory (fly-through-lr, fly-through-rl, long-distance, random) or file.
        #[arg(long, default_value = "fly-through-lr")]
        trajectory: String,
        #[arg(long, default_value_t = 0)]
        seed: u64,
        /// Mission configuration (TOML, sections of `MissionConfig`); defaults otherwise.
        #[arg(long)]
        config: Option<PathBuf>,
        /// Metres per pixel of the overhead image and its mask.
        #[arg(long, default_value_t = 0.1)]
        image_resolution: f64,
        #[arg(long)]
        out: PathBuf,
    },
    /// Training data for the synthetic-overhead-image network (the paper's protocol): the
    /// candidate image at a randomly offset pose and the CFAR image in, the candidate image at
    /// the true pose as the label.
    Dataset {
        /// Built-in world name or world file.
        #[arg(long)]
        world: String,
        #[arg(long, default_value_t = 5000)]
        samples: usize,
        #[arg(long, default_value_t = 0)]
        seed: u64,
        /// Largest in-plane offset of the carving pose from the true pose, metres (the paper: 5).
        #[arg(long, default_value_t = 5.0)]
        max_offset_m: f64,
        /// Largest heading offset of the carving pose, degrees (the paper: 22).
        #[arg(long, default_value_t = 22.0)]
        max_offset_deg: f64,
        /// Metres per pixel of the rendered mask.
        #[arg(long, default_value_t = 0.1)]
        image_resolution: f64,
        #[arg(long)]
        out: PathBuf,
    },
    /// Worlds: list, picture, export as a file.
    World {
        #[command(subcommand)]
        command: WorldCommand,
    },
    /// Render one ping of a recording as PNGs (`<out>-polar.png`, `<out>-fan.png`).
    Ping {
        recording: PathBuf,
        /// Index of the ping in the recording, from 0.
        #[arg(long, default_value_t = 0)]
        index: usize,
        #[arg(long)]
        out: PathBuf,
        /// Width of the fan picture, pixels.
        #[arg(long, default_value_t = 800)]
        width: u32,
    },
    /// Summarise a recording: metadata, records per stream, time span, damage.
    Record { recording: PathBuf },
    /// Run sonar SLAM over a recording and write trajectories, map, graph and report.
    Slam {
        recording: PathBuf,
        /// The map file (georeference, class mask, initial fix): overhead-image factors on, the
        /// graph in the map frame.
        #[arg(long)]
        map: Option<PathBuf>,
        /// The baseline without overhead-image factors (anchored at the map's fix if one is given).
        #[arg(long)]
        no_oi: bool,
        /// How keyframes are registered to the map (overrides the configuration's
        /// `[overhead] registration`): the sonar points directly where they register and the
        /// paper's network elsewhere (hybrid), the network alone, or the sonar points alone.
        #[arg(long)]
        registration: Option<RegistrationKind>,
        /// SLAM configuration (TOML, sections of `SlamConfig`); defaults otherwise.
        #[arg(long)]
        config: Option<PathBuf>,
        #[arg(long)]
        out: PathBuf,
    },
    /// The companion on the vehicle: MAVLink to and from ArduSub, the Oculus over Ethernet,
    /// SLAM, the recorder. Stops on SIGINT/SIGTERM and writes its last state into --out.
    Run {
        #[arg(long)]
        config: PathBuf,
        #[arg(long, default_value = "out/run")]
        out: PathBuf,
        /// Serve the pilot's web page here (overrides [http] listen; on by default).
        #[arg(long, conflicts_with = "no_http")]
        http: Option<String>,
        /// No web page.
        #[arg(long)]
        no_http: bool,
        /// Log level: error, warn, info, debug, trace.
        #[arg(long, default_value = "info")]
        log: tracing::Level,
    },
    /// A recording through the runtime's code path, time from the recording, as fast as the CPU
    /// allows: the same outputs as `oislam slam`, plus the estimates that would have gone out.
    Replay {
        /// A recording, a MAVLink telemetry log (.tlog), a raw MAVLink capture or a raw Oculus
        /// TCP dump.
        recording: PathBuf,
        /// The sonar side of a tlog: a raw Oculus TCP dump, spaced at --sonar-rate-hz from the
        /// tlog's start.
        #[arg(long)]
        sonar_dump: Option<PathBuf>,
        #[arg(long, default_value_t = 5.0)]
        sonar_rate_hz: f64,
        /// Companion configuration (its [slam] section drives SLAM); defaults otherwise.
        #[arg(long)]
        config: Option<PathBuf>,
        #[arg(long, default_value = "out/replay")]
        out: PathBuf,
        /// Serve the pilot's web page over the replay here (e.g. 127.0.0.1:8095); the replay
        /// then keeps --speed and the page stays up after it until Ctrl-C.
        #[arg(long)]
        http: Option<String>,
        /// Times real time, with --http (as fast as the CPU allows without it).
        #[arg(long, default_value_t = 1.0, requires = "http")]
        speed: f64,
    },
    /// The paper's metrics of a TUM trajectory against ground truth.
    Eval { estimate: PathBuf, ground_truth: PathBuf },
    /// Turn other recordings into ours: a MAVLink telemetry log (`.tlog`) or a raw Oculus TCP dump.
    Import {
        #[command(subcommand)]
        source: ImportSource,
    },
    /// Overhead maps (`oislam slam --map`, the `[map]` of the companion configuration).
    Map {
        #[command(subcommand)]
        command: MapCommand,
    },
    /// The companion configuration (`oislam run --config`).
    Config {
        #[command(subcommand)]
        command: ConfigCommand,
    },
}

#[derive(Subcommand)]
enum ImportSource {
    /// A QGroundControl / MAVProxy telemetry log.
    Tlog {
        file: PathBuf,
        #[arg(long)]
        out: PathBuf,
    },
    /// A raw MAVLink capture of a serial link (`cat /dev/ttyACM0 > dump.bin`): frames back to
    /// back without times, timed from the autopilot's boot-time fields.
    MavlinkRaw {
        file: PathBuf,
        #[arg(long)]
        out: PathBuf,
    },
    /// Oculus messages as received on TCP, back to back (e.g. `oc_client -o`).
    Oculus {
        file: PathBuf,
        /// The dump has no times: messages are spaced at this rate.
        #[arg(long, default_value_t = 5.0)]
        rate_hz: f64,
        #[arg(long)]
        out: PathBuf,
    },
}

#[derive(Subcommand)]
enum MapCommand {
    /// Load a map file and its mask, print what they hold and write a preview PNG.
    Check {
        file: PathBuf,
        /// Where the preview goes (default: beside the map file, `<name>-preview.png`).
        #[arg(long)]
        preview: Option<PathBuf>,
    },
}

#[derive(Subcommand)]
enum ConfigCommand {
    /// Validate a configuration file and print every problem at once.
    Check { file: PathBuf },
}

#[derive(Subcommand)]
enum WorldCommand {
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

fn main() -> std::process::ExitCode {
    // Errors are for people: the message and its causes, without a backtrace.
    match run(Cli::parse()) {
        Ok(()) => std::process::ExitCode::SUCCESS,
        Err(e) => {
            eprintln!("error: {e:#}");
            std::process::ExitCode::FAILURE
        }
    }
}

fn run(cli: Cli) -> Result<()> {
    match cli.command {
        Command::Demo { out, long, seed, registration } => demo(&out, long, seed, registration),
        Command::Sim { world, trajectory, seed, config, image_resolution, out } => {
            simulate(&world, &trajectory, seed, config.as_deref(), image_resolution, &out)
        }
        Command::Dataset { world, samples, seed, max_offset_m, max_offset_deg, image_resolution, out } => {
            let config = DatasetConfig { samples, seed, max_offset_m, max_offset_deg, ..DatasetConfig::default() };
            dataset(&world, config, image_resolution, &out)
        }
        Command::World { command } => world_command(command),
        Command::Ping { recording, index, out, width } => render_ping(&recording, index, &out, width),
        Command::Record { recording } => record_info(&recording),
        Command::Slam { recording, map, no_oi, registration, config, out } => {
            let mut config = load_slam_config(config.as_deref())?;
            if let Some(kind) = registration {
                config.overhead.registration = kind;
            }
            let aiding = match &map {
                Some(m) => Some(map_aiding(&load_map(m)?, (!no_oi).then_some(&config.overhead))?),
                None if no_oi => None,
                None => bail!("overhead-image factors need a map: give --map MAP.toml, or --no-oi for the baseline"),
            };
            let run = run_slam(&recording, config.clone(), aiding)?;
            print_metrics(&run.1);
            write_outputs(&run.0, &config, &run.1, &out).with_context(|| format!("writing {}", out.display()))?;
            println!(
                "wrote keyframes.tum, dead_reckoning.tum, map.csv, graph.g2o, config.toml, report.json in {}",
                out.display()
            );
            Ok(())
        }
        Command::Import { source } => import(source),
        Command::Run { config, out, log, http, no_http } => run_companion(&config, &out, log, http, no_http),
        Command::Replay { recording, sonar_dump, sonar_rate_hz, config, out, http, speed } => {
            anyhow::ensure!(
                sonar_rate_hz > 0.0 && sonar_rate_hz <= 100.0,
                "--sonar-rate-hz {sonar_rate_hz} must be in (0, 100]"
            );
            anyhow::ensure!(speed > 0.0 && speed.is_finite(), "--speed {speed} must be above 0");
            let interval_ns = (1e9 / sonar_rate_hz) as u64;
            let page = http.map(|addr| (addr, speed));
            replay(&recording, sonar_dump.as_deref(), interval_ns, config.as_deref(), &out, page)
        }
        Command::Map { command: MapCommand::Check { file, preview } } => map_check(&file, preview),
        Command::Config { command: ConfigCommand::Check { file } } => {
            let c = CompanionConfig::load(&file)?;
            println!(
                "{}: ok (autopilot {}, sonar {} at {} m with {} beams, output {:?} at {} Hz)",
                file.display(),
                c.autopilot.connection,
                c.sonar.address,
                c.sonar.range_m,
                c.sonar.beams,
                c.output.message,
                c.output.rate_hz
            );
            Ok(())
        }
        Command::Eval { estimate, ground_truth } => {
            let m = evaluate(&Trajectory::load_tum(&estimate)?, &Trajectory::load_tum(&ground_truth)?)?;
            println!("{}", serde_json::to_string_pretty(&m)?);
            Ok(())
        }
    }
}

/// The main job on the built-in default: simulate the two fly-throughs of `val-marina` (or the
/// long-distance mission), run the proposed method (overhead-image factors) and the baseline
/// (the same SLAM without them, anchored at the same initial fix) on the same recordings,
/// print the paper's Table I and draw each mission's overlay.
fn demo(out: &Path, long: bool, seed: u64, registration: RegistrationKind) -> Result<()> {
    let missions: &[(&str, &str)] = if long {
        &[("val-loop", "long-distance")]
    } else {
        &[("val-marina", "fly-through-lr"), ("val-marina", "fly-through-rl")]
    };
    let mut config = SlamConfig::default();
    config.overhead.registration = registration;
    let mut rows = Vec::new();
    let mut lap_tables = Vec::new();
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
        let mut lines: Vec<_> = proposed
            .slam
            .global
            .accepted
            .iter()
            .map(|m| (m.pose.translation(), proposed.slam.values.at(m.key).translation(), [255, 0, 255]))
            .collect();
        lines.extend(proposed.slam.links.iter().filter_map(|l| match l {
            Link::Loop { from, to } => {
                Some((kp.poses[*from].translation(), kp.poses[*to].translation(), [255, 140, 0]))
            }
            _ => None,
        }));
        let tracks =
            [Track { trajectory: &kb, colour: [255, 60, 60] }, Track { trajectory: &kp, colour: [255, 220, 0] }];
        let img = overlay_picture(&world, 0.2, &proposed.truth, &tracks, &proposed.slam.map_points(), &lines);
        save_png(&img, &dir.join("overlay.png"))?;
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
            lap_tables.push((trajectory.to_string(), csv));
        }
        rows.push((trajectory.to_string(), reports.into_iter().map(|(_, r)| r).collect::<Vec<_>>()));
    }
    println!();
    println!(
        "{:<16} {:<9} {:>9} {:>9} {:>10} {:>10} {:>12}",
        "mission", "method", "MAE m", "RMSE m", "MAE deg", "RMSE deg", "map MAE m"
    );
    for (mission, reps) in &rows {
        for (name, r) in ["proposed", "baseline"].iter().zip(reps) {
            let (Some(m), Some(a)) = (&r.slam_metrics, &r.slam_absolute_metrics) else { continue };
            println!(
                "{mission:<16} {name:<9} {:>9.3} {:>9.3} {:>10.2} {:>10.2} {:>12.3}",
                m.position_mae_m, m.position_rmse_m, m.yaw_mae_deg, m.yaw_rmse_deg, a.position_mae_m
            );
        }
    }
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
        "errors relative to the first keyframe (the paper's Table I) and in the map frame; in each mission folder: \
         proposed.tum, baseline.tum, ground_truth.tum, overlay.png (green truth, yellow proposed, red baseline, \
         cyan sonar map, magenta overhead-image factors from the measured pose to the estimate, orange loop closures, \
         white bar 10 m) under {}",
        out.display()
    );
    Ok(())
}

fn map_check(file: &Path, preview: Option<PathBuf>) -> Result<()> {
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
        "  classes: water {:.1} %, structure {:.1} %, vessel {:.1} % (vessels move: they only check the direct registration)",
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
    println!(
        "  initial fix north {:.2} m, east {:.2} m, heading {:.1} deg (sigma {} m, {} deg)",
        c.initial_north_m, c.initial_east_m, c.initial_heading_deg, c.initial_sigma_m, c.initial_sigma_deg
    );
    let fix = Point2::new(c.initial_north_m, c.initial_east_m);
    if !m.contains(fix) {
        println!("  warning: the initial fix lies outside the mask");
    }
    let preview = preview.unwrap_or_else(|| file.with_file_name(format!("{}-preview.png", file_stem(file))));
    save_png(&m.preview(1024), &preview)?;
    println!("wrote {}", preview.display());
    Ok(())
}

fn import(source: ImportSource) -> Result<()> {
    let (file, out) = match &source {
        ImportSource::Tlog { file, out }
        | ImportSource::MavlinkRaw { file, out }
        | ImportSource::Oculus { file, out, .. } => (file, out),
    };
    let input =
        std::io::BufReader::new(std::fs::File::open(file).with_context(|| format!("reading {}", file.display()))?);
    let mut meta = serde_json::Map::new();
    meta.insert("imported_from".into(), file.display().to_string().into());
    let output =
        std::io::BufWriter::new(std::fs::File::create(out).with_context(|| format!("writing {}", out.display()))?);
    let writer = RecordWriter::new(output, &out.display().to_string(), 0, meta)?;
    let summary = match source {
        ImportSource::Tlog { .. } => import_tlog(input, writer)?,
        ImportSource::MavlinkRaw { .. } => import_mavlink_raw(input, writer)?,
        ImportSource::Oculus { rate_hz, .. } => {
            if !(0.1..=100.0).contains(&rate_hz) {
                bail!("--rate-hz {rate_hz} is outside 0.1..=100");
            }
            import_oculus_dump(input, writer, 0, (1e9 / rate_hz) as u64)?
        }
    };
    println!(
        "wrote {} records to {} ({} bytes skipped as garbage)",
        summary.records,
        out.display(),
        summary.skipped_bytes
    );
    if summary.interpolated > 0 {
        println!(
            "{} of them carry no boot time of their own and were timed between their neighbours",
            summary.interpolated
        );
    }
    Ok(())
}

fn run_companion(config: &Path, out: &Path, level: tracing::Level, http: Option<String>, no_http: bool) -> Result<()> {
    use std::io::IsTerminal;
    tracing_subscriber::fmt()
        .with_max_level(level)
        .with_writer(std::io::stderr)
        .with_ansi(std::io::stderr().is_terminal())
        .with_target(false)
        .init();
    let mut config = CompanionConfig::load(config)?;
    if let Some(addr) = http {
        (config.http.enabled, config.http.listen) = (true, addr);
    }
    if no_http {
        config.http.enabled = false;
    }
    let summary = oislam::companion::runtime::run(config.clone(), None)?;
    let rep = report(&summary.run, summary.recording.as_deref().unwrap_or(Path::new("-")), 0.0);
    write_outputs(&summary.run, &config.effective_slam(), &rep, out)
        .with_context(|| format!("writing {}", out.display()))?;
    std::fs::write(out.join("estimates.csv"), estimates_csv(&summary.estimates))
        .with_context(|| format!("writing {}", out.display()))?;
    eprintln!(
        "{} keyframes, {} estimates sent; recording {}{}; last state in {}",
        rep.keyframes,
        summary.estimates.len(),
        summary.recording.as_ref().map_or("none".into(), |p| p.display().to_string()),
        summary.recording_failure.map_or(String::new(), |f| format!(" (failed: {f})")),
        out.display()
    );
    Ok(())
}

fn estimates_csv(estimates: &[oislam::autopilot::output::PositionEstimate]) -> String {
    let mut s = String::from("time_usec,north,east,depth,yaw,var_north,var_east,var_yaw,reset_counter\n");
    for e in estimates {
        let c = &e.planar_covariance;
        s.push_str(&format!(
            "{},{:.4},{:.4},{:.3},{:.5},{:.5},{:.5},{:.7},{}\n",
            e.time_usec,
            e.north,
            e.east,
            e.depth,
            e.yaw,
            c[(0, 0)],
            c[(1, 1)],
            c[(2, 2)],
            e.reset_counter
        ));
    }
    s
}

/// Peak resident memory of this process (Linux), MB.
fn peak_memory_mb() -> Option<f64> {
    let status = std::fs::read_to_string("/proc/self/status").ok()?;
    let line = status.lines().find(|l| l.starts_with("VmHWM:"))?;
    Some(line.split_whitespace().nth(1)?.parse::<f64>().ok()? / 1024.0)
}

fn replay(
    recording: &Path,
    sonar_dump: Option<&Path>,
    sonar_interval_ns: u64,
    config: Option<&Path>,
    out: &Path,
    page: Option<(String, f64)>,
) -> Result<()> {
    let config = match config {
        Some(p) => CompanionConfig::load(p)?,
        None => CompanionConfig::default(),
    };
    let size = std::fs::metadata(recording).with_context(|| format!("reading {}", recording.display()))?.len();
    if let (Some(_), (_, Some(note))) = (&config.map, config.effective_slam().overhead.effective()) {
        eprintln!("note: {note}");
    }
    let aided = Aided::load(config.clone()).context("the configured map")?;
    let web = page.map(|(addr, speed)| WebView::start(&addr, &aided, speed)).transpose()?;
    let bar = ProgressBar::new(size.max(1)).with_style(
        ProgressStyle::with_template("replay {bar:40} {percent:>3}% {elapsed_precise} eta {eta}")
            .expect("valid template"),
    );
    if web.is_some() {
        bar.set_draw_target(indicatif::ProgressDrawTarget::hidden());
    }
    let start = MonotonicClock::start();
    let mut paced = web;
    let r = oislam::companion::replay::replay_file(
        recording,
        sonar_dump,
        sonar_interval_ns,
        aided,
        Box::new(start.clone()),
        |p| {
            bar.set_position(p.offset);
            if let Some(w) = paced.as_mut() {
                w.keep_pace(&p, p.offset >= size);
            }
        },
    )?;
    bar.finish_and_clear();
    let wall = start.now_s();
    for w in &r.run.warnings {
        eprintln!("warning: {w}");
    }
    let rep = report(&r.run, recording, wall);
    print_metrics(&rep);
    write_outputs(&r.run, &config.effective_slam(), &rep, out).with_context(|| format!("writing {}", out.display()))?;
    std::fs::write(out.join("estimates.csv"), estimates_csv(&r.estimates))
        .with_context(|| format!("writing {}", out.display()))?;
    std::fs::write(out.join("notices.log"), r.notices.join("\n") + "\n")
        .with_context(|| format!("writing {}", out.display()))?;
    println!(
        "{} bytes would have gone to the autopilot; {} notices in notices.log",
        r.bytes_to_autopilot,
        r.notices.len()
    );
    println!(
        "{} estimates ({} resets, {} held), {:.1} s of recording in {:.1} s = {:.0}x real time, peak memory {} MB",
        r.estimates.len(),
        r.estimate_stats.resets,
        r.estimate_stats.held_jumps + r.estimate_stats.held_non_finite,
        rep.duration_s,
        wall,
        rep.duration_s / wall.max(1e-9),
        peak_memory_mb().map_or("?".into(), |m| format!("{m:.0}"))
    );
    println!(
        "wrote keyframes.tum, dead_reckoning.tum, map.csv, graph.g2o, config.toml, report.json, estimates.csv, notices.log in {}",
        out.display()
    );
    if let Some(w) = paced {
        w.linger();
    }
    Ok(())
}

/// The pilot's page over a replay: its server on a runtime of its own, the replay held to
/// `speed` times the recording's pace, a snapshot every half second of record time.
struct WebView {
    runtime: tokio::runtime::Runtime,
    views: tokio::sync::watch::Sender<std::sync::Arc<LiveView>>,
    speed: f64,
    start: Option<(u64, std::time::Instant)>,
    last_view: Option<u64>,
}

impl WebView {
    fn start(addr: &str, aided: &Aided, speed: f64) -> Result<Self> {
        let runtime = tokio::runtime::Builder::new_multi_thread().worker_threads(1).enable_all().build()?;
        let listener = runtime.block_on(web::bind(addr))?;
        let (tiles, why) = MapTiles::of_map(aided.overhead.as_ref().map(|s| &s.map), aided.config.map.as_ref());
        if let Some(why) = why {
            eprintln!("warning: web view: {why}");
        }
        let root = web::web_root(aided.config.http.web_root.as_deref());
        if root.is_none() {
            eprintln!("warning: the page's files (web/) were not found: only /state and /events answer");
        }
        let (views, view) = tokio::sync::watch::channel(std::sync::Arc::new(LiveView::default()));
        println!("web view on http://{}/ at {speed}x", listener.local_addr()?);
        let stopped = async {
            let _ = tokio::signal::ctrl_c().await;
        };
        runtime.spawn(web::serve(listener, view, tiles, root, stopped));
        Ok(Self { runtime, views, speed, start: None, last_view: None })
    }

    /// Sleeps until the wall clock has caught up with the record at `speed`; publishes a
    /// snapshot every half second of record time, and after the `last` record.
    fn keep_pace(&mut self, p: &oislam::companion::replay::ReplayProgress<'_>, last: bool) {
        let (t0, wall0) = *self.start.get_or_insert((p.t_ns, std::time::Instant::now()));
        let due = std::time::Duration::from_secs_f64(p.t_ns.saturating_sub(t0) as f64 * 1e-9 / self.speed);
        if let Some(ahead) = due.checked_sub(wall0.elapsed()) {
            std::thread::sleep(ahead);
        }
        if last || self.last_view.is_none_or(|l| p.t_ns.saturating_sub(l) as f64 * 1e-9 >= web::VIEW_INTERVAL_S) {
            self.last_view = Some(p.t_ns);
            self.views.send_replace(std::sync::Arc::new(p.core.view()));
        }
    }

    /// The replay is over: the page keeps its last snapshot until Ctrl-C.
    fn linger(self) {
        println!("replay done; the page stays up until Ctrl-C");
        self.runtime.block_on(async {
            let _ = tokio::signal::ctrl_c().await;
        });
    }
}

fn load_slam_config(path: Option<&Path>) -> Result<SlamConfig> {
    match path {
        Some(p) => Ok(toml::from_str(&std::fs::read_to_string(p).with_context(|| format!("reading {}", p.display()))?)
            .with_context(|| format!("{}: invalid SLAM configuration", p.display()))?),
        None => Ok(SlamConfig::default()),
    }
}

/// A map file and its structure mask.
struct LoadedMap {
    config: MapConfig,
    mask: Arc<OverheadMap>,
}

fn load_map(path: &Path) -> Result<LoadedMap> {
    let config = MapConfig::load(path)?;
    let mask = config
        .load_mask()?
        .with_context(|| format!("{}: names neither overhead_mask nor [outlines]", path.display()))?;
    Ok(LoadedMap { config, mask: Arc::new(mask) })
}

/// Anchoring at the map's fix, with the overhead-image factors of `overhead` or without them
/// (the baseline).
fn map_aiding(map: &LoadedMap, overhead: Option<&OverheadConfig>) -> Result<MapAiding> {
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

fn run_slam(recording: &Path, config: SlamConfig, aiding: Option<MapAiding>) -> Result<(OfflineRun, SlamReport)> {
    let size = std::fs::metadata(recording).with_context(|| format!("reading {}", recording.display()))?.len();
    let bar = ProgressBar::new(size.max(1)).with_style(
        ProgressStyle::with_template("slam {bar:40} {percent:>3}% {elapsed_precise} eta {eta}")
            .expect("valid template"),
    );
    let start = MonotonicClock::start();
    let run = run_recording(recording, config, aiding, Box::new(start.clone()), |off| bar.set_position(off))?;
    bar.finish_and_clear();
    for w in &run.warnings {
        eprintln!("warning: {w}");
    }
    let rep = report(&run, recording, start.now_s());
    Ok((run, rep))
}

fn print_metrics(r: &SlamReport) {
    println!(
        "{} pings, {} keyframes; SSM {} accepted; loops {} accepted, {} candidates; {:.1} s of data in {:.1} s",
        r.sonar_pings,
        r.keyframes,
        r.stats.ssm_accepted,
        r.stats.loops_accepted,
        r.stats.nssm_candidates,
        r.duration_s,
        r.wall_time_s
    );
    if let (Some(d), Some(s)) = (&r.dead_reckoning_metrics, &r.slam_metrics) {
        println!("{:<16} {:>10} {:>10} {:>10} {:>10} {:>10}", "", "MAE m", "RMSE m", "MAE deg", "RMSE deg", "ATE m");
        for (name, m) in [("dead reckoning", d), ("sonar SLAM", s)] {
            println!(
                "{name:<16} {:>10.3} {:>10.3} {:>10.2} {:>10.2} {:>10.3}",
                m.position_mae_m, m.position_rmse_m, m.yaw_mae_deg, m.yaw_rmse_deg, m.ate_rmse_m
            );
        }
    }
    if let Some(a) = &r.slam_absolute_metrics {
        println!(
            "in the map frame: position MAE {:.3} m, RMSE {:.3} m, max {:.3} m; yaw MAE {:.2} deg",
            a.position_mae_m, a.position_rmse_m, a.position_max_m, a.yaw_mae_deg
        );
    }
    if let Some(o) = &r.overhead {
        let g = &r.global_factors;
        println!(
            "overhead-image factors: {} queries, {} registered {:?}; {} accepted, rejected {:?}",
            o.queries, o.registered, o.rejected, g.accepted, g.rejected
        );
    }
}

fn dataset(world: &str, config: DatasetConfig, image_resolution: f64, out: &Path) -> Result<()> {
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

fn simulate(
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

fn world_command(cmd: WorldCommand) -> Result<()> {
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

fn render_ping(recording: &Path, index: usize, out: &Path, width: u32) -> Result<()> {
    if !(64..=4096).contains(&width) {
        bail!("--width {width} is outside 64..=4096");
    }
    let mut framer = Framer::new();
    let mut seen = 0;
    for rec in RecordReader::open(recording)? {
        let rec = rec?;
        if rec.stream != Stream::OculusTcp {
            continue;
        }
        framer.push(&rec.payload);
        while let Ok(Some(frame)) = framer.next_frame() {
            if let Ok(Message::SimplePing(p)) = Message::decode(&frame) {
                if seen == index {
                    let img = PolarImage::from(&*p);
                    let polar = out.with_file_name(format!("{}-polar.png", file_stem(out)));
                    let fan = out.with_file_name(format!("{}-fan.png", file_stem(out)));
                    save_png(&ping_polar_picture(&img), &polar)?;
                    save_png(&ping_fan_picture(&img, width), &fan)?;
                    println!("ping {} (id {}): wrote {} and {}", index, p.ping_id, polar.display(), fan.display());
                    return Ok(());
                }
                seen += 1;
            }
        }
    }
    bail!("{}: has {seen} pings; no ping {index}", recording.display())
}

fn file_stem(p: &Path) -> String {
    p.file_stem().map(|s| s.to_string_lossy().into_owned()).unwrap_or_else(|| "ping".into())
}

fn record_info(recording: &Path) -> Result<()> {
    let mut reader = RecordReader::open(recording)?;
    println!("metadata: {}", serde_json::Value::Object(reader.metadata()?.clone()));
    let mut counts = std::collections::BTreeMap::<String, (u64, u64)>::new();
    let (mut first, mut last) = (None, 0);
    let mut damage = None;
    for rec in reader.by_ref() {
        match rec {
            Ok(r) => {
                first.get_or_insert(r.t_ns);
                last = r.t_ns;
                let e = counts.entry(format!("{:?}", r.stream)).or_default();
                e.0 += 1;
                e.1 += r.payload.len() as u64;
            }
            Err(e) => damage = Some(e),
        }
    }
    for (s, (n, b)) in &counts {
        println!("{s:<14} {n:>8} records {b:>12} bytes");
    }
    if let Some(f) = first {
        println!("time span {:.3} s", (last - f) as f64 * 1e-9);
    }
    if let Some(text) = oislam::record::damage_summary(reader.damage()) {
        println!("{text}");
    }
    if let Some(off) = reader.truncated_tail {
        println!(
            "the last record is cut off at byte {off} (the recording was interrupted); everything before it is intact"
        );
    }
    if let Some(e) = damage {
        bail!("{e}");
    }
    Ok(())
}
