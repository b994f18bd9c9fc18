//! The simulator end to end: reproducible bytes, noise statistics, MAVLink frames a MAVLink
//! decoder accepts, recordings that read back, and clear errors on bad input.

mod common;

use mavlink::dialects::ardupilotmega::MavMessage;
use mavlink::{MavlinkReader, MavlinkVersion};
use oislam::autopilot::TelemetrySample;
use oislam::geometry::{Point2, Pose2};
use oislam::record::{GroundTruth, RecordReader, RecordWriter, Stream};
use oislam::sim::mission::{Arrival, MissionConfig, run_mission};
use oislam::sim::sensors::{SensorModel, Sensors};
use oislam::sim::vehicle::VehicleState;
use oislam::sim::{Trajectory, builtin_world, resolve_trajectory, resolve_world};
use oislam::sonar::protocol::Message;
use oislam::sonar::{Framer, PolarImage};
use rand::SeedableRng;
use rand_chacha::ChaCha8Rng;

/// A 25 m leg in the open water of `val-marina`, with a 256-beam sonar to keep tests quick.
fn short_mission(seed: u64) -> Vec<Arrival> {
    let world = builtin_world("val-marina").unwrap();
    let trajectory = Trajectory::through("short", 2.0, 1.0, vec![Point2::new(47.0, 46.0), Point2::new(47.0, 21.0)]);
    let config = MissionConfig { seed, sonar_beams: 256, ..MissionConfig::default() };
    let mut out = Vec::new();
    run_mission(&world, &trajectory, &config, |a| out.push(a), |_| {});
    out
}

#[test]
fn same_inputs_give_identical_bytes_and_another_seed_different_noise() {
    let a = short_mission(3);
    let b = short_mission(3);
    let c = short_mission(4);
    assert!(a.len() > 500);
    assert_eq!(a, b);
    let fixed = |v: &[Arrival]| v.iter().filter(|x| x.stream != Stream::Mavlink).map(|x| x.t_ns).collect::<Vec<_>>();
    assert_eq!(fixed(&a), fixed(&c), "pings, status and truth keep their schedule whatever the seed");
    let pings =
        |v: &[Arrival]| v.iter().filter(|x| x.stream == Stream::OculusTcp).map(|x| x.bytes.clone()).collect::<Vec<_>>();
    let (pa, pc) = (pings(&a), pings(&c));
    assert!(pa.iter().zip(&pc).all(|(x, y)| x != y), "every ping's speckle depends on the seed");
    // Ground truth does not depend on the noise seed.
    let truth = |v: &[Arrival]| {
        v.iter().filter(|x| x.stream == Stream::GroundTruth).map(|x| x.bytes.clone()).collect::<Vec<_>>()
    };
    assert_eq!(truth(&a), truth(&c));
    // Arrivals are in time order.
    assert!(a.windows(2).all(|w| w[0].t_ns <= w[1].t_ns));
}

#[test]
fn every_stream_carries_what_a_companion_expects() {
    let arrivals = short_mission(1);
    let mut kinds = std::collections::BTreeMap::<&str, usize>::new();
    let mut framer = Framer::new();
    let mut pings = Vec::new();
    for a in &arrivals {
        match a.stream {
            Stream::Mavlink => {
                let mut r = MavlinkReader::new(&a.bytes[..]);
                let (h, m) = r.read_message::<MavMessage>(MavlinkVersion::V2).expect("a valid MAVLink 2 frame");
                let name = match m {
                    MavMessage::HEARTBEAT(_) => "HEARTBEAT",
                    MavMessage::SYSTEM_TIME(_) => "SYSTEM_TIME",
                    MavMessage::ATTITUDE(_) => "ATTITUDE",
                    MavMessage::SCALED_IMU2(_) => "SCALED_IMU2",
                    MavMessage::SCALED_PRESSURE2(_) => "SCALED_PRESSURE2",
                    MavMessage::VISION_POSITION_DELTA(d) => {
                        // As the BlueOS DVL extension posts it.
                        assert_eq!((h.system_id, h.component_id), (255, 0));
                        assert_eq!(d.time_usec, 0);
                        assert!((150_000..=250_000).contains(&d.time_delta_usec), "{}", d.time_delta_usec);
                        "VISION_POSITION_DELTA"
                    }
                    other => panic!("unexpected {other:?}"),
                };
                *kinds.entry(name).or_default() += 1;
            }
            Stream::OculusTcp => {
                framer.push(&a.bytes);
                while let Some(f) = framer.next_frame().unwrap() {
                    if let Message::SimplePing(p) = Message::decode(&f).unwrap() {
                        pings.push(p);
                    }
                }
            }
            Stream::OculusStatus => {
                let s = oislam::sonar::protocol::StatusMessage::decode(&a.bytes).unwrap();
                assert_eq!((s.part_number, s.master_state()), (1032, 3));
            }
            Stream::GroundTruth => assert!(GroundTruth::decode(&a.bytes).is_some()),
            Stream::PilotRequest => panic!("the simulator makes no pilot requests"),
        }
    }
    let secs = (arrivals.last().unwrap().t_ns - arrivals[0].t_ns) as f64 * 1e-9;
    let rate = |k: &str| *kinds.get(k).unwrap_or(&0) as f64 / secs;
    assert!(rate("ATTITUDE") >= 20.0, "{kinds:?}");
    assert!(rate("SCALED_IMU2") >= 20.0);
    assert!((4.0..=5.5).contains(&rate("VISION_POSITION_DELTA")), "{}", rate("VISION_POSITION_DELTA"));
    assert!(rate("HEARTBEAT") >= 0.9 && rate("SYSTEM_TIME") >= 0.9 && rate("SCALED_PRESSURE2") >= 5.0);
    assert!((pings.len() as f64 / secs - 5.0).abs() < 0.5, "{} pings in {secs} s", pings.len());
    assert!(pings.windows(2).all(|w| w[1].ping_id == w[0].ping_id + 1));
    let p = &pings[0];
    assert_eq!((p.n_beams, p.fire.master_mode, p.header.msg_version), (256, 1, 2));
    assert!((p.frequency - 748_005.3).abs() < 1.0);
    let img = PolarImage::from(&**p);
    assert!((img.max_range() - 30.0).abs() < 0.2, "{}", img.max_range());
    assert!((img.bearings[0].to_degrees() + 65.0).abs() < 1e-9);
}

