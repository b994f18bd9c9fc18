//! `oislam-hil`: emulated devices for testing `oislam run` without a vehicle.

use anyhow::{Context, Result};
use clap::{Parser, Subcommand};
use oislam::overhead::MapConfig;
use oislam::record::GroundTruth;
use oislam::sim::export::write_overhead_map;
use oislam::sim::overhead::CameraModel;
use oislam::sim::vehicle::{Vehicle, VehicleLimits};
use oislam::sim::{MissionConfig, resolve_trajectory, resolve_world};
use oislam::sim::{Trajectory, World};
use oislam_hil::ardusub::parse_params;
use oislam_hil::faults::FaultScenario;
use oislam_hil::oculus::{Endpoints, SonarEmulator};
use oislam_hil::serve::{ServeOptions, ServeReport, ServeSockets, serve};
use oislam_hil::sitl::{FollowOptions, TrackRow};
use std::net::{SocketAddr, TcpListener, UdpSocket};
use std::path::{Path, PathBuf};
use std::sync::atomic::AtomicBool;

#[derive(Parser)]
#[command(name = "oislam-hil", version, about = "Emulated devices driven by the oislam simulator")]
struct Cli {
    #[command(subcommand)]
    command: Command,
}

/// Which simulated mission: a built-in world or world file, a named trajectory or file, a seed.
#[derive(clap::Args)]
struct MissionArgs {
    #[arg(long, default_value = "val-marina")]
    world: String,
    #[arg(long, default_value = "fly-through-lr")]
    trajectory: String,
    #[arg(long, default_value_t = 0)]
    seed: u64,
}

impl MissionArgs {
    fn resolve(&self) -> Result<(World, Trajectory)> {
        let world = resolve_world(&self.world)?;
        let trajectory = resolve_trajectory(&self.trajectory, &world, self.seed)?;
        Ok((world, trajectory))
    }
}

