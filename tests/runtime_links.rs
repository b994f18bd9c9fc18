//! The runtime in process, on loopback, through the transports a vehicle uses: the autopilot on
//! `udpin` (a BlueOS router endpoint) and on `tcpin`, the sonar found by its status broadcast
//! and sent the configured fire, and a recorder that cannot write: the companion reports it and
//! keeps navigating.

mod common;

use mavlink::dialects::ardupilotmega as mav;
use oislam::autopilot::intake::MavlinkFramer;
use oislam::autopilot::{MavlinkEncoder, TelemetrySample};
use oislam::companion::config::CompanionConfig;
use oislam::companion::runtime;
use oislam::sim::mission::status_message;
use oislam::sonar::Framer;
use oislam::sonar::protocol::Message;
use std::io::{Read, Write};
use std::net::{TcpListener, TcpStream, UdpSocket};
use std::time::{Duration, Instant};
use tokio::sync::watch;

fn heartbeat_and_motion(enc: &mut MavlinkEncoder, t: f64) -> Vec<u8> {
    let mut b = enc.encode(&TelemetrySample::Heartbeat { time_boot_s: t });
    b.extend(enc.encode_message(
        (1, 1),
        &mav::MavMessage::ATTITUDE(mav::ATTITUDE_DATA { time_boot_ms: (t * 1e3) as u32, ..Default::default() }),
    ));
    b.extend(enc.encode_message(
        (255, 0),
        &mav::MavMessage::VISION_POSITION_DELTA(mav::VISION_POSITION_DELTA_DATA {
            time_delta_usec: 100_000,
            position_delta: [0.05, 0.0, 0.0],
            ..Default::default()
        }),
    ));
    b
}

/// Runs the companion with `config` until `done` says so; returns what came back.
fn with_companion<T>(config: CompanionConfig, peer: impl FnOnce() -> T) -> (T, runtime::RunSummary) {
    let (stop_tx, stop_rx) = watch::channel(false);
    let companion = std::thread::spawn(move || runtime::run(config, Some(stop_rx)).unwrap());
    let got = peer();
    stop_tx.send(true).unwrap();
    (got, companion.join().unwrap())
}

fn unwritable() -> String {
    // A directory under a regular file can never be created.
    let file = common::scratch_dir("not-a-dir").join("file");
    std::fs::write(&file, b"x").unwrap();
    file.join("recordings").display().to_string()
}

fn messages(framer: &mut MavlinkFramer, bytes: &[u8], into: &mut Vec<mav::MavMessage>) {
    framer.push(bytes);
    while let Some((h, m)) = framer.next_message() {
        assert_eq!((h.system_id, h.component_id), (1, 197));
        into.push(m);
    }
}

#[test]
fn udpin_autopilot_and_an_unwritable_recorder() {
    let port = UdpSocket::bind("127.0.0.1:0").unwrap().local_addr().unwrap().port();
    let mut config = CompanionConfig::default();
    config.autopilot.connection = format!("udpin:127.0.0.1:{port}");
    config.sonar.address = "127.0.0.1".into();
    config.sonar.data_port = TcpListener::bind("127.0.0.1:0").unwrap().local_addr().unwrap().port();
    config.sonar.status_port = UdpSocket::bind("127.0.0.1:0").unwrap().local_addr().unwrap().port();
    config.recorder.directory = unwritable();
    let (got, summary) = with_companion(config, || {
        let router = UdpSocket::bind("127.0.0.1:0").unwrap();
        router.set_read_timeout(Some(Duration::from_millis(20))).unwrap();
        let (mut enc, mut framer, mut got) = (MavlinkEncoder::new(), MavlinkFramer::new(), Vec::new());
        let start = Instant::now();
        let mut buf = [0u8; 4096];
        while start.elapsed() < Duration::from_secs(4) {
            router
                .send_to(&heartbeat_and_motion(&mut enc, start.elapsed().as_secs_f64()), ("127.0.0.1", port))
                .unwrap();
            let until = Instant::now() + Duration::from_millis(100);
            while Instant::now() < until {
                if let Ok((n, _)) = router.recv_from(&mut buf) {
                    messages(&mut framer, &buf[..n], &mut got);
                }
            }
        }
        got
    });
    let count = |f: fn(&mav::MavMessage) -> bool| got.iter().filter(|m| f(m)).count();
    assert!(count(|m| matches!(m, mav::MavMessage::HEARTBEAT(_))) >= 3);
    assert!(count(|m| matches!(m, mav::MavMessage::COMMAND_LONG(_))) >= 3, "interval requests over udpin");
    // No map: estimates go out without an origin, and keep going without a recorder.
    assert!(count(|m| matches!(m, mav::MavMessage::VISION_POSITION_ESTIMATE(_))) >= 25);
    let texts: Vec<String> = got
        .iter()
        .filter_map(|m| match m {
            mav::MavMessage::STATUSTEXT(t) => Some(t.text.to_str().unwrap().to_string()),
            _ => None,
        })
        .collect();
    assert!(texts.iter().any(|t| t.starts_with("oislam: not recording")), "{texts:?}");
    assert!(summary.recording.is_none() && summary.recording_failure.is_some());
}

