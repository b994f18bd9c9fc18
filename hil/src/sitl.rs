//! `oislam-hil sonar --follow tcp:HOST:PORT`: ArduPilot's own ArduSub SITL supplies the vehicle
//! and its EKF; this supplies only what SITL does not simulate. It reads SITL's true state
//! (SIM_STATE, positions from `lat_int`/`lon_int`: the float fields hold degE7 despite the
//! spec), serves the emulated M750d for that pose, posts the DVL's VISION_POSITION_DELTA for
//! it as the BlueOS extension does, and (with `--drive`) flies SITL along the trajectory in
//! GUIDED mode with SET_POSITION_TARGET_LOCAL_NED, following a carrot that moves along the
//! route at the planned speed. At the end it reports how far the true track stayed from the
//! planned one.

use crate::oculus::{Endpoints, SonarDevice, SonarFaults};
use mavlink::dialects::ardupilotmega as mav;
use oislam::autopilot::intake::MavlinkFramer;
use oislam::autopilot::{MavlinkEncoder, TelemetrySample};
use oislam::geometry::{Point2, Pose2};
use oislam::sim::mission::{MissionConfig, SIM_EPOCH_UNIX_NS};
use oislam::sim::sensors::Sensors;
use oislam::sim::vehicle::{Vehicle, VehicleLimits, VehicleState};
use oislam::sim::{Trajectory, World};
use rand::SeedableRng;
use rand_chacha::ChaCha8Rng;
use serde::Serialize;
use std::io::{self, Read, Write};
use std::net::TcpStream;
use std::sync::atomic::{AtomicBool, Ordering};
use std::time::{Duration, Instant};

/// ArduSub's GUIDED mode number.
const SUB_GUIDED: u32 = 4;
/// The follower speaks as a ground station (ArduPilot takes commands from SYSID_MYGCS).
const GCS: (u8, u8) = (255, 190);

#[derive(Debug, Clone, Default, Serialize)]
pub struct FollowReport {
    pub wall_s: f64,
    pub sim_states: u64,
    pub pings_sent: u64,
    pub dvl_reports: u64,
    /// Distance of SITL's true position from the planned route, metres.
    pub cross_track_mean_m: f64,
    pub cross_track_max_m: f64,
    /// What SITL said (e.g. "EKF3 IMU0 is using external nav data").
    pub status_texts: Vec<String>,
}

/// Distance from `p` to the polyline `route`.
pub fn distance_to_route(p: Point2, route: &[Point2]) -> f64 {
    route
        .windows(2)
        .map(|w| {
            let (a, b) = (w[0], w[1]);
            let ab = b - a;
            let len2 = ab.x * ab.x + ab.y * ab.y;
            let u = if len2 > 0.0 { (((p - a).x * ab.x + (p - a).y * ab.y) / len2).clamp(0.0, 1.0) } else { 0.0 };
            p.distance(Point2::new(a.x + u * ab.x, a.y + u * ab.y))
        })
        .fold(f64::INFINITY, f64::min)
}

/// SITL's true state as the simulator's vehicle state in the world's local frame.
pub fn vehicle_state(world: &World, s: &mav::SIM_STATE_DATA, t: f64) -> VehicleState {
    let ned = world.georef.geodetic_to_ned(s.lat_int as f64 * 1e-7, s.lon_int as f64 * 1e-7);
    let local = world.georef.ned_to_local(ned);
    let yaw = s.yaw as f64 - world.georef.x_axis_heading_deg.to_radians();
    let (sy, cy) = (s.yaw as f64).sin_cos();
    let (vn, ve) = (s.vn as f64, s.ve as f64);
    VehicleState {
        t,
        pose: Pose2::new(local.x, local.y, yaw),
        depth: (-s.alt as f64).max(0.0),
        surge: cy * vn + sy * ve,
        sway: -sy * vn + cy * ve,
        yaw_rate: s.zgyro as f64,
        accel: Point2::new(s.xacc as f64, s.yacc as f64),
    }
}

fn command(target: u8, command: mav::MavCmd, p: [f32; 3]) -> mav::MavMessage {
    mav::MavMessage::COMMAND_LONG(mav::COMMAND_LONG_DATA {
        param1: p[0],
        param2: p[1],
        param3: p[2],
        command,
        target_system: target,
        target_component: 1,
        ..Default::default()
    })
}

