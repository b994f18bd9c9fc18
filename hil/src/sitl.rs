//! `oislam-hil sonar --follow tcp:HOST:PORT`: ArduPilot's own ArduSub SITL supplies the vehicle
//! and its EKF; this supplies only what SITL does not simulate. It reads SITL's true state
//! (SIM_STATE, positions from `lat_int`/`lon_int`: the float fields hold degE7 despite the
//! spec), serves the emulated M750d for that pose, posts the DVL's VISION_POSITION_DELTA for
//! it as the BlueOS extension does, and (with `--drive`) is the pilot: it waits for EKF3 to say
//! it uses external navigation, asks for GUIDED and arming until the heartbeat shows both, then
//! flies a carrot along the route at the planned speed with SET_POSITION_TARGET_LOCAL_NED
//! (position, velocity feed-forward and depth), and ends when the vehicle reaches the route's
//! end or at the time limit. With `--by-hand-until-nav` it first flies the route by hand, as a
//! pilot does while the companion localises itself in the map and EKF3 has no position yet:
//! armed in ALT_HOLD, MANUAL_CONTROL sticks steering towards the route a few metres ahead of
//! where the vehicle is (what the pilot sees); GUIDED takes over from there once EKF3 uses
//! external navigation. The report says how far the vehicle got, how fast, how well it held
//! depth and the route, and how far EKF3 and oislam were from SITL's true pose.

use crate::oculus::{Endpoints, SonarDevice, SonarFaults};
use mavlink::dialects::ardupilotmega as mav;
use oislam::autopilot::intake::MavlinkFramer;
use oislam::autopilot::{MavlinkEncoder, TelemetrySample};
use oislam::companion::session::set_origin;
use oislam::geometry::{Point2, Pose2, wrap_angle};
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

/// ArduSub's GUIDED and ALT_HOLD mode numbers.
const SUB_GUIDED: u32 = 4;
const SUB_ALT_HOLD: u32 = 2;
/// The follower speaks as a ground station (ArduPilot takes commands from SYSID_MYGCS).
const GCS: (u8, u8) = (255, 190);

/// The run twice a second: SITL's truth, EKF3's position, oislam's latest estimate and the
/// ATTITUDE yaw (NED metres from the map's origin, radians).
#[derive(Debug, Clone, Copy, Default)]
pub struct TrackRow {
    pub t: f64,
    pub truth: [f64; 3],
    pub ekf: [f64; 2],
    pub estimate: [f64; 3],
    pub attitude_yaw: f64,
}

impl TrackRow {
    pub const CSV_HEADER: &str = "t,true_north,true_east,true_yaw,ekf_north,ekf_east,north,east,yaw,attitude_yaw\n";

    pub fn csv(&self) -> String {
        let [a, b, c] = self.truth;
        let [d, e] = self.ekf;
        let [f, g, h] = self.estimate;
        format!("{:.2},{a:.3},{b:.3},{c:.4},{d:.3},{e:.3},{f:.3},{g:.3},{h:.4},{:.4}\n", self.t, self.attitude_yaw)
    }
}

