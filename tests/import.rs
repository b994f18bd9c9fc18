//! Importing other recordings: a telemetry log that pymavlink reads the same way, and the real
//! Oculus TCP dump in `shared/data/oculus/`.

mod common;

use oislam::autopilot::intake::MavlinkFramer;
use oislam::geometry::Point2;
use oislam::record::import::{TlogReader, import_mavlink_raw, import_oculus_dump, import_tlog};
use oislam::record::{RecordReader, RecordWriter, Stream};
use oislam::sim::mission::{MissionConfig, SIM_EPOCH_UNIX_NS, run_mission};
use oislam::sim::{Trajectory, builtin_world};
use oislam::sonar::Framer;
use oislam::sonar::protocol::SimplePing;
use std::collections::BTreeMap;
use std::process::Command;

fn recording_streams(path: &std::path::Path) -> Vec<(Stream, u64, Vec<u8>)> {
    RecordReader::open(path).unwrap().map(|r| r.unwrap()).map(|r| (r.stream, r.t_ns, r.payload)).collect()
}

#[test]
fn a_tlog_imports_frame_for_frame_and_pymavlink_agrees() {
    // A telemetry log as MAVProxy writes it: big-endian microseconds, then the frame.
    let world = builtin_world("val-marina").unwrap();
    let trajectory = Trajectory::through("tlog", 2.0, 1.0, vec![Point2::new(47.0, 46.0), Point2::new(47.0, 36.0)]);
    let mut frames = Vec::new();
    run_mission(
        &world,
        &trajectory,
        &MissionConfig { sonar_beams: 256, ..MissionConfig::default() },
        |a| {
            if a.stream == Stream::Mavlink {
                frames.push((SIM_EPOCH_UNIX_NS / 1000 + a.t_ns / 1000, a.bytes));
            }
        },
        |_| {},
    );
    let mut tlog = Vec::new();
    for (t, f) in &frames {
        tlog.extend(t.to_be_bytes());
        tlog.extend(f);
    }
    let dir = common::scratch_dir("import");
    let tlog_path = dir.join("mission.tlog");
    std::fs::write(&tlog_path, &tlog).unwrap();
    let rec = dir.join("tlog.oisrec");
    // Our reader also resynchronises past garbage in front of the log.
    let mut damaged = vec![0x55, 0xFD, 0x00];
    damaged.extend(&tlog);
    let w = RecordWriter::new(std::fs::File::create(&rec).unwrap(), "tlog.oisrec", 0, Default::default()).unwrap();
    let summary = import_tlog(&damaged[..], w).unwrap();
    assert_eq!((summary.records, summary.skipped_bytes), (frames.len() as u64, 3));
    let back = recording_streams(&rec);
    assert!(back.iter().zip(&frames).all(|((s, t, b), (tf, f))| *s == Stream::Mavlink && *t == tf * 1000 && b == f));
    let mut ours: BTreeMap<String, u64> = BTreeMap::new();
    let mut framer = MavlinkFramer::new();
    for (_, _, b) in &back {
        framer.push(b);
        while let Some((_, m)) = framer.next_message() {
            let name = format!("{m:?}");
            *ours.entry(name.split('(').next().unwrap().to_string()).or_default() += 1;
        }
    }
    if Command::new("python3").args(["-c", "import pymavlink"]).status().is_ok_and(|s| s.success()) {
        let script = concat!(env!("CARGO_MANIFEST_DIR"), "/tests/peers/read_tlog.py");
        let out = Command::new("python3").arg(script).arg(&tlog_path).output().unwrap();
        assert!(out.status.success(), "{}", String::from_utf8_lossy(&out.stderr));
        let v: serde_json::Value = serde_json::from_slice(&out.stdout).unwrap();
        for (name, n) in &ours {
            assert_eq!(v["counts"][name].as_u64(), Some(*n), "{name}: pymavlink {} vs ours {n}", v["counts"][name]);
        }
        let first = v["first"].as_f64().unwrap();
        assert!((first - frames[0].0 as f64 * 1e-6).abs() < 1e-3, "pymavlink's first timestamp {first}");
    } else {
        eprintln!("SKIPPED the pymavlink cross-check: python3 cannot import pymavlink");
    }
    std::fs::remove_dir_all(&dir).ok();
}

