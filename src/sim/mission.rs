//! One simulated mission: the vehicle flies a trajectory in a world; the sensors, the autopilot
//! link and the sonar produce exactly the bytes a companion computer would receive, each
//! stamped with the companion's monotonic arrival time, plus ground truth.

use super::sensors::{SensorModel, Sensors};
use super::sonar::{AcousticScene, PingGeometry, SonarModel, SonarMounting, SonarSynthesizer};
use super::trajectory::Trajectory;
use super::vehicle::{Vehicle, VehicleLimits, VehicleState};
use super::world::World;
use crate::autopilot::MavlinkEncoder;
use crate::record::{GroundTruth, Stream};
use crate::sonar::protocol::{FireConfig, Layout, MessageHeader, SimplePing, StatusMessage, msg_id};
use crate::sonar::{M750D_DEVICE_ID, SonarDevice};
use rand::SeedableRng;
use rand_chacha::ChaCha8Rng;
use serde::{Deserialize, Serialize};
use std::cmp::Reverse;
use std::collections::BinaryHeap;

/// 2026-01-01T00:00:00Z: the simulated wall clock starts here, so recordings are reproducible.
pub const SIM_EPOCH_UNIX_NS: u64 = 1_767_225_600_000_000_000;

/// Everything about a simulated mission except the world and the trajectory.
#[derive(Debug, Clone, Serialize, Deserialize)]
#[serde(deny_unknown_fields, default)]
pub struct MissionConfig {
    pub seed: u64,
    pub sensors: SensorModel,
    pub sonar: SonarModel,
    pub mounting: SonarMounting,
    /// Sonar range (m), gain (%), beams (256 or 512) and ping layout version (1 or 2).
    pub sonar_range_m: f64,
    pub sonar_gain_percent: f64,
    pub sonar_beams: u16,
    pub sonar_ping_version: u8,
    pub sonar_rate_hz: f64,
    pub ground_truth_rate_hz: f64,
    /// Integration step of the vehicle model, seconds.
    pub step_s: f64,
    /// How long the autopilot and the companion were up before the mission started, seconds.
    pub autopilot_uptime_s: f64,
    pub companion_uptime_s: f64,
}

impl Default for MissionConfig {
    fn default() -> Self {
        Self {
            seed: 0,
            sensors: SensorModel::default(),
            sonar: SonarModel::default(),
            mounting: SonarMounting::default(),
            sonar_range_m: 30.0,
            sonar_gain_percent: 50.0,
            sonar_beams: 512,
            sonar_ping_version: 2,
            sonar_rate_hz: 5.0,
            ground_truth_rate_hz: 20.0,
            step_s: 0.01,
            autopilot_uptime_s: 180.0,
            companion_uptime_s: 240.0,
        }
    }
}

impl MissionConfig {
    /// The fire message a companion would have sent: 750 kHz, metres, simple return, 8-bit.
    pub fn fire(&self) -> FireConfig {
        use crate::sonar::protocol::flags;
        let mut f = FireConfig {
            range: self.sonar_range_m,
            gain_percent: self.sonar_gain_percent,
            flags: flags::RANGE_IN_METRES | flags::SIMPLE_RETURN | flags::GAIN_ASSIST,
            ..FireConfig::default()
        };
        if self.sonar_beams == 512 {
            f.flags |= flags::BEAMS_512;
        }
        f
    }
}

/// One thing the companion receives, or a ground-truth sample.
#[derive(Debug, Clone, PartialEq)]
pub struct Arrival {
    /// Companion monotonic clock, nanoseconds.
    pub t_ns: u64,
    pub stream: Stream,
    pub bytes: Vec<u8>,
}

/// A true pose sample, NED from the georeference origin, with mission time.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct TruthSample {
    pub t_ns: u64,
    pub truth: GroundTruth,
}

/// Arrivals not yet due, earliest first: (arrival ns, sequence, stream, bytes).
type Pending = BinaryHeap<Reverse<(u64, u64, u8, Vec<u8>)>>;

