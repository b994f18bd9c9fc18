//! `oislam replay` goes through the runtime's core with time from the data: on a simulated
//! recording it must give what `oislam slam` gives, bit for bit; a tlog with a raw Oculus dump
//! as its sonar side replays too.

mod common;

use oislam::record::{RecordWriter, Stream};
use oislam::sim::mission::SIM_EPOCH_UNIX_NS;
use oislam::sim::{MissionConfig, builtin_world, run_mission};
use std::path::Path;
use std::process::Command;

fn oislam(args: &[&str]) -> String {
    let out = Command::new(env!("CARGO_BIN_EXE_oislam")).args(args).output().unwrap();
    let text = format!("{}{}", String::from_utf8_lossy(&out.stdout), String::from_utf8_lossy(&out.stderr));
    assert!(out.status.success(), "oislam {args:?}: {text}");
    text
}

fn mission() -> Vec<oislam::sim::mission::Arrival> {
    let world = builtin_world("val-marina").unwrap();
    let trajectory = common::channel_trajectory();
    let mut out = Vec::new();
    run_mission(
        &world,
        &trajectory,
        &MissionConfig { sonar_beams: 256, ..MissionConfig::default() },
        |a| out.push(a),
        |_| {},
    );
    out
}

fn recording_writer(path: &Path) -> RecordWriter<std::io::BufWriter<std::fs::File>> {
    RecordWriter::new(std::io::BufWriter::new(std::fs::File::create(path).unwrap()), "m", 0, Default::default())
        .unwrap()
}

fn same(a: &Path, b: &Path, files: &[&str]) {
    for f in files {
        let (x, y) = (std::fs::read(a.join(f)).unwrap(), std::fs::read(b.join(f)).unwrap());
        assert!(x == y, "{f} differs between {} and {}", a.display(), b.display());
    }
}

#[test]
fn replay_gives_what_slam_gives_and_reads_tlogs_with_sonar_dumps() {
    let dir = common::scratch_dir("replay");
    let arrivals = mission();
    let rec = dir.join("mission.oisrec");
    let mut w = recording_writer(&rec);
    let (mut tlog, mut dump) = (Vec::new(), Vec::new());
    for a in &arrivals {
        w.write(a.stream, a.t_ns, &a.bytes).unwrap();
        match a.stream {
            Stream::Mavlink => {
                tlog.extend((SIM_EPOCH_UNIX_NS / 1000 + a.t_ns / 1000).to_be_bytes());
                tlog.extend(&a.bytes);
            }
            Stream::OculusTcp => dump.extend(&a.bytes),
            _ => {}
        }
    }
    drop(w);
    let r = |p: &Path| p.to_str().unwrap().to_string();
    let (slam, replay) = (dir.join("slam"), dir.join("replay"));
    oislam(&["slam", &r(&rec), "--no-oi", "--out", &r(&slam)]);
    let text = oislam(&["replay", &r(&rec), "--out", &r(&replay)]);
    assert!(text.contains("x real time"), "{text}");
    same(&slam, &replay, &["keyframes.tum", "dead_reckoning.tum", "map.csv", "graph.g2o"]);
    let kf = std::fs::read_to_string(slam.join("keyframes.tum")).unwrap();
    assert!(kf.lines().filter(|l| !l.starts_with('#')).count() >= 10, "too few keyframes to compare:\n{kf}");
    let est = std::fs::read_to_string(replay.join("estimates.csv")).unwrap();
    assert!(est.lines().count() > 100, "{est}");

    // The same mission as another tool would have logged it: a tlog and a raw TCP dump at 5 Hz.
    std::fs::write(dir.join("m.tlog"), &tlog).unwrap();
    std::fs::write(dir.join("sonar.bin"), &dump).unwrap();
    let from_logs = dir.join("logs");
    oislam(&["replay", &r(&dir.join("m.tlog")), "--sonar-dump", &r(&dir.join("sonar.bin")), "--out", &r(&from_logs)]);
    let kf2 = std::fs::read_to_string(from_logs.join("keyframes.tum")).unwrap();
    let n = |s: &str| s.lines().filter(|l| !l.starts_with('#')).count();
    assert!(n(&kf2) * 10 >= n(&kf) * 8, "{} keyframes from the logs, {} from the recording", n(&kf2), n(&kf));
    // A file that is none of the three is refused with its name.
    std::fs::write(dir.join("junk.bin"), b"hello world, not a log").unwrap();
    let out = Command::new(env!("CARGO_BIN_EXE_oislam")).args(["replay", &r(&dir.join("junk.bin"))]).output().unwrap();
    let err = String::from_utf8_lossy(&out.stderr);
    assert!(!out.status.success() && err.contains("junk.bin") && err.contains("neither"), "{err}");
    std::fs::remove_dir_all(&dir).ok();
}