#[derive(Debug, Clone, Default, Serialize)]
pub struct FollowReport {
    pub wall_s: f64,
    /// Why the run ended: "route flown", "time limit", "SITL closed the link" or "stopped".
    pub ended: String,
    pub sim_states: u64,
    pub pings_sent: u64,
    pub dvl_reports: u64,
    /// Seconds from the start until EKF3 said it uses external navigation, and until the
    /// heartbeat showed GUIDED and armed; how many times arming was asked for.
    pub ekf_external_nav_s: Option<f64>,
    pub armed_s: Option<f64>,
    pub arm_attempts: u32,
    /// Flown by hand first (`--by-hand-until-nav`): when the heartbeat showed ALT_HOLD and
    /// armed, and the station along the route where GUIDED took over.
    pub by_hand_s: Option<f64>,
    pub guided_from_m: f64,
    /// The route, and how far along it the carrot (the plan) went in GUIDED.
    pub route_m: f64,
    pub planned_m: f64,
    /// How far along the route the vehicle got (furthest station of its true position), its
    /// share of the planned distance (from `guided_from_m`), and its mean speed along the route
    /// against the plan.
    pub progress_m: f64,
    pub covered_share: f64,
    /// Mean speeds along the route once armed: the vehicle's and the carrot's.
    pub along_track_speed_mps: f64,
    pub planned_speed_mps: f64,
    /// Mean |true depth - planned depth| once armed and 20 s settled, metres.
    pub depth_error_mean_m: f64,
    /// Distance of SITL's true position from the planned route once armed, metres.
    pub cross_track_mean_m: f64,
    pub cross_track_max_m: f64,
    /// "EKF3 lane switch" messages seen.
    pub ekf_lane_switches: u32,
    /// EKF3's LOCAL_POSITION_NED (once it uses external navigation) and oislam's
    /// VISION_POSITION_ESTIMATE (forwarded by SITL) against SITL's true position, mean
    /// horizontal error in metres, and how many of each.
    pub ekf_error_mean_m: f64,
    pub ekf_positions: u64,
    pub estimate_error_mean_m: f64,
    pub estimates: u64,
    /// ATTITUDE's yaw (what the companion dead-reckons with) against SIM_STATE's, mean signed
    /// and mean absolute, degrees.
    pub attitude_yaw_bias_deg: f64,
    pub attitude_yaw_error_mean_deg: f64,
    /// oislam's estimated yaw (VISION_POSITION_ESTIMATE) against SIM_STATE's, the same way.
    pub estimate_yaw_bias_deg: f64,
    pub estimate_yaw_error_mean_deg: f64,
    /// The first of oislam's estimates: its yaw against SIM_STATE's, degrees; and the largest
    /// such error over the estimates of the following 60 s.
    pub first_estimate_yaw_error_deg: Option<f64>,
    /// When the first of oislam's estimates arrived (seconds from the start).
    pub first_estimate_s: Option<f64>,
    pub early_yaw_error_max_deg: f64,
    /// Share of oislam's estimates whose north, east and yaw errors against SITL's truth (moved
    /// to the DVL, whose position the estimate is: VISO_POS_X/Y) each lie within 3 of the
    /// sigmas its covariance states; and how many stated a covariance.
    pub consistent_share: f64,
    pub estimates_with_covariance: u64,
    /// SIM_STATE's yaw against its own course over ground (atan2 of ve, vn) while moving faster
    /// than 0.3 m/s, mean signed, degrees: which of the two headings agrees with the motion.
    pub sim_yaw_minus_course_deg: f64,
    /// What SITL said (e.g. "EKF3 IMU0 is using external nav data").
    pub status_texts: Vec<String>,
    /// What of `tests/sitl.rs`'s bar the run failed (`failures()`, empty when it flew).
    pub failures: Vec<String>,
    /// Written beside the report as CSV, not into it.
    #[serde(skip)]
    pub track: Vec<TrackRow>,
}