/// Where SITL is and what to do with it.
pub struct FollowOptions {
    /// SITL's MAVLink TCP port, `HOST:PORT`.
    pub sitl: String,
    /// Fly SITL along the trajectory.
    pub drive: bool,
    /// Stop after this many seconds (default: when the route is flown).
    pub duration_s: Option<f64>,
}

pub fn follow(
    world: World,
    trajectory: &Trajectory,
    config: MissionConfig,
    options: &FollowOptions,
    sonar_endpoints: &Endpoints,
    stop: &AtomicBool,
) -> io::Result<FollowReport> {
    let (drive, duration_s) = (options.drive, options.duration_s);
    let mut link = TcpStream::connect(options.sitl.as_str())?;
    link.set_nodelay(true)?;
    link.set_nonblocking(true)?;
    sonar_endpoints.data.set_nonblocking(true)?;
    let mut enc = MavlinkEncoder::new();
    let mut framer = MavlinkFramer::new();
    let heading_offset = world.georef.x_axis_heading_deg.to_radians();
    let mut rng = ChaCha8Rng::seed_from_u64(config.seed);
    rng.set_stream(1);
    let mut sensors =
        Sensors::new(config.sensors, rng, heading_offset, config.autopilot_uptime_s, SIM_EPOCH_UNIX_NS / 1000);
    let mut sonar = SonarDevice::new(world.clone(), config.clone(), trajectory.depth_m);
    let mut carrot = Vehicle::new(trajectory, VehicleLimits::default());
    let route = trajectory.route();
    let mut report = FollowReport::default();
    let mut cross = Vec::new();
    let mut state: Option<VehicleState> = None;
    let mut samples = Vec::new();
    let start = Instant::now();
    let (mut next_heartbeat, mut next_target, mut carrot_t) = (0.0, 0.0, 0.0);
    let mut buf = vec![0u8; 1 << 16];
    let mut out = Vec::new();
    let target = 1u8;
    // SIM_STATE at 50 Hz.
    out.extend(
        enc.encode_message(GCS, &command(target, mav::MavCmd::MAV_CMD_SET_MESSAGE_INTERVAL, [108.0, 20_000.0, 0.0])),
    );
    if drive {
        // MAV_MODE_FLAG_CUSTOM_MODE_ENABLED with ArduSub's mode number.
        out.extend(
            enc.encode_message(GCS, &command(target, mav::MavCmd::MAV_CMD_DO_SET_MODE, [1.0, SUB_GUIDED as f32, 0.0])),
        );
        out.extend(
            enc.encode_message(GCS, &command(target, mav::MavCmd::MAV_CMD_COMPONENT_ARM_DISARM, [1.0, 0.0, 0.0])),
        );
    }
    let end = duration_s.unwrap_or(f64::INFINITY);
    while !stop.load(Ordering::Relaxed) && !carrot.finished() && start.elapsed().as_secs_f64() < end {
        let t = start.elapsed().as_secs_f64();
        if t >= next_heartbeat {
            next_heartbeat = t + 1.0;
            out.extend(enc.encode_message(
                GCS,
                &mav::MavMessage::HEARTBEAT(mav::HEARTBEAT_DATA {
                    custom_mode: 0,
                    mavtype: mav::MavType::MAV_TYPE_GCS,
                    autopilot: mav::MavAutopilot::MAV_AUTOPILOT_INVALID,
                    base_mode: mav::MavModeFlag::empty(),
                    system_status: mav::MavState::MAV_STATE_ACTIVE,
                    mavlink_version: 3,
                }),
            ));
        }
        match link.read(&mut buf) {
            Ok(0) => break,
            Ok(n) => framer.push(&buf[..n]),
            Err(e) if e.kind() == io::ErrorKind::WouldBlock => {}
            Err(e) => return Err(e),
        }
        while let Some((_, m)) = framer.next_message() {
            match m {
                mav::MavMessage::SIM_STATE(s) => {
                    report.sim_states += 1;
                    let v = vehicle_state(&world, &s, t);
                    cross.push(distance_to_route(v.pose.translation(), &route));
                    state = Some(v);
                }
                mav::MavMessage::STATUSTEXT(s) => report.status_texts.push(s.text.to_str().unwrap_or("").to_string()),
                _ => {}
            }
        }
        if let Some(s) = state {
            // The DVL for the true motion, as the BlueOS extension posts it.
            samples.clear();
            let seafloor = world.seafloor.depth_at(s.pose.translation());
            sensors.sample(&s, seafloor, &mut samples);
            for d in samples.iter().filter(|d| matches!(d, TelemetrySample::Dvl(_))) {
                report.dvl_reports += 1;
                out.extend(enc.encode(d));
            }
            report.pings_sent += sonar.turn(t, &s, sonar_endpoints, SonarFaults::default())?.pings_sent as u64;
        }
        if drive && state.is_some() {
            while carrot_t < t {
                carrot.step(config.step_s);
                carrot_t += config.step_s;
            }
            if t >= next_target {
                next_target = t + 0.25;
                let ned = world.georef.local_to_ned(carrot.state.pose.translation());
                let ignore = mav::PositionTargetTypemask::POSITION_TARGET_TYPEMASK_VX_IGNORE
                    | mav::PositionTargetTypemask::POSITION_TARGET_TYPEMASK_VY_IGNORE
                    | mav::PositionTargetTypemask::POSITION_TARGET_TYPEMASK_VZ_IGNORE
                    | mav::PositionTargetTypemask::POSITION_TARGET_TYPEMASK_AX_IGNORE
                    | mav::PositionTargetTypemask::POSITION_TARGET_TYPEMASK_AY_IGNORE
                    | mav::PositionTargetTypemask::POSITION_TARGET_TYPEMASK_AZ_IGNORE
                    | mav::PositionTargetTypemask::POSITION_TARGET_TYPEMASK_YAW_RATE_IGNORE;
                out.extend(enc.encode_message(
                    GCS,
                    &mav::MavMessage::SET_POSITION_TARGET_LOCAL_NED(mav::SET_POSITION_TARGET_LOCAL_NED_DATA {
                        time_boot_ms: (t * 1e3) as u32,
                        x: ned.x as f32,
                        y: ned.y as f32,
                        z: trajectory.depth_m as f32,
                        yaw: (carrot.state.pose.yaw + heading_offset) as f32,
                        type_mask: ignore,
                        target_system: target,
                        target_component: 1,
                        coordinate_frame: mav::MavFrame::MAV_FRAME_LOCAL_NED,
                        ..Default::default()
                    }),
                ));
            }
        }
        if !out.is_empty() {
            match link.write(&out) {
                Ok(n) => {
                    out.drain(..n);
                }
                Err(e) if e.kind() == io::ErrorKind::WouldBlock => {}
                Err(e) => return Err(e),
            }
        }
        std::thread::sleep(Duration::from_millis(2));
    }
    report.wall_s = start.elapsed().as_secs_f64();
    if !cross.is_empty() {
        report.cross_track_mean_m = cross.iter().sum::<f64>() / cross.len() as f64;
        report.cross_track_max_m = cross.iter().cloned().fold(0.0, f64::max);
    }
    Ok(report)
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn sim_state_maps_into_the_world_frame() {
        let world = oislam::sim::builtin_world("val-marina").unwrap();
        let p = Point2::new(40.0, 20.0);
        let ned = world.georef.local_to_ned(p);
        let (lat, lon) = world.georef.ned_to_geodetic(ned);
        let heading = 0.3 + world.georef.x_axis_heading_deg.to_radians();
        let s = mav::SIM_STATE_DATA {
            lat_int: (lat * 1e7).round() as i32,
            lon_int: (lon * 1e7).round() as i32,
            // SITL fills the float fields with degE7: they must not be used.
            lat: (lat * 1e7) as f32,
            lon: (lon * 1e7) as f32,
            alt: -2.0,
            yaw: heading as f32,
            vn: (0.5 * heading.cos()) as f32,
            ve: (0.5 * heading.sin()) as f32,
            ..Default::default()
        };
        let v = vehicle_state(&world, &s, 1.0);
        assert!(v.pose.translation().distance(p) < 0.02, "{:?}", v.pose);
        assert!((v.pose.yaw - 0.3).abs() < 1e-5 && (v.depth - 2.0).abs() < 1e-6);
        assert!((v.surge - 0.5).abs() < 1e-5 && v.sway.abs() < 1e-5);
        let route = [Point2::new(0.0, 0.0), Point2::new(10.0, 0.0)];
        assert!((distance_to_route(Point2::new(5.0, 2.0), &route) - 2.0).abs() < 1e-12);
        assert!((distance_to_route(Point2::new(13.0, 4.0), &route) - 5.0).abs() < 1e-12);
    }
}
