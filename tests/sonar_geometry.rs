//! The synthetic sonar's geometry: walls at known ranges and bearings, pilings under decks,
//! occlusion behind hulls.

use oislam::geometry::{Circle, Point2, Polygon, Pose2, Shape};
use oislam::overhead::Georeference;
use oislam::sim::overhead::{CameraModel, render_overhead};
use oislam::sim::sonar::{AcousticScene, PingGeometry, SonarModel, SonarSynthesizer};
use oislam::sim::world::{Extent, ObjectClass, Seafloor, World, WorldObject};
use oislam::sonar::PolarImage;
use oislam::sonar::protocol::FireConfig;
use rand::SeedableRng;
use rand_chacha::ChaCha8Rng;

fn world(objects: Vec<WorldObject>) -> World {
    World {
        format: "oislam-world".into(),
        version: 1,
        name: "test".into(),
        based_on: None,
        description: String::new(),
        georef: Georeference { latitude_deg: 40.0, longitude_deg: -74.0, x_axis_heading_deg: 0.0 },
        extent: Extent { min: Point2::new(-40.0, -40.0), max: Point2::new(40.0, 40.0) },
        seafloor: Seafloor::Flat { depth_m: 8.0 },
        objects,
    }
}

fn structure(id: &str, above: Vec<Shape>, under: Vec<Shape>, draft: Option<f64>) -> WorldObject {
    WorldObject::structure(id.into(), "test", 1.5, above, under, draft)
}

fn rect(x0: f64, y0: f64, x1: f64, y1: f64) -> Shape {
    Shape::Polygon(Polygon::from_corners(x0, y0, x1, y1))
}

fn ping(w: &World, pose: Pose2, beams_512: bool) -> PolarImage {
    let model = SonarModel::default();
    let scene = AcousticScene::of_mission(w, &model);
    let mut fire = FireConfig { range: 30.0, ..FireConfig::default() };
    if !beams_512 {
        fire.flags &= !oislam::sonar::protocol::flags::BEAMS_512;
    }
    let g = PingGeometry { pose, depth_m: 2.0, tilt_deg: 10.0 };
    SonarSynthesizer::new(model, fire, 1500.0).synthesize(&scene, &g, &mut ChaCha8Rng::seed_from_u64(7))
}

/// Mean intensity over rows whose range lies in [r0, r1) and beams whose bearing lies in [b0, b1).
fn mean(img: &PolarImage, r0: f64, r1: f64, b0: f64, b1: f64) -> f64 {
    let (mut s, mut n) = (0.0, 0);
    for row in 0..img.n_ranges {
        let r = img.range_of_row(row);
        if r < r0 || r >= r1 {
            continue;
        }
        for (beam, &b) in img.bearings.iter().enumerate() {
            if b >= b0.to_radians() && b < b1.to_radians() {
                s += img.at(row, beam) as f64;
                n += 1;
            }
        }
    }
    s / n.max(1) as f64
}

#[test]
fn a_wall_lights_the_rows_and_beams_of_its_range_and_bearing() {
    // A wall across the boresight 12 m ahead, spanning bearings of about +-20 deg.
    let w = world(vec![structure("wall", vec![], vec![rect(12.0, -4.4, 13.0, 4.4)], None)]);
    let img = ping(&w, Pose2::new(0.0, 0.0, 0.0), true);
    let on = mean(&img, 11.9, 12.6, -15.0, 15.0);
    let before = mean(&img, 6.0, 11.0, -15.0, 15.0);
    let beside = mean(&img, 11.9, 12.6, 30.0, 60.0);
    assert!(on > 120.0, "wall echo {on}");
    assert!(on > 3.0 * before && on > 3.0 * beside, "on {on} before {before} beside {beside}");
    // Behind a wall that reaches the seafloor there is only the acoustic shadow.
    let behind = mean(&img, 18.0, 28.0, -12.0, 12.0);
    let open = mean(&img, 18.0, 28.0, 35.0, 60.0);
    assert!(behind < 0.6 * open, "shadow {behind} vs open seafloor {open}");
}