#[test]
fn tcpin_autopilot_and_a_sonar_found_by_its_broadcast() {
    let port = TcpListener::bind("127.0.0.1:0").unwrap().local_addr().unwrap().port();
    let sonar = TcpListener::bind("127.0.0.1:0").unwrap();
    let status_port = UdpSocket::bind("127.0.0.1:0").unwrap().local_addr().unwrap().port();
    let mut config = CompanionConfig::default();
    config.autopilot.connection = format!("tcpin:127.0.0.1:{port}");
    config.sonar.address = "auto".into();
    config.sonar.data_port = sonar.local_addr().unwrap().port();
    config.sonar.status_port = status_port;
    config.sonar.range_m = 25.0;
    let dir = common::scratch_dir("links");
    config.recorder.directory = dir.display().to_string();
    let ((fires, got), summary) = with_companion(config, || {
        // The sonar announces itself and its address.
        let status = UdpSocket::bind("127.0.0.1:0").unwrap();
        let mut announce = status_message(0);
        announce.ip_addr = [127, 0, 0, 1];
        let deadline = Instant::now() + Duration::from_secs(10);
        sonar.set_nonblocking(true).unwrap();
        let mut client = loop {
            status.send_to(&announce.encode(), ("127.0.0.1", status_port)).unwrap();
            if let Ok((s, _)) = sonar.accept() {
                break s;
            }
            assert!(Instant::now() < deadline, "the companion never connected to the sonar");
            std::thread::sleep(Duration::from_millis(100));
        };
        client.set_read_timeout(Some(Duration::from_millis(100))).unwrap();
        let mut ap = loop {
            if let Ok(s) = TcpStream::connect(("127.0.0.1", port)) {
                break s;
            }
            assert!(Instant::now() < deadline, "the companion never listened on tcpin");
            std::thread::sleep(Duration::from_millis(50));
        };
        ap.set_read_timeout(Some(Duration::from_millis(20))).unwrap();
        let (mut enc, mut framer, mut got, mut sonar_framer, mut fires) =
            (MavlinkEncoder::new(), MavlinkFramer::new(), Vec::new(), Framer::new(), Vec::new());
        let start = Instant::now();
        let mut buf = vec![0u8; 1 << 16];
        while start.elapsed() < Duration::from_secs(3) {
            ap.write_all(&heartbeat_and_motion(&mut enc, start.elapsed().as_secs_f64())).unwrap();
            if let Ok(n) = ap.read(&mut buf) {
                messages(&mut framer, &buf[..n], &mut got);
            }
            if let Ok(n) = client.read(&mut buf) {
                sonar_framer.push(&buf[..n]);
                while let Ok(Some(f)) = sonar_framer.next_frame() {
                    if let Ok(Message::SimpleFire(fire)) = Message::decode(&f) {
                        fires.push(fire);
                    }
                }
            }
            std::thread::sleep(Duration::from_millis(80));
        }
        (fires, got)
    });
    // The configured fire, re-sent at least once a second as the keep-alive.
    assert!(fires.len() >= 3, "{} fires in 3 s", fires.len());
    assert!(fires.iter().all(|f| f.config.range == 25.0 && f.config.beams() == 512 && f.config.master_mode == 1));
    assert!(got.iter().any(|m| matches!(m, mav::MavMessage::VISION_POSITION_ESTIMATE(_))));
    let recording = summary.recording.expect("recording");
    let streams: Vec<_> = oislam::record::RecordReader::open(&recording).unwrap().map(|r| r.unwrap().stream).collect();
    assert!(streams.len() > 10, "{} records", streams.len());
    for s in [oislam::record::Stream::Mavlink, oislam::record::Stream::OculusStatus] {
        assert!(streams.contains(&s), "nothing of {s:?} recorded");
    }
    std::fs::remove_dir_all(&dir).ok();
}

