//! The SITL follower against a stand-in for ArduSub SITL on TCP: the stand-in answers the
//! follower as SITL would (SIM_STATE with positions in lat_int/lon_int and degE7 in the float
//! fields, a vehicle that moves towards the last SET_POSITION_TARGET_LOCAL_NED), and the test
//! checks what the follower asked for and sent (interval, GUIDED, arm, targets, DVL) and that
//! the flown track stays near the plan.

use mavlink::dialects::ardupilotmega as mav;
use oislam::autopilot::MavlinkEncoder;
use oislam::autopilot::intake::MavlinkFramer;
use oislam::geometry::Point2;
use oislam::sim::{MissionConfig, builtin_world, resolve_trajectory};
use oislam_hil::oculus::Endpoints;
use oislam_hil::sitl::{FollowOptions, follow};
use std::io::{Read, Write};
use std::net::{TcpListener, UdpSocket};
use std::sync::atomic::AtomicBool;
use std::time::{Duration, Instant};

#[test]
fn follower_drives_a_sitl_stand_in_along_the_route() {
    let world = builtin_world("val-marina").unwrap();
    let trajectory = resolve_trajectory("fly-through-lr", &world, 0).unwrap();
    let georef = world.georef;
    let start = oislam::sim::vehicle::Vehicle::new(&trajectory, Default::default()).state.pose.translation();
    let sitl = TcpListener::bind("127.0.0.1:0").unwrap();
    let addr = sitl.local_addr().unwrap();
    let stand_in = std::thread::spawn(move || {
        let (mut link, _) = sitl.accept().unwrap();
        link.set_nonblocking(true).unwrap();
        let (mut enc, mut framer) = (MavlinkEncoder::new(), MavlinkFramer::new());
        let mut ned = georef.local_to_ned(start);
        let mut target: Option<Point2> = None;
        let mut heard = Vec::new();
        let t0 = Instant::now();
        let mut buf = vec![0u8; 1 << 16];
        let mut last = Instant::now();
        let (mut said_ekf, mut last_heartbeat) = (false, Instant::now());
        while t0.elapsed() < Duration::from_secs(8) {
            match link.read(&mut buf) {
                Ok(0) => break,
                Ok(n) => framer.push(&buf[..n]),
                Err(_) => {}
            }
            while let Some((h, m)) = framer.next_message() {
                if let mav::MavMessage::SET_POSITION_TARGET_LOCAL_NED(p) = &m {
                    target = Some(Point2::new(p.x as f64, p.y as f64));
                }
                heard.push((h.system_id, m));
            }
            // As SITL: EKF3 on the estimates after half a second; armed in GUIDED once asked.
            if !said_ekf && t0.elapsed() > Duration::from_millis(500) {
                said_ekf = true;
                let text = mav::MavMessage::STATUSTEXT(mav::STATUSTEXT_DATA {
                    severity: mav::MavSeverity::MAV_SEVERITY_INFO,
                    text: {
                        let mut b = [0u8; 50];
                        let t = b"EKF3 IMU0 is using external nav data";
                        b[..t.len()].copy_from_slice(t);
                        b.into()
                    },
                    id: 0,
                    chunk_seq: 0,
                });
                let _ = link.write_all(&enc.encode_message((1, 1), &text));
            }
            let asked_to_arm = heard.iter().any(|(_, m)| {
                matches!(m, mav::MavMessage::COMMAND_LONG(l) if l.command == mav::MavCmd::MAV_CMD_COMPONENT_ARM_DISARM)
            });
            if asked_to_arm && last_heartbeat.elapsed() >= Duration::from_millis(200) {
                last_heartbeat = Instant::now();
                let hb = mav::MavMessage::HEARTBEAT(mav::HEARTBEAT_DATA {
                    custom_mode: 4,
                    mavtype: mav::MavType::MAV_TYPE_SUBMARINE,
                    autopilot: mav::MavAutopilot::MAV_AUTOPILOT_ARDUPILOTMEGA,
                    base_mode: mav::MavModeFlag::MAV_MODE_FLAG_SAFETY_ARMED
                        | mav::MavModeFlag::MAV_MODE_FLAG_CUSTOM_MODE_ENABLED,
                    system_status: mav::MavState::MAV_STATE_ACTIVE,
                    mavlink_version: 3,
                });
                let _ = link.write_all(&enc.encode_message((1, 1), &hb));
            }
            if last.elapsed() >= Duration::from_millis(20) {
                let dt = last.elapsed().as_secs_f64();
                last = Instant::now();
                // A sub that closes on its target at up to 1 m/s.
                let mut v = Point2::new(0.0, 0.0);
                if let Some(t) = target {
                    let d = t - ned;
                    let dist = (d.x * d.x + d.y * d.y).sqrt();
                    if dist > 1e-6 {
                        let speed = dist.min(1.0);
                        v = Point2::new(d.x / dist * speed, d.y / dist * speed);
                    }
                }
                ned = ned + Point2::new(v.x * dt, v.y * dt);
                let (lat, lon) = georef.ned_to_geodetic(ned);
                let state = mav::MavMessage::SIM_STATE(mav::SIM_STATE_DATA {
                    lat_int: (lat * 1e7).round() as i32,
                    lon_int: (lon * 1e7).round() as i32,
                    lat: (lat * 1e7) as f32,
                    lon: (lon * 1e7) as f32,
                    alt: -2.0,
                    yaw: v.y.atan2(v.x) as f32,
                    vn: v.x as f32,
                    ve: v.y as f32,
                    ..Default::default()
                });
                let _ = link.write_all(&enc.encode_message((1, 1), &state));
            }
            std::thread::sleep(Duration::from_millis(2));
        }
        heard
    });
    let sonar = Endpoints {
        data: TcpListener::bind("127.0.0.1:0").unwrap(),
        status: UdpSocket::bind("127.0.0.1:0").unwrap(),
        status_to: UdpSocket::bind("127.0.0.1:0").unwrap().local_addr().unwrap(),
    };
    let options = FollowOptions {
        sitl: addr.to_string(),
        drive: true,
        duration_s: Some(7.0),
        feed_truth: false,
        by_hand_until_nav: false,
    };
    let report =
        follow(world, &trajectory, MissionConfig::default(), &options, &sonar, &AtomicBool::new(false)).unwrap();
    let heard = stand_in.join().unwrap();
    let command = |c: mav::MavCmd| {
        heard.iter().find_map(|(_, m)| match m {
            mav::MavMessage::COMMAND_LONG(l) if l.command == c => Some((l.param1, l.param2)),
            _ => None,
        })
    };
    assert_eq!(command(mav::MavCmd::MAV_CMD_SET_MESSAGE_INTERVAL), Some((108.0, 20_000.0)));
    assert_eq!(command(mav::MavCmd::MAV_CMD_DO_SET_MODE), Some((1.0, 4.0)));
    assert_eq!(command(mav::MavCmd::MAV_CMD_COMPONENT_ARM_DISARM).map(|c| c.0), Some(1.0));
    let targets = heard.iter().filter(|(_, m)| matches!(m, mav::MavMessage::SET_POSITION_TARGET_LOCAL_NED(_))).count();
    assert!(targets >= 20, "{targets} position targets in 7 s");
    // The DVL as the BlueOS extension posts it: system 255, at its 5 Hz.
    let dvl = heard.iter().filter(|(s, m)| *s == 255 && matches!(m, mav::MavMessage::VISION_POSITION_DELTA(_))).count();
    assert!((25..=40).contains(&dvl), "{dvl} DVL reports in 7 s");
    assert!(report.sim_states > 200, "{report:?}");
    assert!(report.cross_track_mean_m < 1.0, "{report:?}");
    // The pilot armed only after EKF3 said it navigates on the estimates, and saw it armed.
    let (ekf, armed) = (report.ekf_external_nav_s.unwrap(), report.armed_s.unwrap());
    assert!(ekf <= armed && report.arm_attempts >= 1, "{report:?}");
}
