//! `oislam-hil serve`: the simulated mission in real time (or `speed` times it) behind an
//! emulated ArduSub (MAVLink on TCP, like SITL's port, and/or UDP to a router-style endpoint)
//! and an emulated Oculus M750d, with a fault scenario, ending in a report of what the
//! companion did: estimates, their rate and latency after the pings, error against truth,
//! EKF3's checks, and how long it took to recover from each fault.

use crate::ardusub::{AutopilotEmulator, EkfChecks, ReceivedEstimate};
use crate::faults::{Fault, FaultKind, FaultScenario};
use crate::oculus::{Endpoints, SonarDevice, SonarFaults};
use oislam::eval::metrics::{self, Metrics};
use oislam::geometry::Pose2;
use oislam::sim::mission::{MissionConfig, SIM_EPOCH_UNIX_NS};
use oislam::sim::sensors::Sensors;
use oislam::sim::vehicle::{Vehicle, VehicleLimits};
use oislam::sim::{Trajectory, World};
use rand::{Rng, SeedableRng};
use rand_chacha::ChaCha8Rng;
use serde::Serialize;
use std::io::{self, Read, Write};
use std::net::{SocketAddr, TcpListener, TcpStream, UdpSocket};
use std::sync::atomic::{AtomicBool, Ordering};
use std::time::{Duration, Instant};

pub struct ServeOptions {
    pub speed: f64,
    /// Mission seconds to serve (None: the whole trajectory).
    pub duration_s: Option<f64>,
    pub faults: FaultScenario,
    pub params: Vec<(String, f32)>,
}

/// The sockets of one run.
pub struct ServeSockets {
    pub mavlink_tcp: Option<TcpListener>,
    /// A UDP socket and where to send (the companion's `udpin` port).
    pub mavlink_udp: Option<(UdpSocket, SocketAddr)>,
    pub sonar: Endpoints,
}

#[derive(Debug, Clone, Serialize)]
pub struct FaultOutcome {
    pub fault: Fault,
    pub started_wall_s: Option<f64>,
    pub ended_wall_s: Option<f64>,
    /// From the end of the fault to the first estimate after the sonar (for sonar faults) and
    /// the link are working again.
    pub recovered_after_s: Option<f64>,
}

#[derive(Debug, Clone, Default, Serialize)]
pub struct Stats {
    pub count: usize,
    pub p50: f64,
    pub p95: f64,
    pub max: f64,
}

fn stats(mut v: Vec<f64>) -> Stats {
    if v.is_empty() {
        return Stats::default();
    }
    v.sort_by(f64::total_cmp);
    let q = |p: f64| v[((v.len() - 1) as f64 * p).round() as usize];
    Stats { count: v.len(), p50: q(0.5), p95: q(0.95), max: v[v.len() - 1] }
}

#[derive(Debug, Clone, Serialize)]
pub struct ServeReport {
    pub mission_s: f64,
    pub wall_s: f64,
    pub speed: f64,
    pub estimates_received: usize,
    /// Estimates per wall-clock second between the first and the last.
    pub estimate_rate_hz: f64,
    /// Wall-clock gaps between consecutive estimates, seconds.
    pub estimate_gaps_s: Stats,
    /// From a ping leaving the emulated sonar to the first estimate after it, milliseconds.
    pub latency_after_ping_ms: Stats,
    pub position_mae_m: f64,
    pub position_rmse_m: f64,
    pub position_max_m: f64,
    /// The paper's metrics (DESIGN.md's targets): estimates and truth each relative to their
    /// first pose, so that the start's heading offset is not counted; comparable with `oislam eval`.
    pub relative_to_first: Option<Metrics>,
    /// Share of estimates whose error is within three of their stated sigmas (a consistent
    /// covariance keeps this near 1; EKF3 weighs the estimates by it): the horizontal error
    /// against sqrt(var north + var east), and (`consistent_share`) north, east and yaw each
    /// against their own.
    pub within_3_sigma: f64,
    pub consistent_share: f64,
    pub pings_sent: u64,
    pub fires_received: u64,
    pub sonar_connections: u64,
    pub mavlink_connections: u64,
    pub ekf: EkfChecks,
    pub faults: Vec<FaultOutcome>,
    pub fault_log: Vec<String>,
    /// Every estimate EKF3 took, with the truth at its arrival (written as CSV beside the report).
    #[serde(skip)]
    pub estimates: Vec<ReceivedEstimate>,
}