#[test]
fn replay_with_the_configured_map_gives_what_slam_with_the_map_gives() {
    let dir = common::scratch_dir("replay-map");
    let arrivals = mission();
    let rec = dir.join("mission.oisrec");
    let mut w = recording_writer(&rec);
    let mut start = None;
    for a in &arrivals {
        w.write(a.stream, a.t_ns, &a.bytes).unwrap();
        if a.stream == Stream::GroundTruth {
            start = start.or(oislam::record::GroundTruth::decode(&a.bytes));
        }
    }
    drop(w);
    let world = builtin_world("val-marina").unwrap();
    let camera = oislam::sim::overhead::CameraModel::default();
    let map = oislam::sim::export::write_overhead_map(&world, &camera, start.unwrap(), 3, &dir).unwrap();
    let map_text = toml::to_string(&map).unwrap();
    std::fs::write(dir.join("map.toml"), &map_text).unwrap();
    let config = toml::Table::from_iter([("map".to_string(), toml::Value::try_from(&map).unwrap())]);
    std::fs::write(dir.join("companion.toml"), toml::to_string(&config).unwrap()).unwrap();
    let r = |p: &Path| p.to_str().unwrap().to_string();
    let (slam, replay) = (dir.join("slam"), dir.join("replay"));
    let text = oislam(&["slam", &r(&rec), "--map", &r(&dir.join("map.toml")), "--out", &r(&slam)]);
    assert!(text.contains("overhead-image factors"), "{text}");
    oislam(&["replay", &r(&rec), "--config", &r(&dir.join("companion.toml")), "--out", &r(&replay)]);
    same(&slam, &replay, &["keyframes.tum", "map.csv", "graph.g2o", "overhead_factors.csv"]);
    let factors = std::fs::read_to_string(slam.join("overhead_factors.csv")).unwrap();
    assert!(factors.lines().count() > 5, "{factors}");
    std::fs::remove_dir_all(&dir).ok();
}

/// A real BlueROV2 tlog recorded by QGroundControl: the companion never asked for its rates, so
/// a replay does not complain about them; it says once what they were.
#[test]
fn a_replay_of_someone_elses_tlog_says_its_stream_rates_once_and_asks_for_nothing() {
    let Some(tlog) = common::shared_data("tlog/bluerov2-surface-ardusub-4.1.1.tlog") else { return };
    let out = common::scratch_dir("tlog-replay");
    oislam(&["replay", tlog.to_str().unwrap(), "--out", out.to_str().unwrap()]);
    let notices = std::fs::read_to_string(out.join("notices.log")).unwrap();
    assert!(!notices.contains("asking again"), "{notices}");
    let rates: Vec<&str> = notices.lines().filter(|l| l.starts_with("streams in the recording")).collect();
    assert_eq!(rates.len(), 1, "{notices}");
    // pymavlink counts 5245 ATTITUDE from 1/1 over the log: 19.94 Hz.
    assert!(rates[0].contains("ATTITUDE 19.9 Hz") || rates[0].contains("ATTITUDE 20.0 Hz"), "{}", rates[0]);
    assert!(notices.lines().count() <= 10, "{notices}");
    std::fs::remove_dir_all(&out).ok();
}