#[derive(Subcommand)]
enum Command {
    /// The whole vehicle: an emulated ArduSub on MAVLink and an emulated M750d, driven by the
    /// simulated mission, with timed faults; a report at the end.
    Serve {
        #[command(flatten)]
        mission: MissionArgs,
        /// Mission seconds per second of wall clock.
        #[arg(long, default_value_t = 1.0)]
        speed: f64,
        /// Stop after this many mission seconds (default: the whole trajectory).
        #[arg(long)]
        duration: Option<f64>,
        /// MAVLink TCP server, as SITL's SERIAL0 (the companion connects with tcpout:).
        #[arg(long, default_value = "127.0.0.1:5760")]
        mavlink_tcp: SocketAddr,
        /// Also send MAVLink over UDP to this address (the companion listens with udpin:).
        #[arg(long)]
        mavlink_udp_to: Option<SocketAddr>,
        /// The emulated sonar's TCP data port.
        #[arg(long, default_value = "127.0.0.1:52100")]
        sonar_tcp: SocketAddr,
        /// Where its status datagrams go.
        #[arg(long, default_value = "127.0.0.1:52102")]
        sonar_status_to: SocketAddr,
        /// Fault scenario (TOML); `default` for one of each kind spread over the mission.
        #[arg(long)]
        faults: Option<String>,
        /// ArduSub parameters the emulated autopilot holds (NAME,VALUE file).
        #[arg(long)]
        params: Option<PathBuf>,
        /// Write a companion configuration for these endpoints and this mission here.
        #[arg(long)]
        companion_config: Option<PathBuf>,
        /// Where the report goes (JSON); it is also summarised on stdout.
        #[arg(long, default_value = "hil-report.json")]
        report: PathBuf,
    },
    /// An emulated Oculus M750d: status on UDP, data on TCP, images at the simulated pose.
    Sonar {
        #[command(flatten)]
        mission: MissionArgs,
        /// Mission seconds per second of wall clock.
        #[arg(long, default_value_t = 1.0)]
        speed: f64,
        /// TCP data port (the device's is 52100).
        #[arg(long, default_value = "127.0.0.1:52100")]
        tcp: SocketAddr,
        /// Where the status datagrams go (the device broadcasts to port 52102).
        #[arg(long, default_value = "127.0.0.1:52102")]
        status_to: SocketAddr,
        /// Follow ArduSub SITL instead of flying our own vehicle: read its true pose
        /// (SIM_STATE) from this MAVLink TCP port (e.g. 127.0.0.1:5762, SITL's SERIAL1) and post
        /// the DVL for it there.
        #[arg(long)]
        follow: Option<String>,
        /// With --follow: fly SITL along the trajectory (GUIDED, SET_POSITION_TARGET_LOCAL_NED).
        #[arg(long)]
        drive: bool,
        /// With --follow: stop after this many seconds.
        #[arg(long)]
        duration: Option<f64>,
        /// With --follow: also send SITL's true pose as the estimate and set the EKF origin (the
        /// reference run, without a companion).
        #[arg(long)]
        feed_truth: bool,
        /// With --drive: fly the route by hand first (ALT_HOLD, MANUAL_CONTROL), as a pilot does
        /// while the companion localises and EKF3 has no position; GUIDED from where the vehicle
        /// is once EKF3 uses external navigation.
        #[arg(long)]
        by_hand_until_nav: bool,
        /// With --follow: where the follow report goes (JSON).
        #[arg(long, default_value = "follow-report.json")]
        report: PathBuf,
    },
    /// Play a log out through a serial port as the Pixhawk sent it: a recording, a tlog or a raw
    /// MAVLink capture at the recorded pace, a recording's sonar bytes on an emulated Oculus at
    /// the same time; what the companion sends back is kept as a tlog.
    Playback {
        /// A recording, a MAVLink telemetry log (.tlog) or a raw MAVLink capture.
        log: PathBuf,
        /// The serial device to play into (e.g. one end of a USB null-modem pair).
        #[arg(long, required_unless_present = "pty", conflicts_with = "pty")]
        serial: Option<String>,
        /// Make a pseudo-terminal and play into it; its path is printed (and written into
        /// --companion-config).
        #[arg(long)]
        pty: bool,
        #[arg(long, default_value_t = 115_200)]
        baud: u32,
        /// Recorded seconds per second of wall clock.
        #[arg(long, default_value_t = 1.0)]
        speed: f64,
        /// The emulated sonar's TCP data port (a recording's sonar bytes are served there).
        #[arg(long, default_value = "127.0.0.1:52100")]
        sonar_tcp: SocketAddr,
        /// Where the recording's sonar status datagrams go.
        #[arg(long, default_value = "127.0.0.1:52102")]
        sonar_status_to: SocketAddr,
        /// Start at once instead of waiting for the companion (the pseudo-terminal opened, the
        /// sonar connected).
        #[arg(long)]
        no_wait: bool,
        /// Keep listening to the companion this long after the last record, seconds.
        #[arg(long, default_value_t = 2.0)]
        linger_s: f64,
        /// What the companion sent back, as a tlog.
        #[arg(long, default_value = "companion-sent.tlog")]
        sent: PathBuf,
        /// Write a companion configuration for this port and these sonar endpoints here.
        #[arg(long)]
        companion_config: Option<PathBuf>,
        #[arg(long, default_value = "playback-report.json")]
        report: PathBuf,
    },
    /// Where SITL must start for a trajectory: prints the `--home` / `-l` argument
    /// (lat,lon,alt,heading); optionally writes the companion configuration for SITL's ports.
    SitlHome {
        #[command(flatten)]
        mission: MissionArgs,
        /// Write a companion configuration: autopilot on SITL's TCP 5760, sonar on 52100/52102.
        #[arg(long)]
        companion_config: Option<PathBuf>,
    },
}

