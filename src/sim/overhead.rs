//! What a camera 60 m above the harbour sees: an RGB image with water texture, sun shadows and
//! relief displacement (things stand out from the nadir by `h / (H - h)`), and its class mask.
//! Vessels appear where they were when the image was taken.

use super::world::{ObjectClass, World, WorldObject};
use crate::geometry::Point2;
use crate::overhead::{ImageGrid, MaskClass, ReliefDisplacement};
use crate::raster::fill_polygon;
use image::{Rgb, RgbImage};

#[derive(Debug, Clone, Copy, PartialEq)]
pub struct CameraModel {
    pub altitude_m: f64,
    /// Metres per pixel on the water surface.
    pub resolution_m: f64,
    /// Direction the sun shines from (clockwise from north) and its elevation, degrees.
    pub sun_azimuth_deg: f64,
    pub sun_elevation_deg: f64,
    /// Seed of the texture.
    pub seed: u64,
    /// Water ripples, grain and surface noise (off for diagrams, which then compress well).
    pub texture: bool,
}

impl Default for CameraModel {
    fn default() -> Self {
        Self {
            altitude_m: 60.0,
            resolution_m: 0.1,
            sun_azimuth_deg: 150.0,
            sun_elevation_deg: 50.0,
            seed: 0,
            texture: true,
        }
    }
}

/// The rendered image, its mask, and where they lie.
pub struct OverheadImage {
    pub rgb: RgbImage,
    pub mask: RgbImage,
    pub grid: ImageGrid,
}

/// A cheap deterministic hash noise in [0, 1).
fn hash_noise(x: u32, y: u32, seed: u64) -> f64 {
    let mut h = (x as u64).wrapping_mul(0x9E37_79B9_7F4A_7C15) ^ (y as u64).wrapping_mul(0xC2B2_AE3D_27D4_EB4F) ^ seed;
    h ^= h >> 31;
    h = h.wrapping_mul(0xBF58_476D_1CE4_E5B9);
    h ^= h >> 29;
    (h >> 11) as f64 / (1u64 << 53) as f64
}

/// The NED bounding box of the world's extent.
pub fn extent_ned(world: &World) -> (Point2, Point2) {
    let e = world.extent;
    let corners = [e.min, Point2::new(e.max.x, e.min.y), e.max, Point2::new(e.min.x, e.max.y)];
    let ned: Vec<Point2> = corners.iter().map(|c| world.georef.local_to_ned(*c)).collect();
    let lo = ned.iter().fold(Point2::new(f64::INFINITY, f64::INFINITY), |a, p| Point2::new(a.x.min(p.x), a.y.min(p.y)));
    let hi = ned
        .iter()
        .fold(Point2::new(f64::NEG_INFINITY, f64::NEG_INFINITY), |a, p| Point2::new(a.x.max(p.x), a.y.max(p.y)));
    (lo, hi)
}

fn colour_of(o: &WorldObject) -> [f64; 3] {
    match (o.class, o.kind.as_str()) {
        (ObjectClass::Vessel, "ship") => [150.0, 40.0, 35.0],
        (ObjectClass::Vessel, _) => [235.0, 235.0, 240.0],
        (_, "seawall" | "quay") => [125.0, 122.0, 112.0],
        (_, "breakwater") => [140.0, 132.0, 118.0],
        (_, "finger-dock") => [175.0, 165.0, 140.0],
        _ => [160.0, 140.0, 110.0],
    }
}

/// The freeboard the simulated harbour's map states for its structures: what a surveyor would
/// write for floating docks and fixed piers of about 1.2-2 m (the worlds' decks).
pub const STATED_TOP_HEIGHT_M: f64 = 1.5;

/// How the simulated camera took the image, as a map file states it: its altitude, the point
/// under it (the centre of the image) and the structures' stated freeboard.
pub fn relief_of(world: &World, camera: &CameraModel) -> ReliefDisplacement {
    let (lo, hi) = extent_ned(world);
    ReliefDisplacement {
        camera_altitude_m: camera.altitude_m,
        nadir_north_m: (lo.x + hi.x) / 2.0,
        nadir_east_m: (lo.y + hi.y) / 2.0,
        height_m: STATED_TOP_HEIGHT_M,
    }
}

