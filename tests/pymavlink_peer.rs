//! What the companion sends, decoded by pymavlink: the heartbeat, VISION_POSITION_ESTIMATE with
//! its extension fields (covariance, reset_counter) actually on the wire, and STATUSTEXT.
//! Skipped, and says so, when python3 cannot import pymavlink.

mod common;

use mavlink::dialects::ardupilotmega::MavSeverity;
use oislam::autopilot::MavlinkEncoder;
use oislam::autopilot::output::{COMPANION_COMPID, PositionEstimate, companion_heartbeat, status_text};
use oislam::geometry::Mat3;
use std::process::Command;

#[test]
fn pymavlink_decodes_heartbeat_position_estimate_and_statustext() {
    if !Command::new("python3").args(["-c", "import pymavlink"]).status().is_ok_and(|s| s.success()) {
        eprintln!("SKIPPED: python3 cannot import pymavlink");
        return;
    }
    let me = (1, COMPANION_COMPID);
    let mut enc = MavlinkEncoder::new();
    let estimate = PositionEstimate {
        time_usec: 123_456_789,
        north: 12.5,
        east: -3.25,
        depth: 2.0,
        roll: 0.01,
        pitch: -0.02,
        yaw: 1.2,
        planar_covariance: Mat3::new(0.04, 0.01, 0.002, 0.01, 0.09, 0.003, 0.002, 0.003, 0.0004),
        depth_variance: 0.0001,
        attitude_variance: 0.0003,
        reset_counter: 7,
    };
    let mut bytes = enc.encode_message(me, &companion_heartbeat());
    bytes.extend(enc.encode_message(me, &estimate.message()));
    bytes.extend(enc.encode_message(me, &status_text(MavSeverity::MAV_SEVERITY_WARNING, "oislam: sonar lost")));
    let path = common::scratch_dir("pymavlink-out").join("out.bin");
    std::fs::write(&path, &bytes).unwrap();
    let script = concat!(env!("CARGO_MANIFEST_DIR"), "/tests/peers/decode_mavlink.py");
    let out = Command::new("python3").arg(script).arg(&path).output().unwrap();
    std::fs::remove_file(&path).ok();
    assert!(out.status.success(), "{}", String::from_utf8_lossy(&out.stderr));
    let msgs: Vec<serde_json::Value> =
        String::from_utf8(out.stdout).unwrap().lines().map(|l| serde_json::from_str(l).unwrap()).collect();
    assert_eq!(msgs.len(), 3, "{msgs:?}");
    let hb = &msgs[0];
    assert_eq!((hb["mavpackettype"].as_str(), hb["type"].as_u64()), (Some("HEARTBEAT"), Some(18)), "{hb}");
    assert_eq!((hb["_sysid"].as_u64(), hb["_compid"].as_u64()), (Some(1), Some(197)));
    let vpe = &msgs[1];
    assert_eq!(vpe["mavpackettype"], "VISION_POSITION_ESTIMATE");
    assert_eq!(vpe["usec"].as_u64(), Some(123_456_789));
    assert!((vpe["x"].as_f64().unwrap() - 12.5).abs() < 1e-6 && (vpe["y"].as_f64().unwrap() + 3.25).abs() < 1e-6);
    assert!((vpe["yaw"].as_f64().unwrap() - 1.2).abs() < 1e-6);
    assert_eq!(vpe["reset_counter"].as_u64(), Some(7), "the extension field must be on the wire");
    let cov: Vec<f64> = vpe["covariance"].as_array().unwrap().iter().map(|v| v.as_f64().unwrap()).collect();
    // Row-major upper triangle of (x, y, z, roll, pitch, yaw).
    let expect = [
        0.04, 0.01, 0.0, 0.0, 0.0, 0.002, 0.09, 0.0, 0.0, 0.0, 0.003, 0.0001, 0.0, 0.0, 0.0, 0.0003, 0.0, 0.0, 0.0003,
        0.0, 0.0004,
    ];
    assert_eq!(cov.len(), 21);
    for (k, (a, b)) in cov.iter().zip(expect).enumerate() {
        assert!((a - b).abs() < 1e-7, "covariance[{k}] = {a}, expected {b}");
    }
    let st = &msgs[2];
    assert_eq!((st["mavpackettype"].as_str(), st["severity"].as_u64()), (Some("STATUSTEXT"), Some(4)));
    assert!(st["text"].as_str().unwrap().starts_with("oislam: sonar lost"), "{st}");
}
