//! The companion's core fed in-process, as the runtime and the replay feed it: every message in
//! (heartbeat, attitude, depth, both DVL forms, origin) and out (heartbeat, VISION_POSITION_ESTIMATE
//! or ODOMETRY with their extension fields, STATUSTEXT) through real MAVLink bytes, and bad
//! input on every stream without a panic or a stall.

use mavlink::MavHeader;
use mavlink::dialects::ardupilotmega as mav;
use oislam::autopilot::intake::MavlinkFramer;
use oislam::autopilot::{MavlinkEncoder, TelemetrySample};
use oislam::clock::NoClock;
use oislam::companion::config::{CompanionConfig, MapConfig, OutputMessage};
use oislam::companion::core::Companion;
use oislam::overhead::Georeference;
use oislam::record::Stream;
use oislam::sonar::protocol::MessageHeader;

fn heartbeat() -> mav::MavMessage {
    MavlinkEncoder::message(&TelemetrySample::Heartbeat { time_boot_s: 0.0 }).1
}

/// The autopilot's side: 10 s of a vehicle heading north-east at 0.5 m/s, 2 m deep, with the
/// DVL as VISION_SPEED_ESTIMATE (NED) or VISION_POSITION_DELTA (body), and the origin echoed.
struct Autopilot {
    enc: MavlinkEncoder,
    framer: MavlinkFramer,
    origin_sent: bool,
    pub received: Vec<mav::MavMessage>,
}

impl Autopilot {
    fn frames(&mut self, t: f64, speed_form: bool) -> Vec<u8> {
        let ap = (1, 1);
        let mut b = Vec::new();
        let yaw = std::f64::consts::FRAC_PI_4;
        if ((t * 10.0).round() as u64).is_multiple_of(10) {
            b.extend(self.enc.encode_message(ap, &heartbeat()));
        }
        b.extend(self.enc.encode_message(
            ap,
            &mav::MavMessage::ATTITUDE(mav::ATTITUDE_DATA {
                time_boot_ms: (t * 1e3) as u32 + 60_000,
                yaw: yaw as f32,
                ..Default::default()
            }),
        ));
        b.extend(self.enc.encode_message(
            ap,
            &mav::MavMessage::SCALED_PRESSURE2(mav::SCALED_PRESSURE2_DATA {
                time_boot_ms: (t * 1e3) as u32 + 60_000,
                press_abs: (101_325.0 + 1025.0 * 9.80665 * 2.0) as f32 / 100.0,
                ..Default::default()
            }),
        ));
        let dvl = if speed_form {
            mav::MavMessage::VISION_SPEED_ESTIMATE(mav::VISION_SPEED_ESTIMATE_DATA {
                usec: (t * 1e6) as u64,
                x: (0.5 * yaw.cos()) as f32,
                y: (0.5 * yaw.sin()) as f32,
                ..Default::default()
            })
        } else {
            mav::MavMessage::VISION_POSITION_DELTA(mav::VISION_POSITION_DELTA_DATA {
                time_usec: 0,
                time_delta_usec: 100_000,
                position_delta: [0.05, 0.0, 0.0],
                confidence: 90.0,
                ..Default::default()
            })
        };
        b.extend(self.enc.encode_message((255, 0), &dvl));
        b
    }

    fn hear(&mut self, bytes: &[u8]) -> Vec<(MavHeader, mav::MavMessage)> {
        self.framer.push(bytes);
        let mut out = Vec::new();
        while let Some(m) = self.framer.next_message() {
            out.push(m);
        }
        out
    }
}

#[allow(deprecated)] // SET_GPS_GLOBAL_ORIGIN, which ArduSub takes
fn fly(config: CompanionConfig, speed_form: bool, mut spoil: impl FnMut(u64, &mut Companion)) -> Autopilot {
    let mut core = Companion::new(config, Box::new(NoClock));
    let mut ap = Autopilot {
        enc: MavlinkEncoder::new(),
        framer: MavlinkFramer::new(),
        origin_sent: false,
        received: Vec::new(),
    };
    let mut pending = Vec::new();
    for k in 0..100u64 {
        let t = k as f64 * 0.1;
        let t_ns = (t * 1e9) as u64 + 1_000_000_000;
        spoil(k, &mut core);
        let mut out = std::mem::take(&mut pending);
        out.extend(core.on_record(Stream::Mavlink, t_ns, &ap.frames(t, speed_form)).to_autopilot);
        out.extend(core.on_tick(t_ns + 50_000_000).to_autopilot);
        for (h, m) in ap.hear(&out) {
            assert_eq!((h.system_id, h.component_id), (1, 197));
            if let mav::MavMessage::SET_GPS_GLOBAL_ORIGIN(o) = &m
                && !ap.origin_sent
            {
                ap.origin_sent = true;
                let echo = mav::MavMessage::GPS_GLOBAL_ORIGIN(mav::GPS_GLOBAL_ORIGIN_DATA {
                    latitude: o.latitude,
                    longitude: o.longitude,
                    altitude: o.altitude,
                    time_usec: 0,
                });
                let bytes = ap.enc.encode_message((1, 1), &echo);
                pending = core.on_record(Stream::Mavlink, t_ns + 1, &bytes).to_autopilot;
            }
            ap.received.push(m);
        }
    }
    ap
}