struct MavlinkPort {
    tcp: Option<TcpListener>,
    client: Option<TcpStream>,
    udp: Option<(UdpSocket, SocketAddr)>,
    connections: u64,
    /// Something arrived over UDP.
    heard: bool,
}

impl MavlinkPort {
    fn accept(&mut self) -> io::Result<()> {
        if self.client.is_none()
            && let Some(l) = &self.tcp
            && let Ok((s, _)) = l.accept()
        {
            s.set_nonblocking(true)?;
            s.set_nodelay(true)?;
            self.client = Some(s);
            self.connections += 1;
        }
        Ok(())
    }

    fn read(&mut self, buf: &mut [u8]) -> Vec<u8> {
        let mut got = Vec::new();
        if let Some(c) = self.client.as_mut() {
            match c.read(buf) {
                Ok(0) => self.client = None,
                Ok(n) => got.extend_from_slice(&buf[..n]),
                Err(e) if e.kind() == io::ErrorKind::WouldBlock => {}
                Err(_) => self.client = None,
            }
        }
        if let Some((u, _)) = &self.udp {
            while let Ok((n, _)) = u.recv_from(buf) {
                got.extend_from_slice(&buf[..n]);
                self.heard = true;
            }
        }
        got
    }

    fn write(&mut self, frame: &[u8]) {
        if let Some(c) = self.client.as_mut() {
            // A frame the socket cannot take now is lost, as on a congested serial link.
            match c.write(frame) {
                Ok(_) => {}
                Err(e) if e.kind() == io::ErrorKind::WouldBlock => {}
                Err(_) => self.client = None,
            }
        }
        if let Some((u, to)) = &self.udp {
            let _ = u.send_to(frame, to);
        }
    }
}

fn error_stats(received: &[ReceivedEstimate]) -> (f64, f64, f64) {
    let e: Vec<f64> = received.iter().map(|r| (r.north - r.true_north).hypot(r.east - r.true_east)).collect();
    if e.is_empty() {
        return (f64::NAN, f64::NAN, f64::NAN);
    }
    let n = e.len() as f64;
    (
        e.iter().sum::<f64>() / n,
        (e.iter().map(|v| v * v).sum::<f64>() / n).sqrt(),
        e.iter().cloned().fold(0.0, f64::max),
    )
}

