//! Property-based fuzzing of every parser of outside input: arbitrary bytes in any chunking
//! never panic, never loop, and valid data survives garbage around it.

use oislam::record::{RecordDecoder, RecordWriter, Stream};
use oislam::sonar::Framer;
use oislam::sonar::protocol::{FireConfig, Layout, Message, SimpleFire, StatusMessage};
use proptest::prelude::*;
use std::path::Path;

fn drain_framer(f: &mut Framer) -> Vec<Vec<u8>> {
    let mut out = Vec::new();
    // Each call consumes bytes or returns None, so this terminates.
    for _ in 0..100_000 {
        match f.next_frame() {
            Ok(Some(fr)) => out.push(fr),
            Ok(None) => break,
            Err(_) => {}
        }
    }
    out
}

proptest! {
    #![proptest_config(ProptestConfig { cases: 512, ..ProptestConfig::default() })]

    #[test]
    fn oculus_framing_and_decoding_never_panic(bytes in proptest::collection::vec(any::<u8>(), 0..4096), split in 1usize..300) {
        let mut f = Framer::new();
        for chunk in bytes.chunks(split) {
            f.push(chunk);
            for frame in drain_framer(&mut f) {
                let _ = Message::decode(&frame);
            }
        }
        let _ = Message::decode(&bytes);
        let _ = StatusMessage::decode(&bytes);
        let _ = SimpleFire::decode(&bytes);
    }

    #[test]
    fn oculus_messages_survive_surrounding_garbage(pre in proptest::collection::vec(any::<u8>(), 0..200), post in proptest::collection::vec(any::<u8>(), 0..200), range in 1.0f64..120.0) {
        let fire = SimpleFire::new(FireConfig { range, ..FireConfig::default() }, Layout::V2, 0).encode();
        let mut stream = pre.clone();
        stream.extend(&fire);
        stream.extend(&post);
        let mut f = Framer::new();
        f.push(&stream);
        let frames = drain_framer(&mut f);
        // Garbage may contain a fake header that swallows the fire; then nothing else matters.
        let found = frames.iter().any(|fr| matches!(Message::decode(fr), Ok(Message::SimpleFire(s)) if s.config.range == range));
        let fake_header = pre.windows(2).any(|w| w == [0x53, 0x4F]);
        prop_assert!(found || fake_header);
    }

    #[test]
    fn recording_decoder_never_panics(bytes in proptest::collection::vec(any::<u8>(), 0..4096), split in 1usize..300, keep_header in any::<bool>()) {
        let mut input = Vec::new();
        if keep_header {
            let mut w = RecordWriter::new(&mut input, "fuzz", 0, serde_json::Map::new()).unwrap();
            w.write(Stream::Mavlink, 1, b"abc").unwrap();
        }
        input.extend(&bytes);
        let mut d = RecordDecoder::new("fuzz");
        'outer: for chunk in input.chunks(split) {
            d.push(chunk);
            for _ in 0..10_000 {
                match d.next_record() {
                    Ok(Some(_)) => {}
                    Ok(None) => break,
                    Err(_) => break 'outer,
                }
            }
        }
    }

    #[test]
    fn mavlink_intake_never_panics_and_finds_frames_in_garbage(pre in proptest::collection::vec(any::<u8>(), 0..300), split in 1usize..64, yaw in -3.0f64..3.0) {
        use oislam::autopilot::intake::{MavlinkFramer, sample_of};
        use oislam::autopilot::{AttitudeSample, MavlinkEncoder, TelemetrySample};
        let sample = TelemetrySample::Attitude(AttitudeSample { time_boot_s: 1.0, roll: 0.0, pitch: 0.0, yaw, roll_rate: 0.0, pitch_rate: 0.0, yaw_rate: 0.0 });
        let mut stream = pre.clone();
        stream.extend(MavlinkEncoder::new().encode(&sample));
        stream.extend(&pre);
        let mut f = MavlinkFramer::new();
        let mut found = false;
        for chunk in stream.chunks(split) {
            f.push(chunk);
            while let Some((_, m)) = f.next_message() {
                if let Some(TelemetrySample::Attitude(a)) = sample_of(&m) {
                    found |= (a.yaw - yaw).abs() < 1e-6;
                }
            }
        }
        // Garbage may hold a frame start that swallows the real frame; then one byte is lost
        // per retry and the frame is found after it all the same.
        prop_assert!(found);
    }

    #[test]
    fn lying_pings_pass_through_detection_projection_and_pictures(beams in 0usize..4, rows in 0usize..80, res in prop_oneof![Just(0.0), Just(f64::NAN), Just(f64::INFINITY), 0.001f64..1.0], fill in any::<u8>()) {
        use oislam::slam::cfar::{Cfar, CfarConfig};
        use oislam::slam::projection::{ProjectionConfig, Projector};
        use oislam::sonar::PolarImage;
        let img = PolarImage { n_ranges: rows, n_beams: beams, range_resolution: res, bearings: vec![0.1; beams], intensity: vec![fill; rows * beams] };
        let det = Cfar::new(CfarConfig { intensity_gate: 0, ..CfarConfig::default() }).detect(&img);
        let _ = Projector::new(ProjectionConfig::default()).project(&img, &det);
        let _ = oislam::eval::pictures::ping_fan_picture(&img, 64);
        let _ = oislam::eval::pictures::ping_polar_picture(&img);
    }

    #[test]
    fn tlog_reader_never_panics(bytes in proptest::collection::vec(any::<u8>(), 0..2048), split in 1usize..100) {
        let mut t = oislam::record::import::TlogReader::default();
        for chunk in bytes.chunks(split) {
            t.push(chunk);
            for _ in 0..10_000 {
                if t.next_entry().is_none() {
                    break;
                }
            }
        }
    }

    #[test]
    fn trajectory_and_pose_graph_parsers_never_panic(text in "\\PC{0,300}") {
        let _ = oislam::eval::metrics::Trajectory::parse_tum(&text, "fuzz.tum");
        let _ = oislam::slam::g2o::parse(&text, "fuzz.g2o");
    }

    #[test]
    fn world_parser_never_panics(text in "\\PC{0,400}") {
        let _ = oislam::sim::World::parse(&text, Path::new("fuzz.toml"));
    }

    #[test]
    fn world_parser_survives_mutated_worlds(pos in 0usize..13_000, byte in any::<u8>()) {
        let mut text = oislam::sim::builtin_world("val-loop").unwrap().to_toml().into_bytes();
        let p = pos % text.len();
        text[p] = byte;
        if let Ok(t) = String::from_utf8(text) {
            let _ = oislam::sim::World::parse(&t, Path::new("mutated.toml"));
        }
    }
}
