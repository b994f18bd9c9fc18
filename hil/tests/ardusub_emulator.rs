//! The emulated ArduSub, message by message: parameters, stream rates, the origin once per boot,
//! TIMESYNC, the checks EKF3 applies to what the companion sends, and its EKF status.

use mavlink::dialects::ardupilotmega as mav;
use oislam::autopilot::intake::MavlinkFramer;
use oislam::autopilot::{AttitudeSample, MavlinkEncoder, TelemetrySample};
use oislam::sim::vehicle::VehicleState;
use oislam_hil::ardusub::{AutopilotEmulator, parse_params};

fn emulator() -> AutopilotEmulator {
    let params = parse_params(include_str!("../../firmware-params/ardusub-4.5-extnav.params")).unwrap();
    let world = oislam::sim::builtin_world("val-marina").unwrap();
    AutopilotEmulator::new(params, world.georef, 180.0)
}

fn from_companion(enc: &mut MavlinkEncoder, m: &mav::MavMessage) -> Vec<u8> {
    enc.encode_message((1, 197), m)
}

fn replies(emu: &mut AutopilotEmulator) -> Vec<mav::MavMessage> {
    let mut f = MavlinkFramer::new();
    for frame in std::mem::take(&mut emu.outbox) {
        f.push(&frame);
    }
    let mut out = Vec::new();
    while let Some((_, m)) = f.next_message() {
        out.push(m);
    }
    out
}

fn vpe(usec: u64, x: f32, reset_counter: u8) -> mav::MavMessage {
    mav::MavMessage::VISION_POSITION_ESTIMATE(mav::VISION_POSITION_ESTIMATE_DATA {
        usec,
        x,
        covariance: [0.1; 21],
        reset_counter,
        ..Default::default()
    })
}