fn sensor_samples(model: SensorModel, n_seconds: f64) -> Vec<TelemetrySample> {
    let mut sensors = Sensors::new(model, ChaCha8Rng::seed_from_u64(11), 0.3, 100.0, 0);
    let mut out = Vec::new();
    let mut s = VehicleState { pose: Pose2::new(0.0, 0.0, 0.2), depth: 3.0, surge: 0.5, ..Default::default() };
    while s.t < n_seconds {
        sensors.sample(&s, 10.0, &mut out);
        s.t += 0.01;
    }
    out
}

fn sigma(v: &[f64]) -> (f64, f64) {
    let m = v.iter().sum::<f64>() / v.len() as f64;
    (m, (v.iter().map(|x| (x - m).powi(2)).sum::<f64>() / (v.len() - 1) as f64).sqrt())
}

#[test]
fn sensor_noise_matches_the_configured_sigmas() {
    let model = SensorModel { dvl_dropout_probability: 0.0, dvl_offset_m: [0.0; 3], ..SensorModel::default() };
    let samples = sensor_samples(model, 2000.0);
    let (mut dvl_vx, mut dvl_vy, mut yaw, mut depth) = (vec![], vec![], vec![], vec![]);
    for s in &samples {
        match s {
            TelemetrySample::Dvl(d) => {
                dvl_vx.push(d.position_delta[0] / d.dt_s - 0.5);
                dvl_vy.push(d.position_delta[1] / d.dt_s);
            }
            TelemetrySample::Attitude(a) => yaw.push(oislam::geometry::wrap_angle(a.yaw - 0.5).to_degrees()),
            TelemetrySample::Pressure(p) => depth.push((p.pressure_pa - 101_325.0) / (1025.0 * 9.80665) - 3.0),
            _ => {}
        }
    }
    assert!(dvl_vx.len() > 9_000);
    for (name, v, want) in [("dvl vx", &dvl_vx, 0.1), ("dvl vy", &dvl_vy, 0.1), ("depth", &depth, 0.01)] {
        let (m, s) = sigma(v);
        assert!((s / want - 1.0).abs() < 0.05, "{name}: sigma {s} vs {want}");
        assert!(m.abs() < 4.0 * want / (v.len() as f64).sqrt(), "{name}: mean {m}");
    }
    // Heading: a Gauss-Markov error (sigma 1 deg, 120 s) plus white noise (0.3 deg). The white
    // part shows in differences of consecutive samples (at 25 Hz the slow part barely moves);
    // the whole, over a run long enough for many correlation times.
    let diffs: Vec<f64> = yaw.windows(2).map(|w| w[1] - w[0]).collect();
    let (_, s_diff) = sigma(&diffs);
    assert!((s_diff / (0.3 * 2f64.sqrt()) - 1.0).abs() < 0.05, "white heading part: {s_diff}");
    let total = (1.0f64 + 0.3 * 0.3).sqrt();
    let long =
        sensor_samples(SensorModel { attitude_rate_hz: 1.0, imu_rate_hz: 1.0, dvl_rate_hz: 0.1, ..model }, 200_000.0);
    let yaw_long: Vec<f64> = long
        .iter()
        .filter_map(|s| match s {
            TelemetrySample::Attitude(a) => Some(oislam::geometry::wrap_angle(a.yaw - 0.5).to_degrees()),
            _ => None,
        })
        .collect();
    let (m, s) = sigma(&yaw_long);
    assert!((s / total - 1.0).abs() < 0.08 && m.abs() < 0.15, "heading over 200,000 s: mean {m} sigma {s} vs {total}");
}

