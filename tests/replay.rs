//! `oislam replay` goes through the runtime's core with time from the data: on a simulated
//! recording it must give what `oislam slam` gives, bit for bit; a tlog with a raw Oculus dump
//! as its sonar side replays too.

mod common;

use oislam::geometry::Point2;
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

/// Rows of a CSV file with a header, as numbers by column name.
fn csv_columns(path: &Path) -> std::collections::HashMap<String, Vec<f64>> {
    let text = std::fs::read_to_string(path).unwrap();
    let mut lines = text.lines();
    let names: Vec<String> = lines.next().unwrap().split(',').map(String::from).collect();
    let mut columns: std::collections::HashMap<String, Vec<f64>> = names.iter().map(|n| (n.clone(), vec![])).collect();
    for line in lines {
        for (name, v) in names.iter().zip(line.split(',')) {
            columns.get_mut(name).unwrap().push(v.parse().unwrap_or(f64::NAN));
        }
    }
    columns
}

/// `y` at `x` on the polyline (`xs` increasing), held at the ends.
fn interpolate(xs: &[f64], ys: &[f64], x: f64) -> f64 {
    let i = xs.partition_point(|&v| v < x).clamp(1, xs.len() - 1);
    let u = ((x - xs[i - 1]) / (xs[i] - xs[i - 1])).clamp(0.0, 1.0);
    ys[i - 1] + u * (ys[i] - ys[i - 1])
}

fn wrap(a: f64) -> f64 {
    a.sin().atan2(a.cos())
}

/// The SITL run whose heading started 47 deg off (shared/data/sitl-runs/heading-at-start): the
/// companion's own recording replayed with its configuration. EKF3's first ATTITUDE samples read
/// yaw 0, then the home heading at once; SITL's gyro reads exact zeros until arming. The first
/// estimate must come with the heading known (51 deg, the vehicle at rest), and every estimate's
/// stated sigmas must cover its error against SITL's truth (the follower's track, whose clock is
/// fitted to the companion's on the estimates both hold).
#[test]
fn the_sitl_run_that_started_47_deg_off_starts_on_the_true_heading_when_replayed() {
    let Some(xz) = common::shared_data("sitl-runs/heading-at-start/companion-first-48s.oisrec.xz") else { return };
    let Some(hil) = common::hil_binary() else { return };
    let data = xz.parent().unwrap();
    let dir = common::scratch_dir("heading-at-start");
    let Ok(unpacked) = Command::new("xz").arg("-dc").arg(&xz).output() else {
        eprintln!("SKIPPED: no xz to unpack {}", xz.display());
        return;
    };
    assert!(unpacked.status.success());
    std::fs::write(dir.join("rec.oisrec"), unpacked.stdout).unwrap();
    // The map files its configuration names, as the run's own command wrote them.
    let home = Command::new(&hil)
        .current_dir(&dir)
        .args(["sitl-home", "--world", "val-marina", "--trajectory", "fly-through-lr", "--companion-config"])
        .arg("written.toml")
        .output()
        .unwrap();
    assert!(home.status.success());
    std::fs::copy(data.join("sitl-companion.toml"), dir.join("companion.toml")).unwrap();
    let r = |p: &str| dir.join(p).display().to_string();
    oislam(&["replay", &r("rec.oisrec"), "--config", &r("companion.toml"), "--out", &r("out")]);
    let report: serde_json::Value =
        serde_json::from_str(&std::fs::read_to_string(dir.join("out/report.json")).unwrap()).unwrap();
    let known_after = report["compass"]["known_after_s"].as_f64();
    assert!(known_after.is_some_and(|k| (0.9..2.0).contains(&k)), "{:#}", report["compass"]);
    assert_eq!(report["compass"]["ahrs_steps"].as_u64(), Some(7), "{:#}", report["compass"]);
    let ours = csv_columns(&dir.join("out/estimates.csv"));
    let t: Vec<f64> = ours["time_usec"].iter().map(|u| u * 1e-6).collect();
    // At rest at the home heading until SITL arms it (its gyro wakes at 5.68 s of boot).
    let home_yaw = 51f64.to_radians();
    let at_rest = t.iter().take_while(|&&t| t < 5.5).count();
    assert!(at_rest > 20, "{at_rest} estimates before arming");
    for i in 0..at_rest {
        let error = wrap(ours["yaw"][i] - home_yaw).to_degrees();
        assert!(error.abs() <= 2.0, "estimate {i} at {:.2} s: yaw {error:+.2} deg off", t[i]);
    }
    // The follower's track: SITL's truth twice a second, and the live run's estimates as they
    // arrived. Its clock offset: where the live estimates (sent) best match the track's (received).
    let live = csv_columns(&data.join("live-estimates.csv"));
    let live_t: Vec<f64> = live["time_usec"].iter().map(|u| u * 1e-6).collect();
    let track = csv_columns(&data.join("follow.track.csv"));
    let received: Vec<(f64, f64)> =
        track["t"].iter().zip(&track["yaw"]).filter(|(_, y)| y.is_finite()).map(|(&t, &y)| (t, y)).collect();
    let mismatch = |offset: f64| {
        let near: Vec<_> = received.iter().filter(|(t, _)| (live_t[0]..60.0).contains(&(t + offset))).collect();
        near.iter().map(|(t, y)| wrap(interpolate(&live_t, &live["yaw"], t + offset) - y).abs()).sum::<f64>()
            / near.len() as f64
    };
    let offset = (-500..500).map(|k| k as f64 * 0.01).min_by(|a, b| mismatch(*a).total_cmp(&mismatch(*b))).unwrap();
    assert!((1.0..1.6).contains(&offset), "follower clock offset {offset} s");
    let true_yaw: Vec<f64> = {
        let mut unwrapped = track["true_yaw"].clone();
        for i in 1..unwrapped.len() {
            unwrapped[i] = unwrapped[i - 1] + wrap(unwrapped[i] - unwrapped[i - 1]);
        }
        unwrapped
    };
    let (mut within, mut worst) = (0, 0.0f64);
    for i in 0..t.len() {
        let at = t[i] - offset;
        // The estimate is of the DVL's position (VISO_POS_X -0.1 m).
        let lever = Point2::new(-0.1, 0.0).rotate(interpolate(&track["t"], &true_yaw, at));
        let errors = [
            ours["north"][i] - interpolate(&track["t"], &track["true_north"], at) - lever.x,
            ours["east"][i] - interpolate(&track["t"], &track["true_east"], at) - lever.y,
            wrap(ours["yaw"][i] - interpolate(&track["t"], &true_yaw, at)),
        ];
        let sigmas = [ours["var_north"][i].sqrt(), ours["var_east"][i].sqrt(), ours["var_yaw"][i].sqrt()];
        within += errors.iter().zip(sigmas).all(|(e, s)| e.abs() <= 3.0 * s) as usize;
        worst = worst.max(errors[2].abs().to_degrees());
    }
    let share = within as f64 / t.len() as f64;
    eprintln!("{} estimates, {:.1} % within 3 sigma, yaw at most {worst:.2} deg off", t.len(), 100.0 * share);
    // The rest lie in the arming jolt, where the 2 Hz truth cannot follow a 56 deg/s twitch.
    assert!(share >= 0.97 && worst < 5.0, "{:.1} % within 3 sigma, worst yaw {worst:.2} deg", 100.0 * share);
}