#[test]
#[allow(deprecated)] // SET_GPS_GLOBAL_ORIGIN, which ArduSub takes
fn parameters_rates_origin_and_ekf_checks() {
    let mut emu = emulator();
    let mut enc = MavlinkEncoder::new();
    let truth = VehicleState::default();
    let mut send = |emu: &mut AutopilotEmulator, m: mav::MavMessage, wall: f64| {
        let b = from_companion(&mut enc, &m);
        emu.receive(&b, wall, wall, &truth);
    };

    // The parameter protocol over the firmware-params file.
    send(&mut emu, mav::MavMessage::PARAM_REQUEST_LIST(Default::default()), 0.0);
    let values: Vec<_> = replies(&mut emu)
        .into_iter()
        .filter_map(|m| match m {
            mav::MavMessage::PARAM_VALUE(p) => Some((p.param_id.to_str().unwrap().to_string(), p.param_value)),
            _ => None,
        })
        .collect();
    assert!(values.contains(&("VISO_TYPE".to_string(), 1.0)) && values.contains(&("EK3_SRC1_POSXY".to_string(), 6.0)));
    send(
        &mut emu,
        mav::MavMessage::PARAM_SET(mav::PARAM_SET_DATA {
            param_value: 80.0,
            param_id: "VISO_DELAY_MS".into(),
            ..Default::default()
        }),
        0.0,
    );
    assert!(replies(&mut emu).iter().any(
        |m| matches!(m, mav::MavMessage::PARAM_VALUE(p) if p.param_id.to_str().unwrap() == "VISO_DELAY_MS" && p.param_value == 80.0)
    ));

    // ATTITUDE at ArduSub's default 10 Hz, then at the 25 Hz asked for.
    let att = |t: f64| {
        TelemetrySample::Attitude(AttitudeSample {
            time_boot_s: t,
            roll: 0.0,
            pitch: 0.0,
            yaw: 0.0,
            roll_rate: 0.0,
            pitch_rate: 0.0,
            yaw_rate: 0.0,
        })
    };
    let count_attitude = |emu: &mut AutopilotEmulator, from: f64| {
        for k in 0..100 {
            let t = from + k as f64 * 0.01;
            emu.telemetry(t, &[att(t)], false);
        }
        replies(emu).iter().filter(|m| matches!(m, mav::MavMessage::ATTITUDE(_))).count()
    };
    assert_eq!(count_attitude(&mut emu, 1.0), 10);
    send(
        &mut emu,
        mav::MavMessage::COMMAND_LONG(mav::COMMAND_LONG_DATA {
            command: mav::MavCmd::MAV_CMD_SET_MESSAGE_INTERVAL,
            param1: 30.0,
            param2: 40_000.0,
            ..Default::default()
        }),
        2.0,
    );
    assert!(
        replies(&mut emu)
            .iter()
            .any(|m| matches!(m, mav::MavMessage::COMMAND_ACK(a) if a.result == mav::MavResult::MAV_RESULT_ACCEPTED))
    );
    assert_eq!(count_attitude(&mut emu, 3.0), 25);

    // The origin once per boot, echoed as GPS_GLOBAL_ORIGIN; a second is refused.
    let origin = |lat| {
        mav::MavMessage::SET_GPS_GLOBAL_ORIGIN(mav::SET_GPS_GLOBAL_ORIGIN_DATA {
            latitude: lat,
            longitude: -740_255_000,
            ..Default::default()
        })
    };
    send(&mut emu, vpe(1_000, 1.0, 0), 4.0);
    assert_eq!(emu.checks.before_origin, 1);
    send(&mut emu, origin(407_460_000), 4.1);
    assert!(
        replies(&mut emu)
            .iter()
            .any(|m| matches!(m, mav::MavMessage::GPS_GLOBAL_ORIGIN(o) if o.latitude == 407_460_000))
    );
    send(&mut emu, origin(407_470_000), 4.2);
    assert_eq!((emu.checks.origin_sets, emu.checks.origin_refused), (1, 1));

    // TIMESYNC answered on the autopilot's clock (boot time, ns), ts1 echoed.
    send(&mut emu, mav::MavMessage::TIMESYNC(mav::TIMESYNC_DATA { tc1: 0, ts1: 77, ..Default::default() }), 5.0);
    assert!(
        replies(&mut emu)
            .iter()
            .any(|m| matches!(m, mav::MavMessage::TIMESYNC(t) if t.ts1 == 77 && t.tc1 == 185_000_000_000))
    );

    // What EKF3 refuses: NaN, time going back, ODOMETRY in other frames, a foreign sender.
    send(&mut emu, vpe(2_000, 1.0, 0), 6.0);
    send(&mut emu, vpe(3_000, f32::NAN, 0), 6.1);
    send(&mut emu, vpe(1_500, 1.0, 0), 6.2);
    send(
        &mut emu,
        mav::MavMessage::ODOMETRY(mav::ODOMETRY_DATA {
            time_usec: 4_000,
            frame_id: mav::MavFrame::MAV_FRAME_LOCAL_NED,
            child_frame_id: mav::MavFrame::MAV_FRAME_BODY_FRD,
            q: [1.0, 0.0, 0.0, 0.0],
            ..Default::default()
        }),
        6.3,
    );
    let stranger = MavlinkEncoder::new().encode_message((42, 197), &vpe(5_000, 1.0, 0));
    emu.receive(&stranger, 6.4, 6.4, &truth);
    send(&mut emu, vpe(6_000, 4.0, 1), 6.5);
    let c = &emu.checks;
    assert_eq!(
        (c.rejected_non_finite, c.rejected_time_not_increasing, c.rejected_frames, c.rejected_sender, c.resets),
        (1, 1, 1, 1, 1)
    );
    assert_eq!(emu.received.len(), 3);
    assert!(emu.checks.companion_identity.is_none(), "no heartbeat was sent");

    // EKF_STATUS_REPORT at 1 Hz: an absolute horizontal position while estimates are fresh.
    replies(&mut emu);
    let horizontal = |emu: &mut AutopilotEmulator, t: f64| {
        emu.telemetry(t, &[], false);
        let reports: Vec<_> = replies(emu)
            .into_iter()
            .filter_map(|m| match m {
                mav::MavMessage::EKF_STATUS_REPORT(r) => Some(r.flags),
                _ => None,
            })
            .collect();
        assert_eq!(reports.len(), 1, "one report at {t} s");
        reports[0].contains(mav::EkfStatusFlags::EKF_POS_HORIZ_ABS)
    };
    assert!(horizontal(&mut emu, 7.0), "0.5 s after the last estimate");
    assert!(!horizontal(&mut emu, 9.0), "2.5 s after it");
}