/// Runs a mission to completion, calling `sink` with every arrival in time order and
/// `progress` with the fraction of the route flown.
pub fn run_mission(
    world: &World,
    trajectory: &Trajectory,
    config: &MissionConfig,
    mut sink: impl FnMut(Arrival),
    mut progress: impl FnMut(f64),
) {
    let mut vehicle = Vehicle::new(trajectory, VehicleLimits::default());
    let heading_offset = world.georef.x_axis_heading_deg.to_radians();
    let stream = |k: u64| {
        let mut r = ChaCha8Rng::seed_from_u64(config.seed);
        r.set_stream(k);
        r
    };
    let mut sensors =
        Sensors::new(config.sensors, stream(1), heading_offset, config.autopilot_uptime_s, SIM_EPOCH_UNIX_NS / 1000);
    let mut sonar_rng = stream(2);
    let scene = AcousticScene::of_mission(world, &config.sonar);
    let fire = config.fire();
    let layout = if config.sonar_ping_version == 1 { Layout::V1 } else { Layout::V2 };
    let mut encoder = MavlinkEncoder::new();
    let mono = |t: f64| ((config.companion_uptime_s + t).max(0.0) * 1e9).round() as u64;
    // Arrivals wait here until the simulation clock passes them, so the output is in order.
    let mut queue: Pending = BinaryHeap::new();
    let mut seq = 0u64;
    let mut push = |queue: &mut Pending, t_ns: u64, s: Stream, b: Vec<u8>| {
        queue.push(Reverse((t_ns, seq, s as u8, b)));
        seq += 1;
    };
    let total = trajectory.length().max(1.0);
    let mut flown = 0.0;
    let (mut next_ping, mut next_truth, mut next_status, mut next_progress) = (0.5, 0.0, 0.0, 0.0);
    let mut ping_id = 1u32;
    let mut samples = Vec::new();
    let dt = config.step_s;
    let sound_speed = super::sonar::speed_of_sound(config.sonar.water_temperature_c, fire.salinity, trajectory.depth_m);
    let synthesizer = SonarSynthesizer::new(config.sonar, fire, sound_speed);
    loop {
        let s = vehicle.state;
        let local = s.pose.translation();
        let seafloor = world.seafloor.depth_at(local);
        samples.clear();
        sensors.sample(&s, seafloor, &mut samples);
        for sample in &samples {
            let bytes = encoder.encode(sample);
            // Serial/UDP latency through the router: a couple of milliseconds.
            let t = mono(s.t) + 2_000_000 + bytes.len() as u64 * 10_000;
            push(&mut queue, t, Stream::Mavlink, bytes);
        }
        if s.t + 1e-9 >= next_truth {
            next_truth += 1.0 / config.ground_truth_rate_hz;
            push(&mut queue, mono(s.t), Stream::GroundTruth, ground_truth(world, &s).encode());
        }
        if s.t + 1e-9 >= next_status {
            next_status += 1.0;
            push(&mut queue, mono(s.t) + 500_000, Stream::OculusStatus, status_message(0).encode());
        }
        if s.t + 1e-9 >= next_ping {
            next_ping += 1.0 / config.sonar_rate_hz;
            let pose = config.mounting.sonar_pose(&s.pose);
            let geometry =
                PingGeometry { pose, depth_m: s.depth + config.mounting.z_m, tilt_deg: config.mounting.tilt_deg };
            let image = synthesizer.synthesize(&scene, &geometry, &mut sonar_rng);
            let ping = ping_message(
                &fire,
                layout,
                ping_id,
                s.t + config.autopilot_uptime_s,
                sound_speed,
                &image,
                &s,
                heading_offset,
            );
            ping_id += 1;
            let bytes = ping.encode();
            // Two-way travel to the maximum range, then 100 Mbit/s Ethernet.
            let travel = 2.0 * image.max_range() / sound_speed;
            let t = mono(s.t + travel) + bytes.len() as u64 * 80;
            push(&mut queue, t, Stream::OculusTcp, bytes);
        }
        let now = mono(s.t);
        while queue.peek().is_some_and(|Reverse(a)| a.0 <= now) {
            let Reverse((t_ns, _, st, bytes)) = queue.pop().expect("peeked");
            sink(Arrival { t_ns, stream: Stream::from_u8(st).expect("own stream ids"), bytes });
        }
        if vehicle.finished() && s.surge < 0.02 {
            break;
        }
        vehicle.step(dt);
        flown += vehicle.state.pose.translation().distance(local);
        if flown / total >= next_progress {
            progress((flown / total).min(1.0));
            next_progress += 0.01;
        }
        if s.t > 4.0 * total / trajectory.speed_mps + 600.0 {
            // A trajectory the guidance cannot complete (e.g. hand-written with a loop it can
            // never reach) still ends.
            break;
        }
    }
    while let Some(Reverse((t_ns, _, st, bytes))) = queue.pop() {
        sink(Arrival { t_ns, stream: Stream::from_u8(st).expect("own stream ids"), bytes });
    }
    progress(1.0);
}