impl FollowReport {
    /// What a driven run failed of `tests/sitl.rs`'s bar (empty: it flew).
    pub fn failures(&self) -> Vec<String> {
        let mut f = Vec::new();
        if self.ekf_external_nav_s.is_none() {
            f.push("EKF3 never used external navigation".into());
        }
        if self.armed_s.is_none() {
            f.push(format!("never armed in GUIDED ({} attempts)", self.arm_attempts));
        }
        if self.planned_m <= 0.0 || self.covered_share < 0.9 {
            f.push(format!("covered {:.0} % of the planned {:.1} m", 100.0 * self.covered_share, self.planned_m));
        }
        if self.along_track_speed_mps < 0.8 * self.planned_speed_mps {
            f.push(format!(
                "along-track speed {:.2} m/s against the planned {:.2} m/s",
                self.along_track_speed_mps, self.planned_speed_mps
            ));
        }
        if self.depth_error_mean_m.is_nan() || self.depth_error_mean_m > 0.3 {
            f.push(format!("depth error {:.2} m", self.depth_error_mean_m));
        }
        if self.cross_track_mean_m.is_nan() || self.cross_track_mean_m > 1.0 {
            f.push(format!("cross-track error {:.2} m", self.cross_track_mean_m));
        }
        // A confident wrong estimate is worse than none: what oislam stated must cover its error.
        if self.estimates_with_covariance > 0 && self.consistent_share < 0.99 {
            f.push(format!("{:.1} % of the estimates within 3 of their stated sigmas", 100.0 * self.consistent_share));
        }
        // From the paper's fix the start's heading is known to 1 deg; localised without one, it
        // is the map's answer, wrong beyond 3 deg (issue 32's bar for a wrong localisation).
        let first_yaw_bar_deg = if self.by_hand_s.is_some() { 3.0 } else { 2.0 };
        if let Some(e) = self.first_estimate_yaw_error_deg.filter(|e| e.abs() > first_yaw_bar_deg) {
            f.push(format!("the first estimate's yaw {e:+.1} deg off (the bar {first_yaw_bar_deg} deg)"));
        }
        f
    }
}

/// Where `p` projects onto the polyline `route`: the distance along it and the distance from it.
pub fn station_on_route(p: Point2, route: &[Point2]) -> (f64, f64) {
    station_near(p, route, None)
}

/// The same, looking only at the part of the route within `window.1` metres (along it) of the
/// station `window.0`: a route that passes close to itself must not make progress jump.
pub fn station_near(p: Point2, route: &[Point2], window: Option<(f64, f64)>) -> (f64, f64) {
    let mut best = (0.0, f64::INFINITY);
    let mut along = 0.0;
    for w in route.windows(2) {
        let (a, b) = (w[0], w[1]);
        let ab = b - a;
        let len = ab.norm();
        let (lo, hi) = match window {
            Some((s, half)) => {
                (((s - half - along) / len.max(1e-9)).max(0.0), ((s + half - along) / len.max(1e-9)).min(1.0))
            }
            None => (0.0, 1.0),
        };
        if len > 0.0 && lo <= hi {
            let u = (((p - a).x * ab.x + (p - a).y * ab.y) / (len * len)).clamp(lo, hi);
            let d = p.distance(a + ab.scale(u));
            if d < best.1 {
                best = (along + u * len, d);
            }
        }
        along += len;
    }
    best
}

/// A pilot's sticks (each in [-1000, 1000]; `z` 500 holds depth in ALT_HOLD).
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct Sticks {
    pub forward: i16,
    pub throttle: i16,
    pub yaw: i16,
}

impl Sticks {
    fn to_message(self, target: u8) -> mav::MANUAL_CONTROL_DATA {
        mav::MANUAL_CONTROL_DATA { x: self.forward, y: 0, z: self.throttle, r: self.yaw, target, ..Default::default() }
    }
}

/// How a pilot flies the route by hand: turn towards the route 4 m ahead of where the vehicle
/// is, forward at the planned speed (slower while turning), the throttle towards the planned
/// depth. Returns the sticks and the vehicle's station along the route (kept for the next call,
/// so that a route that passes close to itself does not make it jump).
pub fn hand_sticks(v: &VehicleState, route: &[Point2], station: f64, trajectory: &Trajectory) -> (Sticks, f64) {
    let (here, _) = station_near(v.pose.translation(), route, Some((station, 10.0)));
    let ahead = point_at(route, here + 4.0) - v.pose.translation();
    let turn = wrap_angle(ahead.y.atan2(ahead.x) - v.pose.yaw);
    let speed = trajectory.speed_mps * turn.cos().max(0.0);
    let forward = (350.0 * speed / 0.5 + 800.0 * (speed - v.surge)).clamp(0.0, 700.0);
    let yaw = (1200.0 * turn).clamp(-500.0, 500.0);
    // Positive throttle climbs: deeper than planned asks for up.
    let throttle = (500.0 + 300.0 * (v.depth - trajectory.depth_m)).clamp(200.0, 800.0);
    (Sticks { forward: forward as i16, throttle: throttle as i16, yaw: yaw as i16 }, here)
}

