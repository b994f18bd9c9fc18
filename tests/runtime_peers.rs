//! The real `oislam run` against a real peer: a pymavlink script plays ArduSub on TCP and
//! decodes everything the companion sends (heartbeat identity, interval requests, the origin,
//! TIMESYNC, VISION_POSITION_ESTIMATE with its covariance and reset_counter, STATUSTEXT). Then
//! SIGTERM: the companion must stop cleanly, write its last state, and leave a recording that
//! replays. Skipped, and says so, when python3 cannot import pymavlink.

mod common;

use std::io::{BufRead, BufReader};
use std::net::{TcpListener, UdpSocket};
use std::process::{Command, Stdio};
use std::time::{Duration, Instant};

fn free_tcp_port() -> u16 {
    TcpListener::bind("127.0.0.1:0").unwrap().local_addr().unwrap().port()
}

fn free_udp_port() -> u16 {
    UdpSocket::bind("127.0.0.1:0").unwrap().local_addr().unwrap().port()
}

#[test]
fn oislam_run_talks_to_a_pymavlink_autopilot_on_tcp_and_stops_on_sigterm() {
    against_pymavlink("tcp");
}

#[test]
fn oislam_run_talks_to_a_pymavlink_autopilot_on_a_serial_port() {
    against_pymavlink("serial");
}

#[test]
fn oislam_run_signs_everything_it_sends_and_pymavlink_verifies_it() {
    against_pymavlink("signed");
}