/// Outlines painted between the waterline and the top of an object.
const SWEEP_STEPS: usize = 4;

pub fn render_overhead(world: &World, camera: &CameraModel) -> OverheadImage {
    let (lo, hi) = extent_ned(world);
    let grid = ImageGrid::covering(lo, hi, camera.resolution_m);
    let (w, h) = (grid.width, grid.height);
    let nadir = Point2::new((lo.x + hi.x) / 2.0, (lo.y + hi.y) / 2.0);
    let mut rgb = RgbImage::new(w, h);
    let mut mask = RgbImage::from_pixel(w, h, Rgb(MaskClass::Water.rgb()));
    // Water: a deep green-blue with ripples and grain.
    for (x, y, p) in rgb.enumerate_pixels_mut() {
        let v = if camera.texture {
            let ripple = ((x as f64 * 0.21 + y as f64 * 0.07).sin() + (x as f64 * 0.05 - y as f64 * 0.17).sin()) * 4.0;
            ripple + (hash_noise(x, y, camera.seed) - 0.5) * 10.0
        } else {
            0.0
        };
        *p = Rgb([
            (28.0 + v).clamp(0.0, 255.0) as u8,
            (68.0 + v).clamp(0.0, 255.0) as u8,
            (82.0 + v).clamp(0.0, 255.0) as u8,
        ]);
    }
    let visible: Vec<&WorldObject> = world.objects.iter().filter(|o| o.in_overhead_image()).collect();
    let sun = Point2::new(1.0, 0.0).rotate(camera.sun_azimuth_deg.to_radians());
    let shadow_len = 1.0 / camera.sun_elevation_deg.to_radians().tan();
    let to_pixels = |o: &WorldObject, shift: Point2, lift: f64| -> Vec<Vec<(f64, f64)>> {
        // Relief displacement of a top at height `lift` seen from `altitude_m`.
        let k = camera.altitude_m / (camera.altitude_m - lift.min(camera.altitude_m * 0.5));
        o.above_water
            .iter()
            .map(|s| {
                s.to_polygon(24)
                    .vertices
                    .iter()
                    .map(|v| {
                        let ned = world.georef.local_to_ned(*v);
                        let ned = (nadir + (ned - nadir).scale(k)) + shift;
                        grid.ned_to_pixel(ned)
                    })
                    .collect()
            })
            .collect()
    };
    // Shadows on the water first, then the objects over them (lowest first).
    for o in &visible {
        let shift = sun.scale(-o.height_m * shadow_len);
        for poly in to_pixels(o, shift, 0.0) {
            fill_polygon(&poly, w, h, |x, y| {
                let p = rgb.get_pixel_mut(x, y);
                *p = Rgb(p.0.map(|c| (c as f64 * 0.55) as u8));
            });
        }
    }
    let mut order: Vec<&&WorldObject> = visible.iter().collect();
    order.sort_by(|a, b| a.height_m.total_cmp(&b.height_m));
    for o in order {
        let base = colour_of(o);
        let class = if o.class == ObjectClass::Vessel { MaskClass::Vessel } else { MaskClass::Structure };
        // The camera sees the top displaced by its height and, between it and the waterline,
        // the faces turned towards the nadir: the sweep of the outline from lift 0 to the top.
        let sweep =
            (0..=SWEEP_STEPS).flat_map(|i| to_pixels(o, Point2::default(), o.height_m * i as f64 / SWEEP_STEPS as f64));
        for poly in sweep {
            fill_polygon(&poly, w, h, |x, y| {
                let n = if camera.texture { (hash_noise(x, y, camera.seed ^ 0x55) - 0.5) * 18.0 } else { 0.0 };
                rgb.put_pixel(x, y, Rgb(base.map(|c| (c + n).clamp(0.0, 255.0) as u8)));
                mask.put_pixel(x, y, Rgb(class.rgb()));
            });
        }
    }
    OverheadImage { rgb, mask, grid }
}
