//! The `oislam` command line: the list of commands; each lives in `commands/`.

mod commands;

use anyhow::Result;
use clap::{Parser, Subcommand};
use oislam::overhead::RegistrationKind;
use oislam::sim::dataset::DatasetConfig;
use std::path::PathBuf;

use commands::map::MapCommand;
use commands::record::ImportSource;
use commands::run::ConfigCommand;
use commands::sim::WorldCommand;
use commands::{demo, map, record, replay, run, sim, slam};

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
    /// Summarise a recording: source, tool, start, records per stream, time span, damage.
    Record {
        recording: PathBuf,
        /// Print the recording's whole metadata (the configuration it ran with) as JSON first.
        #[arg(long)]
        json: bool,
    },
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
        Command::Demo { out, long, seed, registration } => demo::demo(&out, long, seed, registration),
        Command::Sim { world, trajectory, seed, config, image_resolution, out } => {
            sim::simulate(&world, &trajectory, seed, config.as_deref(), image_resolution, &out)
        }
        Command::Dataset { world, samples, seed, max_offset_m, max_offset_deg, image_resolution, out } => {
            let config = DatasetConfig { samples, seed, max_offset_m, max_offset_deg, ..DatasetConfig::default() };
            sim::dataset(&world, config, image_resolution, &out)
        }
        Command::World { command } => sim::world_command(command),
        Command::Ping { recording, index, out, width } => record::render_ping(&recording, index, &out, width),
        Command::Record { recording, json } => record::record_info(&recording, json),
        Command::Slam { recording, map, no_oi, registration, config, out } => {
            slam::slam(&recording, map.as_deref(), no_oi, registration, config.as_deref(), &out)
        }
        Command::Import { source } => record::import(source),
        Command::Run { config, out, log, http, no_http } => run::run_companion(&config, &out, log, http, no_http),
        Command::Replay { recording, sonar_dump, sonar_rate_hz, config, out, http, speed } => {
            replay::replay(&recording, sonar_dump.as_deref(), sonar_rate_hz, config.as_deref(), &out, http, speed)
        }
        Command::Map { command: MapCommand::Check { file, preview } } => map::map_check(&file, preview),
        Command::Config { command: ConfigCommand::Check { file } } => run::config_check(&file),
        Command::Eval { estimate, ground_truth } => slam::eval(&estimate, &ground_truth),
    }
}