/// The true state in NED.
pub fn ground_truth(world: &World, s: &VehicleState) -> GroundTruth {
    let ned = world.georef.local_to_ned(s.pose.translation());
    GroundTruth {
        north: ned.x,
        east: ned.y,
        depth: s.depth,
        roll: 0.0,
        pitch: 0.0,
        yaw: crate::geometry::wrap_angle(s.pose.yaw + world.georef.x_axis_heading_deg.to_radians()),
        surge: s.surge,
        sway: s.sway,
        yaw_rate: s.yaw_rate,
    }
}

/// The status datagram of a healthy M750d on 192.168.2.42, `status_bits` or'ed in
/// (e.g. 1 << 14 overheat, 1 << 16 transmit failure).
pub fn status_message(status_bits: u32) -> StatusMessage {
    StatusMessage {
        header: MessageHeader { src_device_id: M750D_DEVICE_ID, msg_id: 0, msg_version: 0, ..Default::default() },
        device_id: M750D_DEVICE_ID as u32,
        device_type: 1,
        part_number: crate::sonar::protocol::PART_M750D,
        status: 3 | status_bits,
        firmware: [(0x0201_0010, 0), (0x0201_0010, 0), (0x0000_0105, 0)],
        ip_addr: [192, 168, 2, 42],
        ip_mask: [255, 255, 255, 0],
        connected_ip_addr: [192, 168, 2, 2],
        mac_addr: [0x00, 0x1d, 0x31, 0x00, 0x82, 0xee],
        temperature: [31.5; 8],
        pressure: 1.2,
    }
}

/// Wraps a synthesised image as the sonar's ping message.
#[allow(clippy::too_many_arguments)]
pub fn ping_message(
    fire: &FireConfig,
    layout: Layout,
    ping_id: u32,
    sonar_uptime_s: f64,
    sound_speed: f64,
    image: &crate::sonar::PolarImage,
    s: &VehicleState,
    heading_offset: f64,
) -> SimplePing {
    let device = SonarDevice::m750d(fire.master_mode);
    // Real sonars echo junk in the pingRate byte; clients must not rely on it.
    let echo = FireConfig { ping_rate: (ping_id.wrapping_mul(37) as u8) ^ 0xC3, speed_of_sound: sound_speed, ..*fire };
    SimplePing {
        header: MessageHeader {
            src_device_id: M750D_DEVICE_ID,
            msg_id: msg_id::SIMPLE_PING_RESULT,
            ..Default::default()
        },
        layout,
        fire: echo,
        ping_id,
        status: if layout == Layout::V2 { 192 } else { 0 },
        frequency: device.frequency_hz,
        temperature: 31.5,
        pressure: 1.0 + 0.1 * s.depth,
        heading: (s.pose.yaw + heading_offset).to_degrees().rem_euclid(360.0),
        pitch: 0.0,
        roll: 0.0,
        speed_of_sound_used: sound_speed,
        ping_start_time: if layout == Layout::V2 {
            (sonar_uptime_s * 1e6).round() / 1e6
        } else {
            sonar_uptime_s.floor()
        },
        data_size: 0,
        range_resolution: image.range_resolution,
        n_ranges: image.n_ranges as u16,
        n_beams: image.n_beams as u16,
        spare: [0, 0, 0, 0x0100_0200],
        image_offset: crate::sonar::protocol::IMAGE_OFFSET,
        bearings: image.bearings.iter().map(|b| (b.to_degrees() * 100.0).round() as i16).collect(),
        gains: None,
        image: image.intensity.clone(),
    }
}