/// Runs the mission until it ends, `duration_s` passes or `stop` is set.
pub fn serve(
    world: World,
    trajectory: &Trajectory,
    config: MissionConfig,
    options: ServeOptions,
    mut sockets: ServeSockets,
    stop: &AtomicBool,
) -> io::Result<ServeReport> {
    sockets.sonar.data.set_nonblocking(true)?;
    if let Some(l) = &sockets.mavlink_tcp {
        l.set_nonblocking(true)?;
    }
    if let Some((u, _)) = &sockets.mavlink_udp {
        u.set_nonblocking(true)?;
    }
    let mut port = MavlinkPort {
        tcp: sockets.mavlink_tcp.take(),
        client: None,
        udp: sockets.mavlink_udp.take(),
        connections: 0,
        heard: false,
    };
    let heading_offset = world.georef.x_axis_heading_deg.to_radians();
    let rng = |k: u64| {
        let mut r = ChaCha8Rng::seed_from_u64(config.seed);
        r.set_stream(k);
        r
    };
    let mut sensors =
        Sensors::new(config.sensors, rng(1), heading_offset, config.autopilot_uptime_s, SIM_EPOCH_UNIX_NS / 1000);
    let mut fault_rng = rng(7);
    let mut vehicle = Vehicle::new(trajectory, VehicleLimits::default());
    let mut autopilot = AutopilotEmulator::new(options.params.clone(), world.georef, config.autopilot_uptime_s);
    let mut sonar = SonarDevice::new(world.clone(), config.clone(), trajectory.depth_m);
    let faults = options.faults.clone();
    let mut outcomes: Vec<FaultOutcome> = faults
        .fault
        .iter()
        .map(|f| FaultOutcome { fault: f.clone(), started_wall_s: None, ended_wall_s: None, recovered_after_s: None })
        .collect();
    let mut fault_log = Vec::new();
    let mut ping_walls: Vec<f64> = Vec::new();
    let mut pending_pings: Vec<f64> = Vec::new();
    let mut latencies = Vec::new();
    let (mut pings, mut fires, mut sonar_connections) = (0u64, 0u64, 0u64);
    let mut held: Option<Vec<u8>> = None;
    let mut samples = Vec::new();
    let mut buf = vec![0u8; 1 << 16];
    let mut start = Instant::now();
    // The vehicle waits at the start until the companion is up, as it would on deck.
    let mut waiting = true;
    let end_s = options.duration_s.unwrap_or(f64::INFINITY);
    let mut sim_t = 0.0;
    while !stop.load(Ordering::Relaxed) && !vehicle.finished() && sim_t < end_s {
        if waiting && (port.connections > 0 || port.heard) && fires > 0 {
            waiting = false;
            start = Instant::now();
        }
        let wall = start.elapsed().as_secs_f64();
        if waiting {
            autopilot.idle(wall);
        }
        let target = if waiting { 0.0 } else { wall * options.speed };
        let dvl_dropout = faults.any_active(FaultKind::DvlDropout, sim_t).is_some();
        while sim_t < target {
            let s = vehicle.state;
            samples.clear();
            sensors.sample(&s, world.seafloor.depth_at(s.pose.translation()), &mut samples);
            autopilot.telemetry(sim_t, &samples, dvl_dropout);
            vehicle.step(config.step_s);
            sim_t += config.step_s;
        }
        for (f, o) in faults.fault.iter().zip(outcomes.iter_mut()) {
            if o.started_wall_s.is_none() && sim_t >= f.at_s {
                o.started_wall_s = Some(wall);
                let line =
                    format!("{wall:.3} s wall ({sim_t:.1} s mission): {:?} starts for {} s", f.kind, f.duration_s);
                eprintln!("fault: {line}");
                fault_log.push(line);
                if f.kind == FaultKind::SonarTcpReset {
                    sonar.reset_connection();
                }
            }
            if o.ended_wall_s.is_none() && o.started_wall_s.is_some() && sim_t >= f.end_s() {
                o.ended_wall_s = Some(wall);
                let line = format!("{wall:.3} s wall ({sim_t:.1} s mission): {:?} ends", f.kind);
                eprintln!("fault: {line}");
                fault_log.push(line);
            }
        }
        let active = |k| faults.any_active(k, sim_t);
        let sonar_faults = SonarFaults {
            silent: active(FaultKind::SonarSilent).is_some(),
            status_bits: if active(FaultKind::SonarOverheat).is_some() { 1 << 14 } else { 0 },
        };
        let ev = sonar.turn(sim_t, &vehicle.state, &sockets.sonar, sonar_faults)?;
        pings += ev.pings_sent as u64;
        fires += ev.fires_received as u64;
        sonar_connections += ev.client_connected as u64;
        if ev.pings_sent > 0 && !waiting {
            ping_walls.push(wall);
            // Latency is measured once estimates flow, in fault-free time only.
            if !autopilot.received.is_empty()
                && faults
                    .fault
                    .iter()
                    .all(|f| !(f.active(sim_t) || f.kind == FaultKind::SonarTcpReset && (sim_t - f.at_s).abs() < 2.0))
            {
                pending_pings.push(wall);
            }
        }
        port.accept()?;
        let outage = active(FaultKind::LinkOutage).is_some();
        let incoming = port.read(&mut buf);
        if !outage && !incoming.is_empty() {
            let before = autopilot.received.len();
            autopilot.receive(&incoming, wall, sim_t, &vehicle.state);
            if autopilot.received.len() > before {
                latencies.extend(pending_pings.drain(..).map(|p| (wall - p) * 1e3));
            }
        }
        for mut frame in std::mem::take(&mut autopilot.outbox) {
            if outage {
                continue;
            }
            if let Some(f) = active(FaultKind::MavlinkLoss)
                && fault_rng.random_bool(f.probability)
            {
                continue;
            }
            if let Some(f) = active(FaultKind::MavlinkCorrupt)
                && fault_rng.random_bool(f.probability)
            {
                let i = fault_rng.random_range(0..frame.len());
                frame[i] ^= 1 << fault_rng.random_range(0..8);
            }
            if let Some(f) = active(FaultKind::MavlinkReorder)
                && held.is_none()
                && fault_rng.random_bool(f.probability)
            {
                held = Some(frame);
                continue;
            }
            port.write(&frame);
            if let Some(f) = active(FaultKind::MavlinkDuplicate)
                && fault_rng.random_bool(f.probability)
            {
                port.write(&frame);
            }
            if let Some(h) = held.take() {
                port.write(&h);
            }
        }
        std::thread::sleep(Duration::from_millis(1));
    }
    let wall_s = start.elapsed().as_secs_f64();
    let received = &autopilot.received;
    for o in &mut outcomes {
        let Some(end) = o.ended_wall_s.or(o.started_wall_s.filter(|_| o.fault.duration_s == 0.0)) else { continue };
        let sonar_fault =
            matches!(o.fault.kind, FaultKind::SonarTcpReset | FaultKind::SonarSilent | FaultKind::SonarOverheat);
        let from = if sonar_fault { ping_walls.iter().copied().find(|&p| p > end) } else { Some(end) };
        o.recovered_after_s = from.and_then(|f| received.iter().find(|r| r.wall_s > f)).map(|r| r.wall_s - end);
    }
    let gaps: Vec<f64> = received.windows(2).map(|w| w[1].wall_s - w[0].wall_s).collect();
    let rate = match (received.first(), received.last()) {
        (Some(a), Some(b)) if b.wall_s > a.wall_s => (received.len() - 1) as f64 / (b.wall_s - a.wall_s),
        _ => 0.0,
    };
    let (mae, rmse, max) = error_stats(received);
    let (mut estimated, mut truth) = (metrics::Trajectory::default(), metrics::Trajectory::default());
    for r in received {
        estimated.push(r.sim_s, Pose2::new(r.north, r.east, r.yaw));
        truth.push(r.sim_s, Pose2::new(r.true_north, r.true_east, r.true_yaw));
    }
    let within = received
        .iter()
        .filter(|r| (r.north - r.true_north).hypot(r.east - r.true_east) <= 3.0 * r.position_sigma_m())
        .count() as f64
        / received.len().max(1) as f64;
    Ok(ServeReport {
        mission_s: sim_t,
        wall_s,
        speed: options.speed,
        estimates_received: received.len(),
        estimate_rate_hz: rate,
        estimate_gaps_s: stats(gaps),
        latency_after_ping_ms: stats(latencies),
        position_mae_m: mae,
        position_rmse_m: rmse,
        position_max_m: max,
        relative_to_first: metrics::evaluate(&estimated, &truth).ok(),
        within_3_sigma: within,
        consistent_share: received.iter().filter(|r| r.is_consistent()).count() as f64 / received.len().max(1) as f64,
        pings_sent: pings,
        fires_received: fires,
        sonar_connections,
        mavlink_connections: port.connections,
        ekf: autopilot.checks.clone(),
        faults: outcomes,
        fault_log,
        estimates: autopilot.received.clone(),
    })
}