fn with_map() -> CompanionConfig {
    CompanionConfig {
        map: Some(MapConfig {
            georef: Georeference { latitude_deg: 40.746, longitude_deg: -74.0255, x_axis_heading_deg: 75.0 },
            overhead_image: None,
            overhead_mask: None,
            outlines: None,
            initial_north_m: Some(10.0),
            initial_east_m: Some(-5.0),
            initial_heading_deg: Some(45.0),
            initial_sigma_m: 1.0,
            initial_sigma_deg: 1.0,
            colours: Default::default(),
            relief: None,
        }),
        ..CompanionConfig::default()
    }
}

fn estimates(ap: &Autopilot) -> Vec<mav::VISION_POSITION_ESTIMATE_DATA> {
    ap.received
        .iter()
        .filter_map(|m| match m {
            mav::MavMessage::VISION_POSITION_ESTIMATE(v) => Some(v.clone()),
            _ => None,
        })
        .collect()
}

#[test]
fn both_dvl_forms_give_the_same_track_from_the_configured_start() {
    for speed_form in [false, true] {
        let ap = fly(with_map(), speed_form, |_, _| {});
        let est = estimates(&ap);
        assert!(est.len() >= 60, "{} estimates", est.len());
        assert!(est.windows(2).all(|w| w[1].usec > w[0].usec));
        let last = est.last().unwrap();
        // About 4.5 m north-east of (10, -5) after the origin settled.
        let (dn, de) = (last.x as f64 - 10.0, last.y as f64 + 5.0);
        assert!((dn - de).abs() < 0.3 && dn > 2.5 && dn < 3.6, "speed form {speed_form}: ({dn}, {de})");
        assert!((last.z - 2.0).abs() < 0.01 && (last.yaw as f64 - std::f64::consts::FRAC_PI_4).abs() < 1e-3);
        assert!(last.covariance[0] > 0.0 && last.covariance[6] > 0.0 && last.covariance[20] > 0.0);
        assert_eq!(last.reset_counter, 0);
        let texts: Vec<String> = ap
            .received
            .iter()
            .filter_map(|m| match m {
                mav::MavMessage::STATUSTEXT(t) => Some(t.text.to_str().unwrap().to_string()),
                _ => None,
            })
            .collect();
        assert!(texts.iter().any(|t| t.contains("EKF origin")), "{texts:?}");
    }
}

#[test]
fn with_a_map_but_no_position_nothing_goes_to_ekf3_before_the_sonar_localises() {
    let mut config = with_map();
    if let Some(m) = &mut config.map {
        (m.initial_north_m, m.initial_east_m) = (None, None);
    }
    // The same dive as above, heard in full: a position in no map's frame is never sent.
    let ap = fly(config, false, |_, _| {});
    assert!(estimates(&ap).is_empty(), "{} estimates", estimates(&ap).len());
    assert!(ap.received.iter().any(|m| matches!(m, mav::MavMessage::HEARTBEAT(_))));
}

#[test]
fn odometry_goes_out_in_the_frames_ekf3_accepts() {
    let mut config = with_map();
    config.output.message = OutputMessage::Odometry;
    let ap = fly(config, false, |_, _| {});
    let odo: Vec<_> = ap
        .received
        .iter()
        .filter_map(|m| match m {
            mav::MavMessage::ODOMETRY(o) => Some(o.clone()),
            _ => None,
        })
        .collect();
    assert!(odo.len() >= 60);
    assert!(estimates(&ap).is_empty());
    let o = odo.last().unwrap();
    assert_eq!((o.frame_id, o.child_frame_id), (mav::MavFrame::MAV_FRAME_LOCAL_FRD, mav::MavFrame::MAV_FRAME_BODY_FRD));
    assert!((o.vx - 0.5).abs() < 1e-3 && o.vy.abs() < 1e-3);
    let [w, _, _, z] = o.q;
    assert!(((2.0 * (w * z) as f64).atan2(1.0 - 2.0 * (z * z) as f64) - std::f64::consts::FRAC_PI_4).abs() < 1e-3);
    assert!(o.pose_covariance[0] > 0.0);
}

#[test]
fn garbage_truncated_frames_and_lying_sonar_sizes_change_nothing_for_the_rest() {
    let clean = estimates(&fly(with_map(), false, |_, _| {}));
    let spoiled = estimates(&fly(with_map(), false, |k, core| {
        let t_ns = k * 100_000_000 + 1_000_000_000 - 1;
        // Line noise, a cut MAVLink 2 frame, a frame with a bad checksum.
        core.on_record(Stream::Mavlink, t_ns, &[0x00, 0x55, 0xFD, 0x09, 0x00]);
        core.on_record(Stream::Mavlink, t_ns, &[0xAA; 17]);
        // A sonar message announcing a payload of 4 GB, another claiming 0 bytes of ping.
        let mut lying = Vec::new();
        MessageHeader { msg_id: 0x23, payload_size: u32::MAX, ..Default::default() }.encode(&mut lying);
        core.on_record(Stream::OculusTcp, t_ns, &lying);
        let mut empty = Vec::new();
        MessageHeader { msg_id: 0x23, payload_size: 0, msg_version: 2, ..Default::default() }.encode(&mut empty);
        core.on_record(Stream::OculusTcp, t_ns, &empty);
        core.on_record(Stream::OculusStatus, t_ns, &[1, 2, 3]);
    }));
    assert_eq!(clean.len(), spoiled.len());
    let (a, b) = (clean.last().unwrap(), spoiled.last().unwrap());
    assert!((a.x - b.x).abs() < 1e-6 && (a.y - b.y).abs() < 1e-6);
}
