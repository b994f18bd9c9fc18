//! Pictures of worlds and pings.

use crate::geometry::Point2;
use crate::raster::{draw_dot, draw_line, draw_outline};
use crate::sim::World;
use crate::sim::overhead::{CameraModel, render_overhead};
use crate::sonar::PolarImage;
use image::codecs::png::{CompressionType, FilterType, PngEncoder};
use image::{ImageEncoder, Rgb, RgbImage};
use std::path::Path;

/// The overhead view (dimmed) with every underwater outline present in the mission drawn on
/// top (yellow: structure, orange: vessels; vessels absent from the mission in grey) and,
/// optionally, a route in local metres (magenta).
pub fn world_picture(world: &World, resolution_m: f64, route: Option<&[Point2]>) -> RgbImage {
    let camera = CameraModel { resolution_m, texture: false, ..CameraModel::default() };
    let ov = render_overhead(world, &camera);
    let mut img = ov.rgb;
    for p in img.pixels_mut() {
        *p = Rgb(p.0.map(|c| (c as f64 * 0.7) as u8));
    }
    let px = |v: Point2| ov.grid.ned_to_pixel(world.georef.local_to_ned(v));
    for o in &world.objects {
        let colour = match (o.class, o.in_mission()) {
            (_, false) => [150, 150, 150],
            (crate::sim::world::ObjectClass::Structure, true) => [255, 220, 0],
            (crate::sim::world::ObjectClass::Vessel, true) => [255, 120, 0],
        };
        for s in &o.underwater {
            let pts: Vec<(f64, f64)> = s.to_polygon(16).vertices.iter().map(|v| px(*v)).collect();
            draw_outline(&mut img, &pts, colour);
        }
    }
    if let Some(route) = route {
        for w in route.windows(2) {
            draw_line(&mut img, px(w[0]), px(w[1]), [255, 0, 255]);
        }
        if let Some(first) = route.first() {
            draw_dot(&mut img, px(*first), 3, [0, 255, 0]);
        }
    }
    img
}

/// The polar image as the sonar sends it: beams left to right, range upwards.
pub fn ping_polar_picture(p: &PolarImage) -> RgbImage {
    let mut img = RgbImage::new(p.n_beams as u32, p.n_ranges as u32);
    for r in 0..p.n_ranges {
        for b in 0..p.n_beams {
            let v = p.at(r, b);
            img.put_pixel(b as u32, (p.n_ranges - 1 - r) as u32, Rgb(copper(v)));
        }
    }
    img
}

/// The fan in Cartesian sonar coordinates: forward up, starboard right, `width` pixels wide.
pub fn ping_fan_picture(p: &PolarImage, width: u32) -> RgbImage {
    let max_r = p.max_range();
    let (Some(&first), Some(&last)) = (p.bearings.first(), p.bearings.last()) else {
        return RgbImage::new(width, 1);
    };
    let half = first.abs().max(last.abs());
    if !(max_r.is_finite() && max_r > 0.0 && half > 0.0) {
        return RgbImage::new(width, 1);
    }
    let half_width = max_r * half.sin();
    // Narrow fans would make a very tall picture: at most four times as tall as wide.
    let scale = (width as f64 / (2.0 * half_width)).min(4.0 * width as f64 / max_r);
    let height = (max_r * scale).ceil() as u32 + 1;
    let mut img = RgbImage::from_pixel(width, height, Rgb([0, 0, 0]));
    for y in 0..height {
        for x in 0..width {
            let fwd = (height - 1 - y) as f64 / scale;
            let stb = (x as f64 - width as f64 / 2.0) / scale;
            let (r, b) = (fwd.hypot(stb), stb.atan2(fwd));
            if let Some((row, beam)) = p.cell_of(r, b) {
                img.put_pixel(x, y, Rgb(copper(p.at(row, beam))));
            }
        }
    }
    img
}

/// Writes a picture as a PNG, compressed as tightly as the encoder can.
pub fn save_png(img: &RgbImage, path: &Path) -> image::ImageResult<()> {
    let file = std::io::BufWriter::new(std::fs::File::create(path)?);
    PngEncoder::new_with_quality(file, CompressionType::Best, FilterType::Adaptive).write_image(
        img.as_raw(),
        img.width(),
        img.height(),
        image::ExtendedColorType::Rgb8,
    )
}

/// A copper-like colour map for 8-bit intensities.
fn copper(v: u8) -> [u8; 3] {
    let t = v as f64 / 255.0;
    [(255.0 * (1.25 * t).min(1.0)) as u8, (255.0 * 0.7812 * t) as u8, (255.0 * 0.4975 * t) as u8]
}

/// A trajectory to draw in the overlay, with its colour.
pub struct Track<'a> {
    pub trajectory: &'a crate::eval::metrics::Trajectory,
    pub colour: [u8; 3],
}

/// The paper's Fig. 6: the overhead image with the ground truth and estimated trajectories,
/// the sonar map, factor lines (loop closures, overhead-image factors) and a 10 m scale bar
/// (bottom left, white). Everything is in the map frame (NED metres from the georeference).
pub fn overlay_picture(
    world: &World,
    resolution_m: f64,
    truth: &crate::eval::metrics::Trajectory,
    tracks: &[Track],
    map: &[Point2],
    lines: &[(Point2, Point2, [u8; 3])],
) -> RgbImage {
    let camera = CameraModel { resolution_m, texture: false, ..CameraModel::default() };
    let ov = render_overhead(world, &camera);
    let mut img = ov.rgb;
    for p in img.pixels_mut() {
        *p = Rgb(p.0.map(|c| (c as f64 * 0.55) as u8));
    }
    let px = |ned: Point2| ov.grid.ned_to_pixel(ned);
    for p in map {
        draw_dot(&mut img, px(*p), 0, [90, 220, 255]);
    }
    for (a, b, colour) in lines {
        draw_line(&mut img, px(*a), px(*b), *colour);
        draw_dot(&mut img, px(*a), 1, *colour);
    }
    let polyline = |img: &mut RgbImage, pts: Vec<Point2>, colour: [u8; 3]| {
        for w in pts.windows(2) {
            draw_line(img, px(w[0]), px(w[1]), colour);
        }
    };
    polyline(&mut img, truth.poses.iter().map(|p| p.translation()).collect(), [60, 255, 60]);
    for t in tracks {
        polyline(&mut img, t.trajectory.poses.iter().map(|p| p.translation()).collect(), t.colour);
    }
    let (h, bar) = (img.height() as f64, 10.0 / resolution_m);
    for dy in 0..3 {
        let y = h - 12.0 - dy as f64;
        draw_line(&mut img, (10.0, y), (10.0 + bar, y), [255, 255, 255]);
    }
    for x in [10.0, 10.0 + bar] {
        draw_line(&mut img, (x, h - 18.0), (x, h - 8.0), [255, 255, 255]);
    }
    img
}