fn main() -> std::process::ExitCode {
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
        Command::Serve {
            mission,
            speed,
            duration,
            mavlink_tcp,
            mavlink_udp_to,
            sonar_tcp,
            sonar_status_to,
            faults,
            params,
            companion_config,
            report,
        } => {
            anyhow::ensure!(speed > 0.0 && speed <= 100.0, "--speed {speed} must be in (0, 100]");
            let (world, trajectory) = mission.resolve()?;
            let config = MissionConfig { seed: mission.seed, ..MissionConfig::default() };
            let length_s = duration.unwrap_or(trajectory.length() / trajectory.speed_mps);
            let faults = match faults.as_deref() {
                None => FaultScenario::default(),
                Some("default") => FaultScenario::default_for(length_s),
                Some(path) => FaultScenario::load(Path::new(path)).map_err(anyhow::Error::msg)?,
            };
            let params_text = match &params {
                Some(p) => std::fs::read_to_string(p).with_context(|| format!("reading {}", p.display()))?,
                None => DEFAULT_PARAMS.to_string(),
            };
            let params = parse_params(&params_text).map_err(anyhow::Error::msg)?;
            let tcp = TcpListener::bind(mavlink_tcp).with_context(|| format!("binding {mavlink_tcp}"))?;
            let udp = match mavlink_udp_to {
                Some(to) => Some((UdpSocket::bind("127.0.0.1:0")?, to)),
                None => None,
            };
            let sonar = Endpoints {
                data: TcpListener::bind(sonar_tcp).with_context(|| format!("binding {sonar_tcp}"))?,
                status: UdpSocket::bind("0.0.0.0:0")?,
                status_to: sonar_status_to,
            };
            let (mav_addr, sonar_addr) = (tcp.local_addr()?, sonar.data.local_addr()?);
            if let Some(path) = &companion_config {
                let endpoints = (mav_addr, sonar_addr, sonar_status_to);
                let text = companion_config_text(path, &world, &trajectory, mission.seed, endpoints)?;
                std::fs::write(path, text).with_context(|| format!("writing {}", path.display()))?;
            }
            println!("mavlink tcp {mav_addr} sonar tcp {sonar_addr} status to udp {sonar_status_to}");
            use std::io::Write as _;
            std::io::stdout().flush()?;
            let sockets = ServeSockets { mavlink_tcp: Some(tcp), mavlink_udp: udp, sonar };
            let options = ServeOptions { speed, duration_s: duration, faults, params };
            let r = serve(world, &trajectory, config, options, sockets, &AtomicBool::new(false))?;
            std::fs::write(&report, serde_json::to_string_pretty(&r)?)
                .with_context(|| format!("writing {}", report.display()))?;
            let mut csv =
                String::from("wall_s,sim_s,north,east,yaw,true_north,true_east,true_yaw,sigma_m,reset_counter\n");
            for e in &r.estimates {
                csv.push_str(&format!(
                    "{:.4},{:.3},{:.3},{:.3},{:.4},{:.3},{:.3},{:.4},{:.3},{}\n",
                    e.wall_s,
                    e.sim_s,
                    e.north,
                    e.east,
                    e.yaw,
                    e.true_north,
                    e.true_east,
                    e.true_yaw,
                    e.position_sigma_m(),
                    e.reset_counter
                ));
            }
            let csv_path = report.with_extension("estimates.csv");
            std::fs::write(&csv_path, csv).with_context(|| format!("writing {}", csv_path.display()))?;
            print_report(&r);
            Ok(())
        }
        Command::Playback {
            log,
            serial,
            pty: _,
            baud,
            speed,
            sonar_tcp,
            sonar_status_to,
            no_wait,
            linger_s,
            sent,
            companion_config,
            report,
        } => play(
            &log,
            serial,
            baud,
            speed,
            (sonar_tcp, sonar_status_to),
            !no_wait,
            linger_s,
            (&sent, companion_config.as_deref(), &report),
        ),
        Command::SitlHome { mission, companion_config } => {
            let (world, trajectory) = mission.resolve()?;
            if let Some(path) = &companion_config {
                let at = |p: u16| SocketAddr::from(([127, 0, 0, 1], p));
                let endpoints = (at(5760), at(52100), at(52102));
                // EKF3 fuses oislam's positions and velocities, so its ATTITUDE heading is not
                // independent of what oislam sends: dead-reckoned with, it wandered 10 deg off
                // over the route. The magnetometer (RAW_IMU, with SITL's COMPASS_DEC) is a
                // compass EKF3 has not touched; the heading follows it (docs/results.md). Its
                // error is slow (2-3 deg for minutes in some runs), so it is a bias in the graph
                // (3 deg, 300 s) that the overhead-image factors calibrate, with a white part of
                // 1 deg: as a plain 3 deg factor per keyframe the heading averaged the bias in,
                // ran 2.5 deg off between structures and stated 1.3 (the kept SITL runs replayed
                // with both: docs/results.md). SITL's gyro drifts (SIM_DRIFT_SPEED,
                // SIM_DRIFT_TIME: a ramp of 0.05 deg/s a minute, turning back after 5 minutes);
                // measured on a whole route it ran 0.03 to 0.20 deg/s off SIM_STATE's turns, so
                // the graph's gyro bias must be let to follow it (at the default 0.01 deg/s the
                // heading ran 7.6 deg off while stating 0.9).
                let text = companion_config_text(path, &world, &trajectory, mission.seed, endpoints)?
                    + "\n[slam.noise]\nheading_sigma_deg = 1.0\nheading_bias_sigma_deg = 3.0\n"
                    + "heading_bias_correlation_s = 300.0\n"
                    + "gyro_bias_sigma_deg_s = 0.25\ngyro_bias_correlation_s = 300.0\n"
                    + "\n[slam.heading]\nsource = \"magnetometer\"\n";
                std::fs::write(path, text).with_context(|| format!("writing {}", path.display()))?;
            }
            let start = Vehicle::new(&trajectory, VehicleLimits::default()).state;
            let (lat, lon) = world.georef.ned_to_geodetic(world.georef.local_to_ned(start.pose.translation()));
            let heading = (start.pose.yaw.to_degrees() + world.georef.x_axis_heading_deg).rem_euclid(360.0);
            // The home is at the sea surface; the vehicle dives to the trajectory depth.
            println!("{lat:.7},{lon:.7},0,{heading:.0}");
            Ok(())
        }
        Command::Sonar {
            mission,
            speed,
            tcp,
            status_to,
            follow,
            drive,
            duration,
            feed_truth,
            by_hand_until_nav,
            report,
        } => {
            anyhow::ensure!(speed > 0.0 && speed <= 100.0, "--speed {speed} must be in (0, 100]");
            let (world, trajectory) = mission.resolve()?;
            let config = MissionConfig { seed: mission.seed, ..MissionConfig::default() };
            let endpoints = Endpoints {
                data: TcpListener::bind(tcp).with_context(|| format!("binding {tcp}"))?,
                status: UdpSocket::bind("0.0.0.0:0")?,
                status_to,
            };
            if status_to.ip().is_unspecified() || status_to.ip().to_string().ends_with(".255") {
                endpoints.status.set_broadcast(true)?;
            }
            eprintln!("emulated M750d: data on tcp {}, status to udp {status_to}", endpoints.data.local_addr()?);
            if let Some(sitl) = follow {
                let r = oislam_hil::sitl::follow(
                    world,
                    &trajectory,
                    config,
                    &FollowOptions { sitl: sitl.clone(), drive, duration_s: duration, feed_truth, by_hand_until_nav },
                    &endpoints,
                    &AtomicBool::new(false),
                )
                .with_context(|| format!("following SITL at {sitl}"))?;
                std::fs::write(&report, serde_json::to_string_pretty(&r)?)
                    .with_context(|| format!("writing {}", report.display()))?;
                let track = report.with_extension("track.csv");
                let csv = std::iter::once(TrackRow::CSV_HEADER.to_string()).chain(r.track.iter().map(TrackRow::csv));
                std::fs::write(&track, csv.collect::<String>())
                    .with_context(|| format!("writing {}", track.display()))?;
                println!(
                    "{:.0} s ({}): {} SIM_STATE, {} pings, {} DVL reports; EKF3 on external nav at {:?} s, armed at {:?} s after {} attempts",
                    r.wall_s,
                    r.ended,
                    r.sim_states,
                    r.pings_sent,
                    r.dvl_reports,
                    r.ekf_external_nav_s,
                    r.armed_s,
                    r.arm_attempts
                );
                println!(
                    "in GUIDED from {:.1} m along the route: {:.1} m of {:.1} m planned ({:.0} %), {:.2} m/s along the route (planned {:.2}); depth error {:.2} m; cross-track {:.2} m mean, {:.2} m max",
                    r.guided_from_m,
                    r.progress_m - r.guided_from_m,
                    r.planned_m,
                    100.0 * r.covered_share,
                    r.along_track_speed_mps,
                    r.planned_speed_mps,
                    r.depth_error_mean_m,
                    r.cross_track_mean_m,
                    r.cross_track_max_m
                );
                println!(
                    "EKF3 {:.2} m from the truth ({} positions), oislam {:.2} m ({} estimates); ATTITUDE yaw {:+.2} deg off SIM_STATE's on average ({:.2} deg mean absolute), oislam's {:+.2} ({:.2}), SIM_STATE's yaw {:+.2} deg off its course; {} EKF3 lane switches",
                    r.ekf_error_mean_m,
                    r.ekf_positions,
                    r.estimate_error_mean_m,
                    r.estimates,
                    r.attitude_yaw_bias_deg,
                    r.attitude_yaw_error_mean_deg,
                    r.estimate_yaw_bias_deg,
                    r.estimate_yaw_error_mean_deg,
                    r.sim_yaw_minus_course_deg,
                    r.ekf_lane_switches
                );
                for f in &r.failures {
                    println!("not flown as planned: {f}");
                }
                return Ok(());
            }
            SonarEmulator::new(world, &trajectory, config, speed).serve(&endpoints, &AtomicBool::new(false))?;
            Ok(())
        }
    }
}