#[test]
fn a_companion_killed_with_sigkill_leaves_a_recording_that_replays() {
    let port = UdpSocket::bind("127.0.0.1:0").unwrap().local_addr().unwrap().port();
    let dir = common::scratch_dir("kill9");
    let config = format!(
        "[autopilot]\nconnection = \"udpin:127.0.0.1:{port}\"\n[sonar]\naddress = \"127.0.0.1\"\ndata_port = {}\nstatus_port = {}\n[recorder]\ndirectory = \"{}\"\n",
        TcpListener::bind("127.0.0.1:0").unwrap().local_addr().unwrap().port(),
        UdpSocket::bind("127.0.0.1:0").unwrap().local_addr().unwrap().port(),
        dir.join("rec").display()
    );
    std::fs::write(dir.join("c.toml"), config).unwrap();
    let mut child = std::process::Command::new(env!("CARGO_BIN_EXE_oislam"))
        .args(["run", "--config"])
        .arg(dir.join("c.toml"))
        .arg("--out")
        .arg(dir.join("out"))
        .stderr(std::process::Stdio::null())
        .spawn()
        .unwrap();
    let router = UdpSocket::bind("127.0.0.1:0").unwrap();
    let mut enc = MavlinkEncoder::new();
    let start = Instant::now();
    let mut sent = 0;
    while start.elapsed() < Duration::from_secs(3) {
        router.send_to(&heartbeat_and_motion(&mut enc, start.elapsed().as_secs_f64()), ("127.0.0.1", port)).unwrap();
        sent += 1;
        std::thread::sleep(Duration::from_millis(20));
    }
    child.kill().unwrap(); // SIGKILL: nothing is closed or flushed on the way out
    child.wait().unwrap();
    let recording = std::fs::read_dir(dir.join("rec")).unwrap().next().expect("a recording").unwrap().path();
    let replay = oislam::companion::replay::replay_file(
        &recording,
        None,
        200_000_000,
        oislam::companion::replay::Aided::load(CompanionConfig::default()).unwrap(),
        Box::new(oislam::clock::NoClock),
        |_| {},
    )
    .unwrap();
    // Flushed at least once a second: at most the last second (50 of 150 datagrams) is lost.
    let frames = replay.run.mavlink_frames;
    assert!(frames >= 3 * (sent - 50), "{frames} frames replayed of {} sent", 3 * sent);
    assert!(!replay.estimates.is_empty());
    std::fs::remove_dir_all(&dir).ok();
}

#[test]
fn udpout_reaches_an_autopilot_that_answers_whoever_writes() {
    // The companion sends first (udpout); the autopilot side answers the address it heard from.
    let autopilot = UdpSocket::bind("127.0.0.1:0").unwrap();
    autopilot.set_read_timeout(Some(Duration::from_millis(20))).unwrap();
    let mut config = CompanionConfig::default();
    config.autopilot.connection = format!("udpout:{}", autopilot.local_addr().unwrap());
    config.sonar.address = "127.0.0.1".into();
    config.sonar.data_port = TcpListener::bind("127.0.0.1:0").unwrap().local_addr().unwrap().port();
    config.sonar.status_port = UdpSocket::bind("127.0.0.1:0").unwrap().local_addr().unwrap().port();
    config.recorder.directory = unwritable();
    let (got, _) = with_companion(config, || {
        let (mut enc, mut framer, mut got) = (MavlinkEncoder::new(), MavlinkFramer::new(), Vec::new());
        let mut buf = [0u8; 4096];
        let mut companion = None;
        let start = Instant::now();
        while start.elapsed() < Duration::from_secs(3) {
            if let Ok((n, from)) = autopilot.recv_from(&mut buf) {
                companion = Some(from);
                messages(&mut framer, &buf[..n], &mut got);
            }
            if let Some(to) = companion {
                autopilot.send_to(&heartbeat_and_motion(&mut enc, start.elapsed().as_secs_f64()), to).unwrap();
            }
        }
        got
    });
    assert!(got.iter().filter(|m| matches!(m, mav::MavMessage::HEARTBEAT(_))).count() >= 2);
    assert!(got.iter().any(|m| matches!(m, mav::MavMessage::COMMAND_LONG(_))), "the companion heard the autopilot");
    assert!(got.iter().any(|m| matches!(m, mav::MavMessage::VISION_POSITION_ESTIMATE(_))));
}