#[test]
fn a_wall_to_starboard_appears_at_positive_bearings() {
    // A wall at bearing +40 deg, 15 m away (x north, y east: east of north is starboard).
    let c = Point2::new(15.0 * 40f64.to_radians().cos(), 15.0 * 40f64.to_radians().sin());
    let w = world(vec![structure("p", vec![], vec![Shape::Circle(Circle { center: c, radius: 0.6 })], None)]);
    let img = ping(&w, Pose2::new(0.0, 0.0, 0.0), false);
    let mut best = (0, 0, 0u8);
    for row in 0..img.n_ranges {
        for beam in 0..img.n_beams {
            if img.at(row, beam) > best.2 {
                best = (row, beam, img.at(row, beam));
            }
        }
    }
    let (r, b) = (img.range_of_row(best.0), img.bearings[best.1].to_degrees());
    assert!((r - 14.4).abs() < 0.8, "range {r}");
    assert!((b - 40.0).abs() < 2.5, "bearing {b}");
}

#[test]
fn pilings_under_a_deck_are_heard_while_the_deck_is_seen_overhead() {
    let deck = rect(10.0, -6.0, 14.0, 6.0);
    let piles: Vec<Shape> = (0..5)
        .map(|i| Shape::Circle(Circle { center: Point2::new(12.0, -4.0 + 2.0 * i as f64), radius: 0.25 }))
        .collect();
    let w = world(vec![structure("pier", vec![deck], piles, None)]);
    let img = ping(&w, Pose2::new(0.0, 0.0, 0.0), true);
    assert!(mean(&img, 11.5, 12.2, -20.0, 20.0) > 2.0 * mean(&img, 5.0, 10.0, -20.0, 20.0));
    // The deck's near edge at 10 m reflects nothing: it is above water.
    let deck_edge = mean(&img, 9.8, 10.3, -25.0, 25.0);
    let open = mean(&img, 9.8, 10.3, 40.0, 60.0);
    assert!(deck_edge < 2.0 * open + 5.0, "deck edge {deck_edge} open {open}");
    // Overhead, the deck (not the pilings) is structure in the mask.
    let ov = render_overhead(&w, &CameraModel { resolution_m: 0.1, ..CameraModel::default() });
    let (c, r) = ov.grid.ned_to_pixel(Point2::new(12.0, -1.0));
    assert_eq!(ov.mask.get_pixel(c as u32, r as u32).0, [255, 255, 255]);
    let (c, r) = ov.grid.ned_to_pixel(Point2::new(8.0, -1.0));
    assert_eq!(ov.mask.get_pixel(c as u32, r as u32).0, [0, 0, 255]);
}

#[test]
fn a_hull_hides_the_piling_behind_it() {
    // A ship (5 m draft) between the sonar (2 m deep) and a piling: the straight paths to all
    // but the piling's foot pass through the hull.
    let hull = Shape::Polygon(Polygon::rectangle(Point2::new(10.0, 0.0), 3.0, 8.0, 0.0));
    let pile = Shape::Circle(Circle { center: Point2::new(16.0, 0.0), radius: 0.3 });
    let boat = WorldObject {
        class: ObjectClass::Vessel,
        draft_m: Some(5.0),
        in_overhead_image: Some(true),
        in_mission: Some(true),
        ..structure("boat", vec![], vec![hull], None)
    };
    let alone = world(vec![structure("pile", vec![], vec![pile.clone()], None)]);
    let hidden = world(vec![boat, structure("pile", vec![], vec![pile], None)]);
    let seen = mean(&ping(&alone, Pose2::IDENTITY, true), 15.6, 16.4, -1.0, 1.0);
    let behind = mean(&ping(&hidden, Pose2::IDENTITY, true), 15.6, 16.4, -1.0, 1.0);
    assert!(seen > 100.0, "piling alone {seen}");
    assert!(behind < 0.5 * seen, "piling behind the hull {behind} vs alone {seen}");
}