#[test]
fn a_real_oculus_dump_imports_as_the_sonar_stream() {
    let Some(path) = common::shared_data("oculus/three_pings_8bit.raw") else { return };
    let dump = std::fs::read(path).unwrap();
    let mut out = Vec::new();
    let w = RecordWriter::new(&mut out, "dump", 0, Default::default()).unwrap();
    let summary = import_oculus_dump(&dump[..], w, 1_000_000_000, 200_000_000).unwrap();
    assert_eq!((summary.records, summary.skipped_bytes), (3, 0));
    let mut reader = RecordReader::new(&out[..], "dump");
    let mut ids = Vec::new();
    let mut framer = Framer::new();
    while let Some(r) = reader.next_record().unwrap() {
        assert_eq!(r.stream, Stream::OculusTcp);
        assert_eq!(r.t_ns, 1_000_000_000 + ids.len() as u64 * 200_000_000);
        framer.push(&r.payload);
        while let Some(f) = framer.next_frame().unwrap() {
            ids.push(SimplePing::decode(&f).unwrap().ping_id);
        }
    }
    assert_eq!(ids, vec![415_323, 415_324, 415_325]);
}

/// The real BlueROV2 tlog (ArduSub 4.1.1 at the surface, QGroundControl): imported frame for
/// frame with pymavlink's counts per message type, and a replay that takes the vehicle for the
/// autopilot and the ground station (255/190) and BlueOS (1/194) for what they are.
#[test]
fn the_real_bluerov2_tlog_imports_as_pymavlink_reads_it_and_replays_with_the_right_autopilot() {
    let Some(path) = common::shared_data("tlog/bluerov2-surface-ardusub-4.1.1.tlog") else { return };
    let dir = common::scratch_dir("real-tlog");
    let rec = dir.join("real.oisrec");
    let w = RecordWriter::new(std::fs::File::create(&rec).unwrap(), "real.oisrec", 0, Default::default()).unwrap();
    let summary = import_tlog(std::fs::File::open(&path).unwrap(), w).unwrap();
    let back = recording_streams(&rec);
    assert_eq!(back.len() as u64, summary.records);
    let mut ours: BTreeMap<String, u64> = BTreeMap::new();
    let mut heartbeats = BTreeMap::<(u32, u8), String>::new();
    let mut framer = MavlinkFramer::new();
    for (_, _, b) in &back {
        framer.push(b);
        while let Some((h, m)) = framer.next_message() {
            if let mavlink::dialects::ardupilotmega::MavMessage::HEARTBEAT(hb) = &m {
                heartbeats.insert((h.system_id, h.component_id), format!("{:?}", hb.mavtype));
            }
            let name = format!("{m:?}");
            *ours.entry(name.split('(').next().unwrap().to_string()).or_default() += 1;
        }
    }
    assert_eq!(ours["ATTITUDE"], 5245);
    assert_eq!(heartbeats.get(&(1, 1)).map(String::as_str), Some("MAV_TYPE_SUBMARINE"), "{heartbeats:?}");
    assert!(heartbeats.contains_key(&(255, 190)) && heartbeats.contains_key(&(1, 194)), "{heartbeats:?}");
    if Command::new("python3").args(["-c", "import pymavlink"]).status().is_ok_and(|s| s.success()) {
        let script = concat!(env!("CARGO_MANIFEST_DIR"), "/tests/peers/read_tlog.py");
        let out = Command::new("python3").arg(script).arg(&path).output().unwrap();
        assert!(out.status.success(), "{}", String::from_utf8_lossy(&out.stderr));
        let v: serde_json::Value = serde_json::from_slice(&out.stdout).unwrap();
        let theirs: u64 = v["counts"].as_object().unwrap().values().map(|n| n.as_u64().unwrap()).sum();
        assert_eq!(ours.values().sum::<u64>(), theirs, "frames: ours {ours:?}");
        for name in ["ATTITUDE", "SCALED_PRESSURE2", "HEARTBEAT"] {
            assert_eq!(v["counts"][name].as_u64(), ours.get(name).copied(), "{name}");
        }
    } else {
        eprintln!("SKIPPED the pymavlink cross-check: python3 cannot import pymavlink");
    }
    let out = Command::new(env!("CARGO_BIN_EXE_oislam"))
        .args(["replay", rec.to_str().unwrap(), "--out", dir.join("replay").to_str().unwrap()])
        .output()
        .unwrap();
    assert!(out.status.success(), "{}", String::from_utf8_lossy(&out.stderr));
    let notices = std::fs::read_to_string(dir.join("replay/notices.log")).unwrap();
    let found: Vec<&str> = notices.lines().filter(|l| l.starts_with("autopilot found")).collect();
    assert_eq!(found, vec!["autopilot found: system 1 component 1"], "{notices}");
    std::fs::remove_dir_all(&dir).ok();
}