/// The point `s` metres along `route` (its ends beyond them).
fn point_at(route: &[Point2], s: f64) -> Point2 {
    let mut along = 0.0;
    for w in route.windows(2) {
        let len = w[0].distance(w[1]);
        if len > 0.0 && along + len >= s {
            return w[0] + (w[1] - w[0]).scale(((s - along) / len).max(0.0));
        }
        along += len;
    }
    route.last().copied().unwrap_or_default()
}

fn route_length(route: &[Point2]) -> f64 {
    route.windows(2).map(|w| w[0].distance(w[1])).sum()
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
        heave: s.vd as f64,
        yaw_rate: s.zgyro as f64,
        accel: Point2::new(s.xacc as f64, s.yacc as f64),
    }
}

/// SITL's true pose as an external-navigation estimate (NED from the origin; the covariance
/// left NaN, so EKF3 takes its VISO_*_NSE parameters).
fn truth_estimate(s: &mav::SIM_STATE_DATA, ned: Point2, t: f64) -> mav::MavMessage {
    mav::MavMessage::VISION_POSITION_ESTIMATE(mav::VISION_POSITION_ESTIMATE_DATA {
        usec: (t * 1e6) as u64,
        x: ned.x as f32,
        y: ned.y as f32,
        z: -s.alt,
        roll: s.roll,
        pitch: s.pitch,
        yaw: s.yaw,
        covariance: [f32::NAN; 21],
        reset_counter: 0,
    })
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
    /// With `drive`: fly by hand (ALT_HOLD, MANUAL_CONTROL) until EKF3 uses external
    /// navigation, then GUIDED from where the vehicle is.
    pub by_hand_until_nav: bool,
    /// Be the companion too: set the EKF origin to the world's georeference and send SITL's
    /// own true pose as VISION_POSITION_ESTIMATE at 10 Hz. The reference run that tells what
    /// of a run's EKF3 behaviour (lane switches) is SITL's and what is the companion's.
    pub feed_truth: bool,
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
    let mut report = FollowReport { route_m: route_length(&route), ..FollowReport::default() };
    let (mut cross, mut depth_errors, mut ekf_errors, mut estimate_errors) =
        (Vec::new(), Vec::new(), Vec::new(), Vec::new());
    let mut state: Option<VehicleState> = None;
    let mut truth_ned: Option<Point2> = None;
    let (mut true_yaw, mut yaw_errors, mut estimate_yaw_errors): (Option<f64>, Vec<f64>, Vec<f64>) =
        (None, Vec::new(), Vec::new());
    let mut crab = Vec::new();
    let lever = Point2::new(config.sensors.dvl_offset_m[0], config.sensors.dvl_offset_m[1]);
    let mut consistent = 0u64;
    let mut row =
        TrackRow { ekf: [f64::NAN; 2], estimate: [f64::NAN; 3], attitude_yaw: f64::NAN, ..TrackRow::default() };
    // The carrot's station along the route, tracked continuously.
    let mut carrot_station = 0.0;
    // Where the hand-flown vehicle is along the route.
    let mut hand_station = 0.0;
    let mut samples = Vec::new();
    let start = Instant::now();
    let (mut next_heartbeat, mut next_target, mut next_arm, mut carrot_t) = (0.0, 0.0, 0.0, 0.0);
    let (mut next_truth, mut next_origin, mut origin_set) = (0.0, 0.0, false);
    let mut buf = vec![0u8; 1 << 16];
    let mut out = Vec::new();
    let target = 1u8;
    // SIM_STATE at 50 Hz, EKF3's LOCAL_POSITION_NED and ATTITUDE at 10 Hz.
    for (id, us) in [(108.0, 20_000.0), (32.0, 100_000.0), (30.0, 100_000.0)] {
        out.extend(enc.encode_message(GCS, &command(target, mav::MavCmd::MAV_CMD_SET_MESSAGE_INTERVAL, [id, us, 0.0])));
    }
    let end = duration_s.unwrap_or(f64::INFINITY);
    let last = route.last().copied().unwrap_or_default();
    report.ended = "stopped".into();
    loop {
        let t = start.elapsed().as_secs_f64();
        if stop.load(Ordering::Relaxed) {
            break;
        }
        if t >= end {
            report.ended = "time limit".into();
            break;
        }
        if drive && carrot.finished() && state.is_some_and(|s| s.pose.translation().distance(last) < 2.0) {
            report.ended = "route flown".into();
            break;
        }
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
            Ok(0) => {
                report.ended = "SITL closed the link".into();
                break;
            }
            Ok(n) => framer.push(&buf[..n]),
            Err(e) if e.kind() == io::ErrorKind::WouldBlock => {}
            Err(e) => return Err(e),
        }
        while let Some((header, m)) = framer.next_message() {
            match m {
                mav::MavMessage::SIM_STATE(s) => {
                    report.sim_states += 1;
                    let v = vehicle_state(&world, &s, t);
                    let ned = world.georef.geodetic_to_ned(s.lat_int as f64 * 1e-7, s.lon_int as f64 * 1e-7);
                    truth_ned = Some(ned);
                    true_yaw = Some(s.yaw as f64);
                    if report.track.last().is_none_or(|r| t - r.t >= 0.5) {
                        report.track.push(TrackRow { t, truth: [ned.x, ned.y, s.yaw as f64], ..row });
                    }
                    if (s.vn as f64).hypot(s.ve as f64) > 0.3 {
                        let d = s.yaw as f64 - (s.ve as f64).atan2(s.vn as f64);
                        crab.push(d.sin().atan2(d.cos()).to_degrees());
                    }
                    if report.armed_s.is_some() {
                        // Near the plan: within 30 m of the carrot's station along the route.
                        let (station, off) = station_near(v.pose.translation(), &route, Some((carrot_station, 30.0)));
                        report.progress_m = report.progress_m.max(station);
                        cross.push(off);
                        if report.armed_s.is_some_and(|a| t - a > 20.0) {
                            depth_errors.push((v.depth - trajectory.depth_m).abs());
                        }
                    }
                    state = Some(v);
                    if options.feed_truth && t >= next_truth {
                        next_truth = t + 0.1;
                        if !origin_set && t >= next_origin {
                            next_origin = t + 1.0;
                            out.extend(enc.encode_message(GCS, &set_origin(&world.georef, target, t)));
                        }
                        out.extend(enc.encode_message(GCS, &truth_estimate(&s, ned, t)));
                    }
                }
                mav::MavMessage::GPS_GLOBAL_ORIGIN(_) => origin_set = true,
                mav::MavMessage::HEARTBEAT(h) if header.system_id == target as u32 && header.component_id == 1 => {
                    let armed = h.base_mode.contains(mav::MavModeFlag::MAV_MODE_FLAG_SAFETY_ARMED);
                    if armed && h.custom_mode == SUB_GUIDED && report.armed_s.is_none() {
                        report.armed_s = Some(t);
                        // From the hand-flown leg on: the plan starts where the vehicle is.
                        if let Some(v) = state.filter(|_| report.by_hand_s.is_some()) {
                            let here = station_near(v.pose.translation(), &route, Some((hand_station, 10.0))).0;
                            while carrot_station < here && !carrot.finished() {
                                carrot.step(config.step_s);
                                carrot_station =
                                    station_near(carrot.state.pose.translation(), &route, Some((carrot_station, 10.0)))
                                        .0;
                            }
                            report.guided_from_m = carrot_station;
                        }
                    }
                    if armed && h.custom_mode == SUB_ALT_HOLD && report.by_hand_s.is_none() {
                        report.by_hand_s = Some(t);
                    }
                }
                mav::MavMessage::LOCAL_POSITION_NED(p) if header.system_id == target as u32 => {
                    // EKF3's position is judged once it navigates on the estimates (before it,
                    // on a start without a fix, it has none to speak of).
                    if let Some(tr) = truth_ned.filter(|_| report.ekf_external_nav_s.is_some()) {
                        report.ekf_positions += 1;
                        ekf_errors.push(Point2::new(p.x as f64, p.y as f64).distance(tr));
                    }
                    row.ekf = [p.x as f64, p.y as f64];
                }
                mav::MavMessage::ATTITUDE(a) if header.system_id == target as u32 => {
                    if let Some(y) = true_yaw {
                        let d = a.yaw as f64 - y;
                        yaw_errors.push(d.sin().atan2(d.cos()).to_degrees());
                    }
                    row.attitude_yaw = a.yaw as f64;
                }
                mav::MavMessage::VISION_POSITION_ESTIMATE(v) => {
                    if let Some(tr) = truth_ned {
                        report.estimates += 1;
                        estimate_errors.push(Point2::new(v.x as f64, v.y as f64).distance(tr));
                    }
                    if let Some(y) = true_yaw {
                        let d = v.yaw as f64 - y;
                        let yaw_error = d.sin().atan2(d.cos());
                        estimate_yaw_errors.push(yaw_error.to_degrees());
                        let since = *report.first_estimate_s.get_or_insert(t);
                        report.first_estimate_yaw_error_deg.get_or_insert(yaw_error.to_degrees());
                        if t - since <= 60.0 {
                            report.early_yaw_error_max_deg =
                                report.early_yaw_error_max_deg.max(yaw_error.abs().to_degrees());
                        }
                        // Covariance over (x, y, z, roll, pitch, yaw), upper triangle by rows.
                        let sigma = [0, 6, 20].map(|i| (v.covariance[i] as f64).sqrt());
                        if let Some(tr) = truth_ned.filter(|_| sigma.iter().all(|s| s.is_finite())) {
                            let dvl = tr + lever.rotate(y);
                            let errors = [v.x as f64 - dvl.x, v.y as f64 - dvl.y, yaw_error];
                            report.estimates_with_covariance += 1;
                            consistent += errors.iter().zip(sigma).all(|(e, s)| e.abs() <= 3.0 * s) as u64;
                        }
                    }
                    row.estimate = [v.x as f64, v.y as f64, v.yaw as f64];
                }
                mav::MavMessage::STATUSTEXT(s) => {
                    let text = s.text.to_str().unwrap_or("").to_string();
                    if text.contains("using external nav") && report.ekf_external_nav_s.is_none() {
                        report.ekf_external_nav_s = Some(t);
                    }
                    if text.contains("lane switch") {
                        report.ekf_lane_switches += 1;
                    }
                    report.status_texts.push(text);
                }
                _ => {}
            }
        }
        // GUIDED needs a position and arming a healthy VisOdom: ask once EKF3 navigates on
        // the estimates, and again (backing off) until the heartbeat shows both. By hand,
        // ALT_HOLD needs neither: ask for it from the start.
        let by_hand = options.by_hand_until_nav && report.ekf_external_nav_s.is_none();
        let mode = if by_hand { SUB_ALT_HOLD } else { SUB_GUIDED };
        let pending = if by_hand {
            report.by_hand_s.is_none()
        } else {
            report.ekf_external_nav_s.is_some() && report.armed_s.is_none()
        };
        if drive && pending && state.is_some() && t >= next_arm {
            report.arm_attempts += 1;
            next_arm = t + (2.0 * report.arm_attempts as f64).min(8.0);
            out.extend(
                enc.encode_message(GCS, &command(target, mav::MavCmd::MAV_CMD_DO_SET_MODE, [1.0, mode as f32, 0.0])),
            );
            out.extend(
                enc.encode_message(GCS, &command(target, mav::MavCmd::MAV_CMD_COMPONENT_ARM_DISARM, [1.0, 0.0, 0.0])),
            );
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
        // By hand: armed in ALT_HOLD, not yet in GUIDED.
        if let Some(v) = state
            && report.by_hand_s.is_some()
            && report.armed_s.is_none()
            && t >= next_target
        {
            next_target = t + 0.1;
            let (sticks, station) = hand_sticks(&v, &route, hand_station, trajectory);
            hand_station = station;
            out.extend(enc.encode_message(GCS, &mav::MavMessage::MANUAL_CONTROL(sticks.to_message(target))));
        }
        if let Some(armed) = report.armed_s.filter(|_| drive) {
            // The carrot starts when the vehicle is armed (where it is, after a hand-flown leg).
            while carrot_t < t - armed {
                carrot.step(config.step_s);
                carrot_t += config.step_s;
            }
            carrot_station = station_near(carrot.state.pose.translation(), &route, Some((carrot_station, 10.0))).0;
            if t >= next_target {
                next_target = t + 0.25;
                let c = carrot.state;
                let ned = world.georef.local_to_ned(c.pose.translation());
                let heading = c.pose.yaw + heading_offset;
                // Velocity feed-forward: GUIDED then tracks the moving target instead of
                // restarting a trajectory to each new position.
                let v = Point2::new(c.surge, c.sway).rotate(heading);
                let ignore = mav::PositionTargetTypemask::POSITION_TARGET_TYPEMASK_AX_IGNORE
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
                        vx: v.x as f32,
                        vy: v.y as f32,
                        vz: 0.0,
                        yaw: heading as f32,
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
    let mean = |v: &[f64]| if v.is_empty() { f64::NAN } else { v.iter().sum::<f64>() / v.len() as f64 };
    report.cross_track_mean_m = mean(&cross);
    report.cross_track_max_m = cross.iter().cloned().fold(0.0, f64::max);
    report.depth_error_mean_m = mean(&depth_errors);
    report.ekf_error_mean_m = mean(&ekf_errors);
    report.estimate_error_mean_m = mean(&estimate_errors);
    report.attitude_yaw_bias_deg = mean(&yaw_errors);
    report.sim_yaw_minus_course_deg = mean(&crab);
    report.attitude_yaw_error_mean_deg = mean(&yaw_errors.iter().map(|e| e.abs()).collect::<Vec<_>>());
    report.estimate_yaw_bias_deg = mean(&estimate_yaw_errors);
    report.estimate_yaw_error_mean_deg = mean(&estimate_yaw_errors.iter().map(|e| e.abs()).collect::<Vec<_>>());
    report.consistent_share = consistent as f64 / report.estimates_with_covariance.max(1) as f64;
    if let Some(armed) = report.armed_s {
        let flown = report.wall_s - armed;
        let progress = report.progress_m - report.guided_from_m;
        report.planned_m = carrot_station - report.guided_from_m;
        report.covered_share = if report.planned_m > 0.0 { progress / report.planned_m } else { 0.0 };
        if flown > 0.0 {
            report.along_track_speed_mps = progress / flown;
            report.planned_speed_mps = report.planned_m / flown;
        }
    }
    if drive {
        report.failures = report.failures();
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
        assert!((station_on_route(Point2::new(5.0, 2.0), &route).1 - 2.0).abs() < 1e-12);
        assert!((station_on_route(Point2::new(13.0, 4.0), &route).1 - 5.0).abs() < 1e-12);
        let bent = [Point2::new(0.0, 0.0), Point2::new(10.0, 0.0), Point2::new(10.0, 10.0)];
        let (station, off) = station_on_route(Point2::new(11.0, 4.0), &bent);
        assert!((station - 14.0).abs() < 1e-12 && (off - 1.0).abs() < 1e-12);
        // Out and back along the same line: near the start, the way back is not the progress.
        let back = [Point2::new(0.0, 0.0), Point2::new(10.0, 0.0), Point2::new(0.0, 0.5)];
        assert!(station_near(Point2::new(1.0, 0.3), &back, Some((0.5, 5.0))).0 < 2.0);
        assert!(station_near(Point2::new(1.0, 0.3), &back, Some((18.0, 5.0))).0 > 17.0);
    }

    #[test]
    fn the_hand_flown_sticks_turn_towards_the_route_and_hold_the_depth() {
        let trajectory = Trajectory::through("east", 2.0, 0.5, vec![Point2::new(0.0, 0.0), Point2::new(50.0, 0.0)]);
        let route = trajectory.route();
        let at = |x: f64, y: f64, yaw: f64, depth: f64| VehicleState {
            pose: Pose2::new(x, y, yaw),
            depth,
            ..VehicleState::default()
        };
        // On the route, facing along it, at depth: straight on, forward, throttle neutral.
        let (s, station) = hand_sticks(&at(10.0, 0.0, 0.0, 2.0), &route, 10.0, &trajectory);
        assert!((station - 10.0).abs() < 1e-9 && s.yaw == 0 && s.forward > 300 && s.throttle == 500, "{s:?}");
        // Turned 90 deg to the left of it (yaw +90 deg in the local frame): turn back, slowly.
        let (s, _) = hand_sticks(&at(10.0, 0.0, std::f64::consts::FRAC_PI_2, 2.0), &route, 10.0, &trajectory);
        assert!(s.yaw < -300, "{s:?}");
        // Off to one side: steer towards the route ahead.
        let (left, _) = hand_sticks(&at(10.0, 3.0, 0.0, 2.0), &route, 10.0, &trajectory);
        let (right, _) = hand_sticks(&at(10.0, -3.0, 0.0, 2.0), &route, 10.0, &trajectory);
        assert!(left.yaw.signum() == -right.yaw.signum() && left.yaw != 0, "{left:?} {right:?}");
        // Too shallow: throttle down; too deep: up.
        assert!(hand_sticks(&at(10.0, 0.0, 0.0, 0.5), &route, 10.0, &trajectory).0.throttle < 500);
        assert!(hand_sticks(&at(10.0, 0.0, 0.0, 3.0), &route, 10.0, &trajectory).0.throttle > 500);
    }

    #[test]
    fn a_vehicle_that_never_moved_fails_and_one_that_flew_passes() {
        let flew = FollowReport {
            ekf_external_nav_s: Some(20.0),
            armed_s: Some(24.0),
            planned_m: 60.0,
            progress_m: 58.0,
            covered_share: 58.0 / 60.0,
            along_track_speed_mps: 0.48,
            planned_speed_mps: 0.5,
            depth_error_mean_m: 0.1,
            cross_track_mean_m: 0.4,
            ..FollowReport::default()
        };
        assert!(flew.failures().is_empty(), "{:?}", flew.failures());
        // What the old follower gave: the EKF on the estimates, the vehicle disarmed at its start.
        let parked = FollowReport {
            ekf_external_nav_s: Some(20.0),
            planned_speed_mps: 0.5,
            depth_error_mean_m: f64::NAN,
            cross_track_mean_m: f64::NAN,
            ..FollowReport::default()
        };
        let f = parked.failures();
        assert!(f.iter().any(|m| m.contains("never armed")) && f.iter().any(|m| m.contains("covered")), "{f:?}");
        let crept = FollowReport { along_track_speed_mps: 0.12, covered_share: 0.25, ..flew.clone() };
        assert_eq!(crept.failures().len(), 2, "{:?}", crept.failures());
        // Flown, but on estimates that claimed more than they knew, or started off in heading.
        let overconfident = FollowReport {
            estimates_with_covariance: 1000,
            consistent_share: 0.42,
            first_estimate_yaw_error_deg: Some(46.9),
            ..flew
        };
        let f = overconfident.failures();
        assert!(f.len() == 2 && f[0].contains("42.0 %") && f[1].contains("+46.9 deg"), "{f:?}");
    }
}
