//! The Oculus codec against real sonar bytes (`shared/data/oculus/`, from liboculus).

mod common;

use oislam::sonar::protocol::{Layout, Message, SimplePing, msg_id};
use oislam::sonar::{Framer, PolarImage, bearing_table};

fn frames(bytes: &[u8]) -> Vec<Vec<u8>> {
    let mut f = Framer::new();
    f.push(bytes);
    let mut out = Vec::new();
    while let Some(fr) = f.next_frame().expect("clean stream") {
        out.push(fr);
    }
    assert_eq!(f.pending(), 0);
    out
}

#[test]
fn one_ping_decodes_with_the_documented_fields() {
    let Some(path) = common::shared_data("oculus/one_ping_8bit.raw") else { return };
    let bytes = std::fs::read(path).unwrap();
    let fr = frames(&bytes);
    assert_eq!(fr.len(), 1);
    let Message::SimplePing(p) = Message::decode(&fr[0]).unwrap() else { panic!("not a ping") };
    assert_eq!(p.header.src_device_id, 7892);
    assert_eq!(p.header.dst_device_id, 0);
    assert_eq!(p.header.msg_id, msg_id::SIMPLE_PING_RESULT);
    assert_eq!(p.header.msg_version, 0);
    assert_eq!(p.header.payload_size, 182_000);
    assert_eq!(p.layout, Layout::V1);
    assert_eq!(p.fire.master_mode, 2);
    assert_eq!(p.fire.flags, 0x19);
    assert_eq!(p.fire.range, 2.0);
    assert_eq!(p.fire.gain_percent, 50.0);
    assert!((p.fire.speed_of_sound - 1490.658551).abs() < 1e-6);
    assert_eq!(p.fire.salinity, 0.0);
    assert_eq!(p.fire.gamma, 127);
    assert_eq!(p.fire.ping_rate, 195);
    assert_eq!(p.ping_id, 415_323);
    assert_eq!(p.status, 0);
    assert!((p.frequency - 2_098_880.597).abs() < 1e-2);
    assert!((p.speed_of_sound_used - 1490.658551).abs() < 1e-6);
    assert_eq!(p.data_size, 0);
    assert_eq!(p.range_resolution, 0.0028421889710794315);
    assert_eq!((p.n_ranges, p.n_beams), (703, 256));
    assert_eq!(p.image_offset, 2048);
    assert_eq!(p.image_size(), 179_968);
    assert!(p.gains.is_none());
    assert_eq!((p.bearings[0], p.bearings[1], p.bearings[255]), (-3000, -2974, 3000));
    // rangeResolution = c k / 75 MHz with k = 143 (reference 5.5).
    assert!((p.speed_of_sound_used * 143.0 / 75e6 - p.range_resolution).abs() < 1e-12);
    // The device's bearing table formula matches the real one to within one step in two places.
    let model = bearing_table(256, 30.0);
    let off: Vec<i32> = model.iter().zip(&p.bearings).map(|(a, b)| (*a as i32 - *b as i32).abs()).collect();
    assert!(off.iter().all(|&d| d <= 1), "{off:?}");
    assert!(off.iter().filter(|&&d| d == 1).count() <= 2);
    let img = PolarImage::from(&*p);
    assert_eq!(img.intensity.len(), 703 * 256);
}

#[test]
fn re_encoding_a_real_ping_reproduces_its_layout() {
    let Some(path) = common::shared_data("oculus/one_ping_8bit.raw") else { return };
    let bytes = std::fs::read(path).unwrap();
    let p = SimplePing::decode(&bytes).unwrap();
    let enc = p.encode();
    assert_eq!(enc.len(), bytes.len());
    // Everything but the filler between the bearings and imageOffset is identical.
    let bearings_end = 122 + 2 * 256;
    assert_eq!(&enc[..bearings_end], &bytes[..bearings_end]);
    assert_eq!(&enc[2048..], &bytes[2048..]);
    assert_eq!(SimplePing::decode(&enc).unwrap(), p);
}

#[test]
fn three_pings_frame_in_order_even_when_split_oddly() {
    let Some(path) = common::shared_data("oculus/three_pings_8bit.raw") else { return };
    let bytes = std::fs::read(path).unwrap();
    let mut f = Framer::new();
    let mut ids = Vec::new();
    for chunk in bytes.chunks(1_337) {
        f.push(chunk);
        while let Some(fr) = f.next_frame().unwrap() {
            ids.push(SimplePing::decode(&fr).unwrap().ping_id);
        }
    }
    assert_eq!(ids, vec![415_323, 415_324, 415_325]);
}

#[test]
fn a_corrupted_stream_resynchronises_and_loses_only_the_damaged_ping() {
    let Some(path) = common::shared_data("oculus/three_pings_8bit.raw") else { return };
    let mut bytes = std::fs::read(path).unwrap();
    // Cut 100 bytes out of the middle of the first ping and prepend garbage.
    bytes.drain(50_000..50_100);
    let mut stream = vec![0x53, 0x00, 0xFF, 0x4F];
    stream.extend(bytes);
    let mut f = Framer::new();
    f.push(&stream);
    let mut good = Vec::new();
    let mut errors = 0;
    loop {
        match f.next_frame() {
            Ok(Some(fr)) => match SimplePing::decode(&fr) {
                Ok(p) => good.push(p.ping_id),
                Err(_) => errors += 1,
            },
            Ok(None) => break,
            Err(_) => errors += 1,
        }
    }
    assert!(errors >= 1);
    assert!(good.contains(&415_325), "{good:?}");
}

/// Every ping of every real capture renders both pictures, and every path from range and
/// bearing to a cell stays inside the image (a real 703-row ping once asked for row 703).
#[test]
fn every_real_ping_renders_both_pictures_and_runs_the_front_end() {
    use oislam::eval::pictures::{ping_fan_picture, ping_polar_picture};
    use oislam::slam::cfar::{Cfar, CfarConfig};
    use oislam::slam::projection::{ProjectionConfig, Projector};
    let Some(dir) = common::shared_data("oculus") else { return };
    let mut pings = 0;
    for entry in std::fs::read_dir(dir).unwrap() {
        let path = entry.unwrap().path();
        if path.extension().is_none_or(|e| e != "raw") {
            continue;
        }
        for fr in frames(&std::fs::read(&path).unwrap()) {
            let Ok(ping) = SimplePing::decode(&fr) else { continue };
            let img = PolarImage::from(&ping);
            assert!(img.is_well_formed(), "{}", path.display());
            let polar = ping_polar_picture(&img);
            assert_eq!((polar.width(), polar.height()), (img.n_beams as u32, img.n_ranges as u32));
            for width in [64, 255, 256, 640, 1001] {
                let fan = ping_fan_picture(&img, width);
                assert_eq!(fan.width(), width);
                assert!(fan.pixels().any(|p| p.0 != [0, 0, 0]), "{}: an empty fan", path.display());
            }
            let detections = Cfar::new(CfarConfig::default()).detect(&img);
            assert!(detections.iter().all(|&(r, b)| r < img.n_ranges && b < img.n_beams));
            let points = Projector::new(ProjectionConfig::default()).points(&img, &detections);
            assert!(points.iter().all(|p| p.norm() <= img.max_range() + 1.0));
            pings += 1;
        }
    }
    assert!(pings >= 4, "the captures hold four pings, decoded {pings}");
}
