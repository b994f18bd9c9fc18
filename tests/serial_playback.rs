//! Serial log replay, end to end: a simulated mission's recording played by the real
//! `oislam-hil playback` through a pseudo-terminal at 4x (its sonar bytes on an emulated Oculus
//! at the same time) into the unchanged `oislam run` on `serial:`; the trajectory it writes
//! agrees with `oislam replay` of the same recording (timing differs, the data do not), and
//! what it sent back decodes with pymavlink.

mod common;

use common::{Reaper, channel_trajectory, hil_binary, spawn_companion, wait_for_file};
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

/// The factors of a g2o file by keyframe pair: (dx, dy, dyaw) of each, in the file's order
/// (odometry first, then the scan match when one was taken).
fn edges(path: &Path) -> std::collections::HashMap<(usize, usize), Vec<[f64; 3]>> {
    let mut out: std::collections::HashMap<(usize, usize), Vec<[f64; 3]>> = Default::default();
    for l in std::fs::read_to_string(path).unwrap().lines().filter(|l| l.starts_with("EDGE_SE2")) {
        let v: Vec<&str> = l.split_whitespace().collect();
        let n = |i: usize| v[i].parse::<f64>().unwrap();
        out.entry((v[1].parse().unwrap(), v[2].parse().unwrap())).or_default().push([n(3), n(4), n(5)]);
    }
    out
}

#[test]
fn a_recording_played_through_a_pty_at_4x_gives_what_its_replay_gives() {
    let Some(hil) = hil_binary() else { return };
    if !Path::new("/dev/ptmx").exists() {
        eprintln!("SKIPPED: this machine has no pseudo-terminals (/dev/ptmx)");
        return;
    }
    let dir = common::scratch_dir("serial-playback");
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
    let mut companion = spawn_companion(&dir);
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
    let mut offsets: Vec<f64> = live.iter().zip(&replay).map(|(l, r)| r[0] - l[0]).collect();
    offsets.sort_by(f64::total_cmp);
    let offset = offsets[offsets.len() / 2];
    let late = live.iter().zip(&replay).map(|(l, r)| ((r[0] - l[0]) - offset).abs()).fold(0.0, f64::max);
    assert!(late < 0.02, "keyframe times differ by up to {late} s");
    // The same data: every odometry factor (dead reckoning between keyframes) agrees. Not to
    // the bit: at 4x the links' latency counts four times on the autopilot's clock, and moves the
    // pings against the AHRS by a few milliseconds (a thousandth of a radian in a turn).
    let (live_graph, replay_graph) = (edges(&dir.join("run-out/graph.g2o")), edges(&dir.join("replay-out/graph.g2o")));
    let (mut most_d, mut most_yaw) = (0.0f64, 0.0f64);
    for k in 1..replay.len() {
        let (a, b) = (live_graph[&(k - 1, k)][0], replay_graph[&(k - 1, k)][0]);
        let d = (a[0] - b[0]).hypot(a[1] - b[1]);
        (most_d, most_yaw) = (most_d.max(d), most_yaw.max((a[2] - b[2]).abs()));
        assert!(d < 0.005 && (a[2] - b[2]).abs() < 2e-3, "odometry {} -> {k} differs: {a:?} against {b:?}", k - 1);
    }
    eprintln!("odometry factors within {most_d:.5} m and {most_yaw:.6} rad");
    // The same trajectory while the SLAM takes the same decisions. A scan match at its gate's
    // edge can go either way on such a difference; past it the two part by its correction, at
    // most the gate, and may decide others differently.
    let gate = oislam::slam::driver::SlamConfig::default().ssm;
    let decided = |k: usize| live_graph[&(k - 1, k)].len() != replay_graph[&(k - 1, k)].len();
    let differs = (1..replay.len()).find(|&k| decided(k));
    if let Some(k) = differs {
        let matched = if live_graph[&(k - 1, k)].len() > 1 { &live_graph } else { &replay_graph };
        let (odometry, scan) = (matched[&(k - 1, k)][0], matched[&(k - 1, k)][1]);
        let correction = (scan[0] - odometry[0]).hypot(scan[1] - odometry[1]);
        let turn = (scan[2] - odometry[2]).abs().to_degrees();
        let others = (k + 1..replay.len()).filter(|&j| decided(j)).count();
        eprintln!(
            "the scan match {} -> {k} was taken in one run only: correction {correction:.3} m, {turn:.2} deg; {others} later ones too",
            k - 1
        );
        assert!(
            correction > 0.85 * gate.max_translation_m || turn > 0.85 * gate.max_rotation_deg,
            "a scan match well inside its gates was decided differently"
        );
    }
    // The written keyframes are the final estimate, smoothed over every factor: one decision
    // taken differently moves them all, by at most its correction.
    let apart = live.iter().zip(&replay).map(|(l, r)| (r[1] - l[1]).hypot(r[2] - l[2])).fold(0.0, f64::max);
    let bound = if differs.is_some() { gate.max_translation_m + 0.05 } else { 0.05 };
    eprintln!("{} keyframes; times within {late:.4} s, places within {apart:.4} m", live.len());
    assert!(apart <= bound, "keyframes differ by up to {apart} m");

    // What the companion received, in the order it took it, is its recording: replayed, it
    // gives the live run's keyframes and graph to the bit, whatever the links' timing was.
    let own = std::fs::read_dir(dir.join("recordings"))
        .unwrap()
        .flatten()
        .map(|e| e.path())
        .find(|p| p.extension().is_some_and(|e| e == "oisrec"));
    let own = own.expect("oislam run kept no recording");
    let out = Command::new(env!("CARGO_BIN_EXE_oislam"))
        .current_dir(&dir)
        .args(["replay", own.to_str().unwrap(), "--config", "companion.toml", "--out", "own-out"])
        .output()
        .unwrap();
    assert!(out.status.success(), "{}", String::from_utf8_lossy(&out.stderr));
    for f in ["keyframes.tum", "graph.g2o"] {
        let (a, b) =
            (std::fs::read(dir.join("run-out").join(f)).unwrap(), std::fs::read(dir.join("own-out").join(f)).unwrap());
        assert!(a == b, "{f} of the live run differs from the replay of its own recording");
    }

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