const DEFAULT_PARAMS: &str = include_str!("../../firmware-params/ardusub-4.5-extnav.params");

/// `oislam-hil playback`: opens the log and the port (or makes a pseudo-terminal), writes the
/// companion configuration for them, plays, and reports.
#[allow(clippy::too_many_arguments)]
fn play(
    log: &Path,
    serial: Option<String>,
    baud: u32,
    speed: f64,
    sonar: (SocketAddr, SocketAddr),
    wait: bool,
    linger_s: f64,
    files: (&Path, Option<&Path>, &Path),
) -> Result<()> {
    use oislam::companion::replay::{SourceKind, detect};
    use oislam::record::import::{Imported, MavlinkRawSource, TlogSource};
    use oislam::record::{RecordError, RecordReader};
    use std::io::{BufReader, BufWriter, Write as _};
    anyhow::ensure!(speed > 0.0 && speed <= 100.0, "--speed {speed} must be in (0, 100]");
    anyhow::ensure!((0.0..=600.0).contains(&linger_s), "--linger-s {linger_s} must be in 0..=600");
    let (sent_path, config_path, report_path) = files;
    let open = || std::fs::File::open(log).map(BufReader::new).with_context(|| format!("reading {}", log.display()));
    let kind = detect(log)?;
    let records: Box<dyn Iterator<Item = Result<Imported, RecordError>>> = match kind {
        SourceKind::Recording => Box::new(
            RecordReader::open(log)?
                .map(|r| r.map(|r| Imported { stream: r.stream, t_ns: r.t_ns, bytes: r.payload, offset: r.offset })),
        ),
        SourceKind::Tlog => Box::new(TlogSource::new(open()?)),
        SourceKind::MavlinkRaw => Box::new(MavlinkRawSource::new(open()?)),
        SourceKind::OculusDump => {
            anyhow::bail!("{}: an Oculus dump has no autopilot side to play through a serial port", log.display())
        }
    };
    let (port, device): (Box<dyn serialport::SerialPort>, String) = match serial {
        Some(device) => {
            let port = serialport::new(device.as_str(), baud).open().with_context(|| format!("opening {device}"))?;
            (port, device)
        }
        None => {
            let (master, slave) = serialport::TTYPort::pair().context("making a pseudo-terminal")?;
            let device = serialport::SerialPort::name(&slave).context("the pseudo-terminal has no path")?;
            // Our own hold on the other end would hide the companion's arrival (see playback).
            drop(slave);
            (Box::new(master), device)
        }
    };
    let served = if kind == SourceKind::Recording {
        let data = TcpListener::bind(sonar.0).with_context(|| format!("binding {}", sonar.0))?;
        let status = UdpSocket::bind("0.0.0.0:0")?;
        Some(oislam_hil::playback::SonarPlayback { data, status, status_to: sonar.1 })
    } else {
        None
    };
    let sonar_addr = served.as_ref().map(|s| s.data.local_addr()).transpose()?;
    if let Some(path) = config_path {
        let text = endpoint_sections("playback", &format!("serial:{device}:{baud}"), sonar_addr.map(|a| (a, sonar.1)));
        std::fs::write(path, text).with_context(|| format!("writing {}", path.display()))?;
    }
    println!(
        "playing {} ({kind:?}) at {speed}x into {device} ({baud} baud){}",
        log.display(),
        sonar_addr.map_or(String::new(), |a| format!(", sonar on tcp {a}, status to udp {}", sonar.1))
    );
    std::io::stdout().flush()?;
    let sent = std::fs::File::create(sent_path).with_context(|| format!("writing {}", sent_path.display()))?;
    let options = oislam_hil::playback::PlaybackOptions { speed, wait_for_companion: wait, linger_s };
    let waiting = || {
        println!(
            "waiting for the companion on {device}{}",
            if sonar_addr.is_some() { " and the sonar port" } else { "" }
        );
        let _ = std::io::stdout().flush();
    };
    let r =
        oislam_hil::playback::playback(records, port, served, Some(Box::new(BufWriter::new(sent))), options, waiting)?;
    std::fs::write(report_path, serde_json::to_string_pretty(&r)?)
        .with_context(|| format!("writing {}", report_path.display()))?;
    println!(
        "{:.1} s of log in {:.1} s (waited {:.1} s for the companion, largest lag {:.3} s): {} MAVLink records ({} bytes), {} sonar records ({} bytes), {} status datagrams, {} dropped",
        r.recorded_s,
        r.wall_s,
        r.waited_s,
        r.largest_lag_s,
        r.mavlink_records,
        r.mavlink_bytes,
        r.sonar_records,
        r.sonar_bytes,
        r.status_datagrams,
        r.dropped_records
    );
    let messages: Vec<String> = r.companion_messages.iter().map(|(k, v)| format!("{k} {v}")).collect();
    println!(
        "the companion sent {} frames ({}); kept in {}",
        r.companion_frames,
        messages.join(", "),
        sent_path.display()
    );
    Ok(())
}