/// A raw serial capture of the same link: the real tlog's frames back to back without their
/// times, with line noise between some of them. Every frame comes back in order; the
/// autopilot's timed messages carry their own boot time; the rest are timed between them.
#[test]
fn a_raw_mavlink_capture_imports_every_frame_timed_from_the_autopilots_boot_clock() {
    let Some(path) = common::shared_data("tlog/bluerov2-surface-ardusub-4.1.1.tlog") else { return };
    let mut tlog = TlogReader::default();
    tlog.push(&std::fs::read(&path).unwrap());
    tlog.end();
    let mut frames = Vec::new();
    while let Some((_, f)) = tlog.next_entry() {
        frames.push(f);
    }
    let mut raw = Vec::new();
    let mut noise = 0u64;
    for (i, f) in frames.iter().enumerate() {
        if i % 97 == 0 {
            // What a serial line gives between frames: stray bytes, a start byte among them.
            raw.extend([0x00, 0xFD, 0x13, 0x55]);
            noise += 4;
        }
        raw.extend(f);
    }
    let mut out = Vec::new();
    let w = RecordWriter::new(&mut out, "raw", 0, Default::default()).unwrap();
    let summary = import_mavlink_raw(&raw[..], w).unwrap();
    let mut reader = RecordReader::new(&out[..], "raw");
    let mut back = Vec::new();
    while let Some(r) = reader.next_record().unwrap() {
        back.push((r.t_ns, r.payload));
    }
    // Frames the ArduPilot dialect decodes come back, in order, byte for byte.
    let mut decodable = Vec::new();
    let mut framer = MavlinkFramer::new();
    for f in &frames {
        framer.push(f);
        while let Some((bytes, _, _)) = framer.next_frame() {
            decodable.push(bytes);
        }
    }
    assert_eq!(back.len(), decodable.len());
    assert!(back.iter().zip(&decodable).all(|((_, b), f)| b == f));
    assert!(summary.skipped_bytes >= noise, "{summary:?}");
    assert!(back.windows(2).all(|w| w[0].0 <= w[1].0), "times never step back");
    // The autopilot's ATTITUDE keeps its own time_boot_ms.
    let (mut attitude, mut exact) = (0usize, 0usize);
    let mut framer = MavlinkFramer::new();
    for (t, b) in &back {
        framer.push(b);
        while let Some((h, m)) = framer.next_message() {
            if let (1, mavlink::dialects::ardupilotmega::MavMessage::ATTITUDE(a)) = (h.component_id, &m) {
                attitude += 1;
                exact += ((*t as i64 - a.time_boot_ms as i64 * 1_000_000).abs() < 1_000_000) as usize;
            }
        }
    }
    assert_eq!(attitude, 5245);
    assert!(exact as f64 >= 0.99 * attitude as f64, "{exact} of {attitude}");
    let timed = back.len() as u64 - summary.interpolated;
    eprintln!(
        "raw capture: {} frames, {} bytes skipped, {} timed from boot time, {} interpolated, span {:.1} s",
        back.len(),
        summary.skipped_bytes,
        timed,
        summary.interpolated,
        (back.last().unwrap().0 - back[0].0) as f64 * 1e-9
    );
    assert!(summary.interpolated > 0 && timed > 5245);
    // The log is 263 s long; its boot clock spans the same.
    let span = (back.last().unwrap().0 - back[0].0) as f64 * 1e-9;
    assert!((200.0..300.0).contains(&span), "{span}");
    // `oislam replay` takes the capture as it is, noise at its very start included.
    let dir = common::scratch_dir("raw-replay");
    std::fs::write(dir.join("capture.bin"), &raw).unwrap();
    let out = std::process::Command::new(env!("CARGO_BIN_EXE_oislam"))
        .arg("replay")
        .arg(dir.join("capture.bin"))
        .arg("--out")
        .arg(dir.join("replay"))
        .output()
        .unwrap();
    assert!(out.status.success(), "{}", String::from_utf8_lossy(&out.stderr));
    let report: serde_json::Value =
        serde_json::from_str(&std::fs::read_to_string(dir.join("replay/report.json")).unwrap()).unwrap();
    assert_eq!(report["mavlink_frames"].as_u64(), Some(back.len() as u64), "{report}");
    assert!((200.0..300.0).contains(&report["duration_s"].as_f64().unwrap()), "{report}");
    std::fs::remove_dir_all(&dir).ok();
}

mod damaged_tlogs {
    use super::*;
    use oislam::record::import::TlogSource;
    use proptest::prelude::*;