#[test]
fn dvl_drops_out_in_bursts_and_when_the_bottom_is_lost() {
    let samples = sensor_samples(SensorModel { dvl_dropout_probability: 0.01, ..SensorModel::default() }, 600.0);
    let dvl: Vec<_> =
        samples.iter().filter_map(|s| if let TelemetrySample::Dvl(d) = s { Some(*d) } else { None }).collect();
    assert!(dvl.len() < 2_950 && dvl.len() > 2_000, "{}", dvl.len());
    assert!(dvl.iter().any(|d| d.dt_s > 0.9), "a gap shows in the next report's interval");
    let out_of_range = SensorModel { dvl_max_altitude_m: 5.0, ..SensorModel::default() };
    let none = sensor_samples(out_of_range, 30.0).iter().filter(|s| matches!(s, TelemetrySample::Dvl(_))).count();
    assert_eq!(none, 0, "7 m altitude with a 5 m DVL: no bottom lock");
}

#[test]
fn recordings_read_back_survive_a_cut_and_report_damage_with_offsets() {
    let arrivals = short_mission(2);
    let dir = common::scratch_dir("rec");
    let path = dir.join("m.oisrec");
    let mut meta = serde_json::Map::new();
    meta.insert("world".into(), "val-marina".into());
    let mut w = RecordWriter::new(std::fs::File::create(&path).unwrap(), "m.oisrec", 7, meta).unwrap();
    for a in &arrivals {
        w.write(a.stream, a.t_ns, &a.bytes).unwrap();
    }
    drop(w);
    let mut r = RecordReader::open(&path).unwrap();
    assert_eq!(r.metadata().unwrap()["world"], "val-marina");
    let back: Vec<_> = r.by_ref().map(|x| x.unwrap()).collect();
    assert_eq!(back.len(), arrivals.len());
    assert!(back.iter().zip(&arrivals).all(|(b, a)| b.payload == a.bytes && b.t_ns == a.t_ns && b.stream == a.stream));
    assert_eq!(r.truncated_tail, None);

    // A power cut in the middle of the last record: everything before it reads.
    let bytes = std::fs::read(&path).unwrap();
    let cut = dir.join("cut.oisrec");
    std::fs::write(&cut, &bytes[..bytes.len() - 7]).unwrap();
    let mut r = RecordReader::open(&cut).unwrap();
    let read: Vec<_> = r.by_ref().collect();
    assert!(read.iter().all(|x| x.is_ok()));
    assert_eq!(read.len(), arrivals.len() - 1);
    assert_eq!(r.truncated_tail, Some(back.last().unwrap().offset));

    // A flipped byte in the middle: that record is skipped, with its offset, and the rest reads.
    let mut bad = bytes.clone();
    let victim = &back[back.len() / 2];
    bad[victim.offset as usize + 25] ^= 0x40;
    let badp = dir.join("bad.oisrec");
    std::fs::write(&badp, &bad).unwrap();
    let mut r = RecordReader::open(&badp).unwrap();
    let results: Vec<_> = r.by_ref().map(|x| x.unwrap()).collect();
    assert_eq!(results.len(), back.len() - 1);
    assert!(results.iter().all(|x| x.offset != victim.offset));
    assert_eq!(r.damage()[0].offset, victim.offset);
    let said = oislam::record::damage_summary(r.damage()).unwrap();
    assert!(said.contains(&format!("at byte {}", victim.offset)), "{said}");

    // Not a recording at all.
    std::fs::write(dir.join("x.oisrec"), b"hello").unwrap();
    let e = RecordReader::open(&dir.join("x.oisrec")).err().unwrap().to_string();
    assert!(e.contains("x.oisrec"), "{e}");
    std::fs::remove_dir_all(&dir).ok();
}

#[test]
fn bad_world_files_and_unknown_names_are_clear_errors() {
    let e = resolve_world("no-such-world").unwrap_err().to_string();
    assert!(e.contains("no-such-world") && e.contains("val-marina"), "{e}");
    let dir = common::scratch_dir("world");
    let p = dir.join("broken.toml");
    std::fs::write(&p, "format = \"oislam-world\"\nversion = 1\nname = [\n").unwrap();
    let e = resolve_world(p.to_str().unwrap()).unwrap_err().to_string();
    assert!(e.contains("broken.toml") && e.contains("line"), "{e}");
    let w = builtin_world("val-loop").unwrap();
    let e = resolve_trajectory("round-and-round", &w, 0).unwrap_err().to_string();
    assert!(e.contains("round-and-round"), "{e}");
    std::fs::remove_dir_all(&dir).ok();
}

#[test]
fn shipped_world_files_are_the_built_in_worlds() {
    for name in oislam::sim::BUILTIN_WORLDS {
        let path = std::path::Path::new(env!("CARGO_MANIFEST_DIR")).join("src/sim/worlds").join(format!("{name}.toml"));
        let file = oislam::sim::World::load(&path).unwrap_or_else(|e| panic!("{e}"));
        assert_eq!(
            file,
            builtin_world(name).unwrap(),
            "{name}: regenerate with `oislam world export {name} --out {}`",
            path.display()
        );
    }
}