/// A companion configuration that talks to this run: the autopilot on its TCP port, the sonar
/// at its data port, and the map: the world's overhead image and mask written beside the file,
/// the dive starting where the mission does, perturbed by sigma 1 m and 1 deg (the paper's fix).
fn companion_config_text(
    path: &Path,
    world: &World,
    trajectory: &Trajectory,
    seed: u64,
    endpoints: (SocketAddr, SocketAddr, SocketAddr),
) -> Result<String> {
    let (mavlink, sonar, status) = endpoints;
    let pose = Vehicle::new(trajectory, VehicleLimits::default()).state.pose;
    let start = world.georef.local_to_ned(pose.translation());
    let truth = GroundTruth {
        north: start.x,
        east: start.y,
        yaw: pose.yaw + world.georef.x_axis_heading_deg.to_radians(),
        ..GroundTruth::default()
    };
    let dir = path.parent().filter(|d| !d.as_os_str().is_empty()).unwrap_or(Path::new("."));
    let map = write_overhead_map(world, &CameraModel { seed, ..CameraModel::default() }, truth, seed, dir)?;
    #[derive(serde::Serialize)]
    struct MapSection {
        map: MapConfig,
    }
    let map = toml::to_string(&MapSection { map }).context("map section")?;
    Ok(format!("{}\n{map}", endpoint_sections("serve", &format!("tcpout:{mavlink}"), Some((sonar, status)))))
}