    /// A tlog's bytes, each entry's byte span, its frames.
    type Tlog = (Vec<u8>, Vec<(usize, usize)>, Vec<Vec<u8>>);

    /// The tlog of a short simulated mission.
    fn tlog() -> &'static Tlog {
        static T: std::sync::OnceLock<Tlog> = std::sync::OnceLock::new();
        T.get_or_init(|| {
            let world = builtin_world("val-marina").unwrap();
            let trajectory =
                Trajectory::through("tlog", 2.0, 1.0, vec![Point2::new(47.0, 46.0), Point2::new(47.0, 44.0)]);
            let (mut bytes, mut spans, mut frames) = (Vec::new(), Vec::new(), Vec::new());
            run_mission(
                &world,
                &trajectory,
                &MissionConfig { sonar_beams: 256, ..MissionConfig::default() },
                |a| {
                    if a.stream == Stream::Mavlink && frames.len() < 400 {
                        let start = bytes.len();
                        bytes.extend((SIM_EPOCH_UNIX_NS / 1000 + a.t_ns / 1000).to_be_bytes());
                        bytes.extend(&a.bytes);
                        spans.push((start, bytes.len()));
                        frames.push(a.bytes);
                    }
                },
                |_| {},
            );
            (bytes, spans, frames)
        })
    }

    proptest! {
        #![proptest_config(ProptestConfig { cases: 64, ..ProptestConfig::default() })]

        /// Flipped bytes anywhere (a length, a time, a payload) cost the frames they touch,
        /// never the ones behind them: every untouched frame still decodes, in order.
        #[test]
        fn flipped_bytes_in_a_tlog_lose_only_the_frames_they_touch(
            flips in proptest::collection::vec((any::<prop::sample::Index>(), 1u8..=255), 1..6),
        ) {
            let (bytes, spans, frames) = tlog();
            let mut damaged = bytes.clone();
            let mut touched = std::collections::BTreeSet::new();
            for (at, mask) in &flips {
                let pos = at.index(damaged.len());
                damaged[pos] ^= mask;
                touched.insert(spans.iter().position(|(s, e)| (*s..*e).contains(&pos)).unwrap());
            }
            let mut framer = MavlinkFramer::new();
            let mut decoded = Vec::new();
            for r in TlogSource::new(&damaged[..]) {
                framer.push(&r.unwrap().bytes);
                while let Some((b, _, _)) = framer.next_frame() {
                    decoded.push(b);
                }
            }
            let mut it = decoded.iter();
            for (i, f) in frames.iter().enumerate().filter(|(i, _)| !touched.contains(i)) {
                prop_assert!(it.any(|d| d == f), "frame {i} lost; touched {touched:?}");
            }
        }
    }
}

/// The real tlog's magnetometer (RAW_IMU, 2 Hz) against its AHRS (ATTITUDE), with the
/// declination the autopilot itself answered (its COMPASS_DEC, 0.2746 rad, is in the log): the
/// heading stage uses every sample, tilt-compensated with RAW_IMU's own accelerometer, and puts
/// the offset on the AHRS yaw that the two really differ by. pymavlink, tilt-compensating the
/// same samples the same way, finds the magnetometer 17.2 deg below ATTITUDE without the
/// declination (sd 3.2 deg over the log, at the surface in waves): -1.5 deg with it.
#[test]
fn the_real_tlog_s_magnetometer_heading_agrees_with_its_ahrs_to_the_declination() {
    use oislam::clock::NoClock;
    use oislam::slam::compass::{HeadingConfig, HeadingSource};
    use oislam::slam::driver::SlamConfig;
    use oislam::slam::offline::Feeder;
    let Some(path) = common::shared_data("tlog/bluerov2-surface-ardusub-4.1.1.tlog") else { return };
    let heading = HeadingConfig { source: HeadingSource::Magnetometer, ..Default::default() };
    let mut feeder = Feeder::new(SlamConfig { heading, ..Default::default() }, Box::new(NoClock));
    let mut tlog = TlogReader::default();
    tlog.push(&std::fs::read(&path).unwrap());
    tlog.end();
    while let Some((t_us, frame)) = tlog.next_entry() {
        feeder.feed(Stream::Mavlink, t_us * 1000, &frame);
    }
    let c = feeder.finish(Vec::new()).compass;
    eprintln!("{c:?}");
    assert_eq!(c.magnetometer_samples, 528, "{c:?}");
    assert!(c.fused >= 500 && c.disturbed == 0, "{c:?}");
    assert!(c.tilt_from_ahrs == 0 && (c.offset_deg + 1.5).abs() < 3.0, "{c:?}");
}