#[test]
fn the_seafloor_appears_beyond_where_the_vertical_beam_reaches_it() {
    let img = ping(&world(vec![]), Pose2::IDENTITY, true);
    // Sonar 2 m deep over 8 m of water, tilted 10 deg down with a 20 deg aperture: the lower
    // -3 dB edge (20 deg down) meets the floor at 6 / tan 20 = 16.5 m.
    let near = mean(&img, 3.0, 8.0, -30.0, 30.0);
    let far = mean(&img, 18.0, 26.0, -30.0, 30.0);
    assert!(far > 2.0 * near, "near {near} far {far}");
}

mod any_ping_shape {
    //! Every path from (range, bearing) to a cell, for pings of any shape a sonar (or a damaged
    //! recording) might send: the pictures, CFAR, projection and the candidate image's carving.
    use oislam::eval::pictures::{ping_fan_picture, ping_polar_picture};
    use oislam::geometry::{Point2, Pose2};
    use oislam::overhead::Georeference;
    use oislam::overhead::MaskClass;
    use oislam::overhead::candidate::carve;
    use oislam::overhead::mask::{MaskBuilder, PixelTransform};
    use oislam::slam::cfar::{Cfar, CfarConfig};
    use oislam::slam::projection::{ProjectionConfig, Projector};
    use oislam::sonar::PolarImage;
    use proptest::prelude::*;

    fn ping() -> impl Strategy<Value = PolarImage> {
        (1usize..760, 1usize..300, 1e-3f64..0.25, -89.0f64..89.0, 0.0f64..178.0, any::<u64>(), any::<bool>()).prop_map(
            |(rows, beams, res, first_deg, span_deg, seed, ragged)| {
                let (first, span) = (first_deg.to_radians(), span_deg.to_radians());
                let bearings = (0..beams).map(|b| first + span * b as f64 / (beams.max(2) - 1) as f64).collect();
                let mut x = seed | 1;
                let mut intensity: Vec<u8> = (0..rows * beams)
                    .map(|_| {
                        x ^= x << 13;
                        x ^= x >> 7;
                        x ^= x << 17;
                        (x >> 56) as u8
                    })
                    .collect();
                if ragged {
                    // A truncated image: the header promises more than the bytes hold.
                    intensity.truncate(intensity.len() / 2);
                }
                PolarImage { n_ranges: rows, n_beams: beams, range_resolution: res, bearings, intensity }
            },
        )
    }

    proptest! {
        #![proptest_config(ProptestConfig { cases: 96, ..ProptestConfig::default() })]

        #[test]
        fn no_lookup_leaves_the_image(img in ping(), width in 8u32..300) {
            let polar = ping_polar_picture(&img);
            prop_assert_eq!((polar.width(), polar.height()), (img.n_beams as u32, img.n_ranges as u32));
            prop_assert_eq!(ping_fan_picture(&img, width).width(), width);
            // The far edge: the last row's outer boundary, approached from below.
            let far = img.max_range() * (1.0 - f64::EPSILON);
            for b in &img.bearings {
                if let Some((row, beam)) = img.cell_of(far, *b) {
                    prop_assert!(row < img.n_ranges && beam < img.n_beams);
                }
            }
            let detections = Cfar::new(CfarConfig::default()).detect(&img);
            prop_assert!(detections.iter().all(|&(r, b)| r < img.n_ranges && b < img.n_beams));
            let points = Projector::new(ProjectionConfig::default()).points(&img, &detections);
            let fan = img.fan();
            if fan.is_valid() {
                let georef = Georeference { latitude_deg: 40.0, longitude_deg: -74.0, x_axis_heading_deg: 0.0 };
                let t = PixelTransform {
                    origin: Point2::new(100.0, -100.0),
                    column_step: Point2::new(0.0, 1.0),
                    row_step: Point2::new(-1.0, 0.0),
                };
                let mut b = MaskBuilder::new(georef, t, 200, 200);
                for r in 0..200 {
                    b.push_row((0..200).map(move |c| if (r + c) % 7 == 0 { MaskClass::Structure } else { MaskClass::Water }));
                }
                let c = carve(&b.finish(), Pose2::new(0.0, 0.0, 0.3), fan, &points);
                prop_assert!(c.cfar.iter().filter(|&&v| v == 1).count() <= points.len());
            }
        }
    }
}