/// The configuration's link sections: the autopilot connection, the sonar's data port and the
/// port its status goes to (when there is a sonar), recordings beside the file.
fn endpoint_sections(tool: &str, connection: &str, sonar: Option<(SocketAddr, SocketAddr)>) -> String {
    let mut text =
        format!("# Written by oislam-hil {tool} for this run.\n[autopilot]\nconnection = \"{connection}\"\n\n");
    if let Some((data, status)) = sonar {
        text.push_str(&format!(
            "[sonar]\naddress = \"{}\"\ndata_port = {}\nstatus_port = {}\n\n",
            data.ip(),
            data.port(),
            status.port()
        ));
    }
    text.push_str("[recorder]\ndirectory = \"recordings\"\n");
    text
}

fn print_report(r: &ServeReport) {
    println!(
        "{:.0} s of mission in {:.0} s: {} estimates at {:.1} Hz (largest gap {:.2} s), latency after ping p50 {:.0} ms p95 {:.0} ms",
        r.mission_s,
        r.wall_s,
        r.estimates_received,
        r.estimate_rate_hz,
        r.estimate_gaps_s.max,
        r.latency_after_ping_ms.p50,
        r.latency_after_ping_ms.p95
    );
    println!(
        "error against truth: MAE {:.2} m, RMSE {:.2} m, max {:.2} m, {:.1} % within 3 stated sigmas ({:.1} % in north, east and yaw each); {} resets; EKF rejected {} (non-finite {}, time {}, sender {}, frames {})",
        r.position_mae_m,
        r.position_rmse_m,
        r.position_max_m,
        100.0 * r.within_3_sigma,
        100.0 * r.consistent_share,
        r.ekf.resets,
        r.ekf.rejected_non_finite + r.ekf.rejected_time_not_increasing + r.ekf.rejected_sender + r.ekf.rejected_frames,
        r.ekf.rejected_non_finite,
        r.ekf.rejected_time_not_increasing,
        r.ekf.rejected_sender,
        r.ekf.rejected_frames
    );
    if let Some(m) = &r.relative_to_first {
        println!(
            "relative to the first estimate (the paper's metric): position MAE {:.2} m, RMSE {:.2} m; yaw MAE {:.2} deg, RMSE {:.2} deg",
            m.position_mae_m, m.position_rmse_m, m.yaw_mae_deg, m.yaw_rmse_deg
        );
    }
    for f in &r.faults {
        println!(
            "fault {:?} at {:.0} s for {:.0} s: recovered after {}",
            f.fault.kind,
            f.fault.at_s,
            f.fault.duration_s,
            f.recovered_after_s.map_or("never".into(), |s| format!("{s:.2} s"))
        );
    }
}