fn against_pymavlink(transport: &str) {
    if !Command::new("python3").args(["-c", "import pymavlink"]).status().is_ok_and(|s| s.success()) {
        eprintln!("SKIPPED: python3 cannot import pymavlink");
        return;
    }
    let dir = common::scratch_dir(&format!("peers-{transport}"));
    let script = concat!(env!("CARGO_MANIFEST_DIR"), "/tests/peers/autopilot_peer.py");
    let signed = transport == "signed";
    let mut peer = Command::new("python3");
    peer.arg(script).arg("8");
    if signed {
        peer.args(["tcp", "harbour passphrase"]);
    } else {
        peer.arg(transport);
    }
    let mut peer = peer.stdout(Stdio::piped()).spawn().unwrap();
    let mut lines = BufReader::new(peer.stdout.take().unwrap()).lines();
    let place = lines.next().unwrap().unwrap().trim().to_string();
    // The peer's TCP port, or the pseudo-terminal standing in for the Pixhawk's serial port.
    let connection =
        if transport == "serial" { format!("serial:{place}:115200") } else { format!("tcpout:127.0.0.1:{place}") };
    let signing = if signed { "signing_passphrase = \"harbour passphrase\"\n" } else { "" };
    let config = format!(
        "[autopilot]\nconnection = \"{connection}\"\n{signing}\n\
         [sonar]\naddress = \"127.0.0.1\"\ndata_port = {}\nstatus_port = {}\n\n\
         [map]\ninitial_north_m = 10.0\ninitial_east_m = -5.0\ninitial_heading_deg = 0.0\n\n\
         [map.georef]\nlatitude_deg = 40.746\nlongitude_deg = -74.0255\n\n\
         [recorder]\ndirectory = \"{}\"\n",
        free_tcp_port(),
        free_udp_port(),
        dir.join("rec").display()
    );
    std::fs::write(dir.join("companion.toml"), config).unwrap();
    let out = dir.join("out");
    let mut companion = Command::new(env!("CARGO_BIN_EXE_oislam"))
        .args(["run", "--config"])
        .arg(dir.join("companion.toml"))
        .arg("--out")
        .arg(&out)
        .stderr(Stdio::piped())
        .spawn()
        .unwrap();
    let summary = lines.next().expect("the peer's summary").unwrap();
    assert!(peer.wait().unwrap().success());
    let status = Command::new("kill").args(["-TERM", &companion.id().to_string()]).status().unwrap();
    assert!(status.success());
    let deadline = Instant::now() + Duration::from_secs(15);
    let exit = loop {
        if let Some(s) = companion.try_wait().unwrap() {
            break s;
        }
        assert!(Instant::now() < deadline, "oislam run did not stop within 15 s of SIGTERM");
        std::thread::sleep(Duration::from_millis(50));
    };
    let mut log = String::new();
    std::io::Read::read_to_string(&mut companion.stderr.take().unwrap(), &mut log).unwrap();
    assert!(exit.success(), "oislam run failed after SIGTERM:\n{log}");

    let s: serde_json::Value = serde_json::from_str(&summary).unwrap();
    assert_eq!(s["bad"], 0, "pymavlink found bad frames (or, signed, a bad or missing signature)");
    assert_eq!(s["bad_signatures"], 0);
    if signed {
        assert!(s["good_signatures"].as_u64().unwrap() > 50, "{}", s["good_signatures"]);
    }
    let hb = s["heartbeats"].as_array().unwrap();
    assert!(hb.len() >= 5, "{} heartbeats in 8 s", hb.len());
    // System 1 (the vehicle's), component 197, MAV_TYPE_ONBOARD_CONTROLLER (18), MAV_AUTOPILOT_INVALID (8).
    assert!(hb.iter().all(|h| h == &serde_json::json!([1, 197, 18, 8])), "{hb:?}");
    let intervals: Vec<i64> =
        s["interval_requests"].as_array().unwrap().iter().map(|r| r[0].as_i64().unwrap()).collect();
    for id in [30, 116, 137] {
        assert!(intervals.contains(&id), "no SET_MESSAGE_INTERVAL for {id}: {intervals:?}");
    }
    assert_eq!(s["origin_sets"], 1, "the origin is set once");
    assert!(s["timesync_requests"].as_u64().unwrap() >= 1);
    let texts: Vec<String> =
        s["statustexts"].as_array().unwrap().iter().map(|t| t.as_str().unwrap().to_string()).collect();
    assert!(texts.iter().any(|t| t.starts_with("oislam: EKF origin 40.7460000 -74.0255000")), "{texts:?}");
    let est = s["estimates"].as_array().unwrap();
    assert!(est.len() >= 40, "{} estimates in the peer's window", est.len());
    let t0 = est[0]["usec"].as_f64().unwrap();
    let t1 = est[est.len() - 1]["usec"].as_f64().unwrap();
    let rate = (est.len() - 1) as f64 / ((t1 - t0) * 1e-6);
    assert!(rate >= 9.5, "estimates at {rate:.1} Hz");
    let mut last_usec = 0.0;
    for e in est {
        assert_eq!(e["sender"], serde_json::json!([1, 197]));
        assert_eq!(e["reset_counter"], 0);
        let usec = e["usec"].as_f64().unwrap();
        assert!(usec > last_usec, "time stamps must increase");
        last_usec = usec;
        let c: Vec<f64> = e["covariance"].as_array().unwrap().iter().map(|v| v.as_f64().unwrap()).collect();
        assert_eq!(c.len(), 21);
        assert!(c.iter().all(|v| v.is_finite()) && c[0] > 0.0 && c[6] > 0.0 && c[20] > 0.0, "{c:?}");
        // Depth from SCALED_PRESSURE2 (2 m), and the dive starting at the configured place.
        assert!((e["z"].as_f64().unwrap() - 2.0).abs() < 0.05, "{e}");
        assert!((e["x"].as_f64().unwrap() - 10.0).abs() < 6.0 && (e["y"].as_f64().unwrap() + 5.0).abs() < 6.0, "{e}");
    }
    // Dead reckoning at 0.5 m/s on heading 0.3 rad: north and east both grow.
    let (first, last) = (&est[0], &est[est.len() - 1]);
    assert!(last["x"].as_f64().unwrap() > first["x"].as_f64().unwrap() + 1.0, "{first} -> {last}");

    for f in ["keyframes.tum", "dead_reckoning.tum", "estimates.csv", "report.json"] {
        assert!(out.join(f).exists(), "{f} missing after SIGTERM");
    }
    let recording = std::fs::read_dir(dir.join("rec")).unwrap().next().expect("a recording").unwrap().path();
    let replay = Command::new(env!("CARGO_BIN_EXE_oislam"))
        .arg("replay")
        .arg(&recording)
        .arg("--out")
        .arg(dir.join("replay"))
        .output()
        .unwrap();
    assert!(replay.status.success(), "{}", String::from_utf8_lossy(&replay.stderr));
    let rep: serde_json::Value =
        serde_json::from_str(&std::fs::read_to_string(dir.join("replay/report.json")).unwrap()).unwrap();
    assert!(rep["mavlink_frames"].as_u64().unwrap() > 200, "{rep}");
    std::fs::remove_dir_all(&dir).ok();
}
