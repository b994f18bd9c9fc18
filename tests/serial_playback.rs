//! Serial log replay, end to end: a simulated mission's recording played by the real
//! `oislam-hil playback` through a pseudo-terminal at 4x (its sonar bytes on an emulated Oculus
//! at the same time) into the unchanged `oislam run` on `serial:`; the trajectory it writes
//! agrees with `oislam replay` of the same recording (timing differs, the data do not), and
//! what it sent back decodes with pymavlink.

mod common;

use common::{Reaper, channel_trajectory, hil_binary, wait_for_file};
use oislam::record::RecordWriter;
use oislam::sim::{MissionConfig, builtin_world, run_mission};
use std::net::UdpSocket;
use std::path::Path;
use std::process::{Command, Stdio};
use std::time::{Duration, Instant};

fn write_mission(path: &Path) {
    let world = builtin_world("val-marina").unwrap();
    let trajectory = channel_trajectory();
    let file = std::io::BufWriter::new(std::fs::File::create(path).unwrap());
    let mut w = RecordWriter::new(file, "serial-playback-test", 0, Default::default()).unwrap();
    run_mission(
        &world,
        &trajectory,
        &MissionConfig { sonar_beams: 256, ..MissionConfig::default() },
        |a| w.write(a.stream, a.t_ns, &a.bytes).unwrap(),
        |_| {},
    );
    w.flush().unwrap();
}

/// (time, north, east) of each keyframe.
fn keyframes(path: &Path) -> Vec<[f64; 3]> {
    std::fs::read_to_string(path)
        .unwrap()
        .lines()
        .filter(|l| !l.starts_with('#') && !l.trim().is_empty())
        .map(|l| {
            let v: Vec<f64> = l.split_whitespace().take(3).map(|x| x.parse().unwrap()).collect();
            [v[0], v[1], v[2]]
        })
        .collect()
}

#[test]
fn a_recording_played_through_a_pty_at_4x_gives_what_its_replay_gives() {
    let Some(hil) = hil_binary() else { return };
    if !Path::new("/dev/ptmx").exists() {
        eprintln!("SKIPPED: this machine has no pseudo-terminals (/dev/ptmx)");
        return;
    }
    let dir = std::env::temp_dir().join(format!("oislam-serial-playback-{}", std::process::id()));
    std::fs::create_dir_all(&dir).unwrap();
    write_mission(&dir.join("mission.oisrec"));
    let status_port = UdpSocket::bind("127.0.0.1:0").unwrap().local_addr().unwrap().port();
    let player = Command::new(&hil)
        .current_dir(&dir)
        .args(["playback", "mission.oisrec", "--pty", "--speed", "4", "--sonar-tcp", "127.0.0.1:0"])
        .args(["--sonar-status-to", &format!("127.0.0.1:{status_port}")])
        .args(["--companion-config", "companion.toml", "--sent", "sent.tlog", "--report", "playback.json"])
        .stdout(Stdio::piped())
        .stderr(Stdio::piped())
        .spawn()
        .unwrap();
    let mut player = Reaper(player);
    wait_for_file(&dir.join("companion.toml"), "oislam-hil playback");
    let config = std::fs::read_to_string(dir.join("companion.toml")).unwrap();
    assert!(config.contains("connection = \"serial:/dev/pts/"), "{config}");
    let companion = Command::new(env!("CARGO_BIN_EXE_oislam"))
        .current_dir(&dir)
        .args(["run", "--config", "companion.toml", "--out", "run-out"])
        .stderr(Stdio::null())
        .spawn()
        .unwrap();
    let mut companion = Reaper(companion);
    let deadline = Instant::now() + Duration::from_secs(90);
    let status = loop {
        if let Some(s) = player.0.try_wait().unwrap() {
            break s;
        }
        assert!(Instant::now() < deadline, "the playback did not end");
        std::thread::sleep(Duration::from_millis(200));
    };
    let mut said = String::new();
    std::io::Read::read_to_string(player.0.stdout.as_mut().unwrap(), &mut said).unwrap();
    assert!(status.success(), "{said}");
    eprintln!("{said}");
    // SIGINT: the companion stops and writes its last state.
    let pid = companion.0.id().to_string();
    assert!(Command::new("kill").args(["-INT", &pid]).status().unwrap().success());
    let deadline = Instant::now() + Duration::from_secs(20);
    while companion.0.try_wait().unwrap().is_none() {
        assert!(Instant::now() < deadline, "oislam run did not stop on SIGINT");
        std::thread::sleep(Duration::from_millis(100));
    }
    let report: serde_json::Value =
        serde_json::from_str(&std::fs::read_to_string(dir.join("playback.json")).unwrap()).unwrap();
    assert_eq!(report["dropped_records"], 0, "{report}");
    assert!(report["sonar_records"].as_u64().unwrap() > 300, "{report}");
    assert!(report["wall_s"].as_f64().unwrap() < report["recorded_s"].as_f64().unwrap() / 3.0, "{report}");

    let out = Command::new(env!("CARGO_BIN_EXE_oislam"))
        .current_dir(&dir)
        .args(["replay", "mission.oisrec", "--config", "companion.toml", "--out", "replay-out"])
        .output()
        .unwrap();
    assert!(out.status.success(), "{}", String::from_utf8_lossy(&out.stderr));
    let (live, replay) =
        (keyframes(&dir.join("run-out/keyframes.tum")), keyframes(&dir.join("replay-out/keyframes.tum")));
    assert!(replay.len() >= 20, "{} keyframes in the replay", replay.len());
    assert_eq!(live.len(), replay.len(), "keyframes live and in the replay");
    // The same keyframes at the same pings: their times differ by one offset (the clocks' start).
    let offset = replay[0][0] - live[0][0];
    let mut worst = (0.0f64, 0.0f64);
    for (l, r) in live.iter().zip(&replay) {
        worst.0 = worst.0.max(((r[0] - l[0]) - offset).abs());
        worst.1 = worst.1.max((r[1] - l[1]).hypot(r[2] - l[2]));
    }
    eprintln!("{} keyframes; largest time difference {:.4} s, position {:.4} m", live.len(), worst.0, worst.1);
    assert!(worst.0 < 0.02, "keyframe times differ by up to {} s", worst.0);
    assert!(worst.1 <= 0.05, "keyframes differ by up to {} m", worst.1);

    // What the companion sent, as the autopilot would have received it, through pymavlink.
    if Command::new("python3").args(["-c", "import pymavlink"]).status().is_ok_and(|s| s.success()) {
        let script = concat!(env!("CARGO_MANIFEST_DIR"), "/tests/peers/read_tlog.py");
        let out = Command::new("python3").arg(script).arg(dir.join("sent.tlog")).output().unwrap();
        assert!(out.status.success(), "{}", String::from_utf8_lossy(&out.stderr));
        let v: serde_json::Value = serde_json::from_slice(&out.stdout).unwrap();
        let estimates = v["counts"]["VISION_POSITION_ESTIMATE"].as_u64().unwrap_or(0);
        assert_eq!(v["bad_data"], 0, "{v}");
        assert_eq!(Some(estimates), report["companion_messages"]["VISION_POSITION_ESTIMATE"].as_u64(), "{v} {report}");
        assert!(estimates as f64 >= 10.0 * report["wall_s"].as_f64().unwrap() * 0.8, "{estimates} estimates: {v}");
        assert!(v["counts"]["HEARTBEAT"].as_u64().unwrap_or(0) >= 5, "{v}");
    } else {
        eprintln!("SKIPPED the pymavlink check: python3 cannot import pymavlink");
    }
    std::fs::remove_dir_all(&dir).ok();
}
