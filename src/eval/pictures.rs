//! Pictures of worlds and pings.

use super::lettering::Lettering;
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

/// What an overlay layer is drawn as.
#[derive(Debug, Clone, PartialEq)]
pub enum Shape {
    /// A polyline (a trajectory).
    Track(Vec<Point2>),
    /// Dots (the sonar map).
    Points(Vec<Point2>),
    /// Segments, each with a dot at its first end (factors: the measured pose to the estimate).
    Segments(Vec<(Point2, Point2)>),
}

/// One layer of the overlay: its name in the legend, its colour and its shape, in the map frame.
#[derive(Debug, Clone, PartialEq)]
pub struct Layer {
    pub name: String,
    pub colour: [u8; 3],
    pub shape: Shape,
}

/// The paper's Fig. 6, saying what it shows: the overhead image (dimmed), the layers drawn over
/// it in order, a title, a legend in words and a scale bar in metres. Drawn as a PNG and, so
/// that a reader can zoom into a pier, as an SVG of the same layers over the same image.
pub struct Overlay {
    pub title: String,
    pub layers: Vec<Layer>,
    background: RgbImage,
    grid: crate::overhead::ImageGrid,
}

/// The scale bar's length, metres.
const SCALE_BAR_M: f64 = 10.0;

impl Overlay {
    /// The world's overhead view at `resolution_m` metres a pixel, no layers yet.
    pub fn new(world: &World, resolution_m: f64, title: impl Into<String>) -> Self {
        let camera = CameraModel { resolution_m, texture: false, ..CameraModel::default() };
        let ov = render_overhead(world, &camera);
        let mut background = ov.rgb;
        for p in background.pixels_mut() {
            *p = Rgb(p.0.map(|c| (c as f64 * 0.55) as u8));
        }
        Overlay { title: title.into(), layers: Vec::new(), background, grid: ov.grid }
    }

    /// Adds a layer on top; an empty one is left out (and out of the legend).
    pub fn layer(&mut self, name: impl Into<String>, colour: [u8; 3], shape: Shape) {
        let empty = match &shape {
            Shape::Track(p) | Shape::Points(p) => p.is_empty(),
            Shape::Segments(s) => s.is_empty(),
        };
        if !empty {
            self.layers.push(Layer { name: name.into(), colour, shape });
        }
    }

    fn px(&self, ned: Point2) -> (f64, f64) {
        self.grid.ned_to_pixel(ned)
    }

    /// The PNG's picture; without `lettering`, the same without words.
    pub fn to_image(&self, lettering: Option<&Lettering>) -> RgbImage {
        let mut img = self.background.clone();
        for layer in &self.layers {
            let c = layer.colour;
            match &layer.shape {
                Shape::Points(points) => points.iter().for_each(|p| draw_dot(&mut img, self.px(*p), 0, c)),
                Shape::Track(points) => {
                    for w in points.windows(2) {
                        draw_line(&mut img, self.px(w[0]), self.px(w[1]), c);
                    }
                }
                // Factors are few and short: two pixels wide with a dot, so that they show.
                Shape::Segments(segments) => {
                    for (a, b) in segments {
                        let (a, b) = (self.px(*a), self.px(*b));
                        draw_line(&mut img, a, b, c);
                        draw_line(&mut img, (a.0 + 1.0, a.1), (b.0 + 1.0, b.1), c);
                        draw_dot(&mut img, a, 2, c);
                    }
                }
            }
        }
        let (h, bar) = (img.height() as f64, SCALE_BAR_M / self.grid.resolution);
        for dy in 0..3 {
            let y = h - 12.0 - dy as f64;
            draw_line(&mut img, (10.0, y), (10.0 + bar, y), [255, 255, 255]);
        }
        for x in [10.0, 10.0 + bar] {
            draw_line(&mut img, (x, h - 18.0), (x, h - 8.0), [255, 255, 255]);
        }
        if let Some(l) = lettering {
            l.draw(
                &mut img,
                &format!("{SCALE_BAR_M:.0} m"),
                (14.0 + bar as f32, h as f32 - 24.0),
                14.0,
                [255, 255, 255],
            );
            self.legend_box(&mut img, l);
        }
        img
    }

    /// The title and the legend, top left, on a dark panel.
    fn legend_box(&self, img: &mut RgbImage, l: &Lettering) {
        let (title_px, entry_px, pad, swatch) = (16.0, 13.0, 6.0, 18.0);
        let rows = self.layers.len() as f32;
        let width = self
            .layers
            .iter()
            .map(|x| swatch + 6.0 + l.width(&x.name, entry_px))
            .fold(l.width(&self.title, title_px), f32::max)
            + 2.0 * pad;
        let height = pad * 2.0 + title_px + 6.0 + rows * (entry_px + 4.0);
        let (w, h) = ((width as u32).min(img.width()), (height as u32).min(img.height()));
        for y in 0..h {
            for x in 0..w {
                let p = img.get_pixel_mut(x + 4, y + 4);
                *p = Rgb(p.0.map(|c| (c as f32 * 0.3) as u8));
            }
        }
        let (x0, mut y) = (4.0 + pad, 4.0 + pad);
        l.draw(img, &self.title, (x0, y), title_px, [255, 255, 255]);
        y += title_px + 6.0;
        for layer in &self.layers {
            let mid = (y + entry_px * 0.55) as f64;
            for dy in [-1.0, 0.0, 1.0] {
                draw_line(img, (x0 as f64, mid + dy), ((x0 + swatch) as f64, mid + dy), layer.colour);
            }
            l.draw(img, &layer.name, (x0 + swatch + 6.0, y), entry_px, [235, 235, 235]);
            y += entry_px + 4.0;
        }
    }

    /// The same figure as SVG: the dimmed image embedded as PNG, the layers as vectors (a pixel
    /// of the image is one unit), the words as text.
    pub fn to_svg(&self) -> Result<String, image::ImageError> {
        use base64::Engine;
        use std::fmt::Write;
        let mut png = Vec::new();
        PngEncoder::new(&mut png).write_image(
            &self.background,
            self.background.width(),
            self.background.height(),
            image::ExtendedColorType::Rgb8,
        )?;
        let (w, h) = (self.background.width(), self.background.height());
        let rgb = |c: [u8; 3]| format!("#{:02x}{:02x}{:02x}", c[0], c[1], c[2]);
        let mut s = String::new();
        // Writing into a String cannot fail.
        let _ =
            writeln!(s, r#"<svg xmlns="http://www.w3.org/2000/svg" viewBox="0 0 {w} {h}" width="{w}" height="{h}">"#);
        let _ = writeln!(
            s,
            r#"<image width="{w}" height="{h}" href="data:image/png;base64,{}"/>"#,
            base64::engine::general_purpose::STANDARD.encode(&png)
        );
        for layer in &self.layers {
            let c = rgb(layer.colour);
            let _ = writeln!(s, r#"<g id="{}" stroke="{c}" fill="{c}">"#, escape(&layer.name));
            match &layer.shape {
                Shape::Points(points) => {
                    for p in points {
                        let (x, y) = self.px(*p);
                        let _ = writeln!(s, r#"<circle cx="{x:.2}" cy="{y:.2}" r="0.6" stroke="none"/>"#);
                    }
                }
                Shape::Track(points) => {
                    let pts: Vec<String> =
                        points.iter().map(|p| self.px(*p)).map(|(x, y)| format!("{x:.2},{y:.2}")).collect();
                    let _ = writeln!(s, r#"<polyline points="{}" fill="none" stroke-width="1"/>"#, pts.join(" "));
                }
                Shape::Segments(segments) => {
                    for (a, b) in segments {
                        let ((ax, ay), (bx, by)) = (self.px(*a), self.px(*b));
                        let _ = writeln!(
                            s,
                            r#"<line x1="{ax:.2}" y1="{ay:.2}" x2="{bx:.2}" y2="{by:.2}" stroke-width="1.5"/><circle cx="{ax:.2}" cy="{ay:.2}" r="1.5" stroke="none"/>"#
                        );
                    }
                }
            }
            let _ = writeln!(s, "</g>");
        }
        let bar = SCALE_BAR_M / self.grid.resolution;
        let _ = writeln!(
            s,
            r#"<g stroke="white" fill="white"><line x1="10" y1="{y:.1}" x2="{x2:.1}" y2="{y:.1}" stroke-width="3"/><text x="{tx:.1}" y="{ty:.1}" font-family="DejaVu Sans, sans-serif" font-size="14" stroke="none">{SCALE_BAR_M:.0} m</text></g>"#,
            y = h as f64 - 13.0,
            x2 = 10.0 + bar,
            tx = 14.0 + bar,
            ty = h as f64 - 10.0
        );
        let rows = self.layers.len() as f64;
        let _ = writeln!(
            s,
            r#"<rect x="4" y="4" width="{:.0}" height="{:.0}" fill="black" fill-opacity="0.7"/>"#,
            20.0 + 9.0 * self.layers.iter().map(|l| l.name.len()).chain([self.title.len()]).max().unwrap_or(0) as f64,
            40.0 + rows * 17.0
        );
        let _ = writeln!(
            s,
            r#"<text x="10" y="24" font-family="DejaVu Sans, sans-serif" font-size="16" fill="white">{}</text>"#,
            escape(&self.title)
        );
        for (i, layer) in self.layers.iter().enumerate() {
            let y = 44.0 + 17.0 * i as f64;
            let _ = writeln!(
                s,
                r##"<line x1="10" y1="{:.1}" x2="28" y2="{:.1}" stroke="{}" stroke-width="3"/><text x="34" y="{y:.1}" font-family="DejaVu Sans, sans-serif" font-size="13" fill="#ebebeb">{}</text>"##,
                y - 4.0,
                y - 4.0,
                rgb(layer.colour),
                escape(&layer.name)
            );
        }
        let _ = writeln!(s, "</svg>");
        Ok(s)
    }
}

/// Text for XML.
fn escape(t: &str) -> String {
    t.replace('&', "&amp;").replace('<', "&lt;").replace('>', "&gt;").replace('"', "&quot;")
}

/// One line of a plot: its name in the legend, its colour, and its (x, y) points.
pub struct Series<'a> {
    pub name: &'a str,
    pub colour: [u8; 3],
    pub points: Vec<(f64, f64)>,
}

/// A round step near `range / 6`: 1, 2 or 5 times a power of ten.
fn tick_step(range: f64) -> f64 {
    let raw = (range / 6.0).max(1e-9);
    let power = 10f64.powf(raw.log10().floor());
    [1.0, 2.0, 5.0, 10.0].into_iter().map(|m| m * power).find(|s| *s >= raw).unwrap_or(10.0 * power)
}

/// A line plot on a dark background: axes from zero with round ticks, their labels, a title and
/// a legend (the words need `lettering`; without it the plot has lines and ticks only).
pub fn line_plot(
    title: &str,
    x_label: &str,
    y_label: &str,
    series: &[Series],
    lettering: Option<&Lettering>,
) -> RgbImage {
    let (w, h) = (960u32, 440u32);
    let (left, right, top, bottom) = (64.0, 16.0, 36.0, 48.0);
    let mut img = RgbImage::from_pixel(w, h, Rgb([24, 28, 34]));
    let finite = series.iter().flat_map(|s| s.points.iter()).filter(|(x, y)| x.is_finite() && y.is_finite());
    let (x_max, y_max) = finite.fold((0.0f64, 0.0f64), |(a, b), (x, y)| (a.max(*x), b.max(*y)));
    let (x_step, y_step) = (tick_step(x_max), tick_step(y_max));
    let (x_top, y_top) = ((x_max / x_step).ceil().max(1.0) * x_step, (y_max / y_step).ceil().max(1.0) * y_step);
    let (pw, ph) = (w as f64 - left - right, h as f64 - top - bottom);
    let at = |x: f64, y: f64| (left + pw * x / x_top, top + ph * (1.0 - y / y_top));
    let grid = [60, 66, 76];
    let label = [200, 200, 200];
    for i in 0..=((y_top / y_step).round() as usize) {
        let y = i as f64 * y_step;
        draw_line(&mut img, at(0.0, y), at(x_top, y), grid);
        if let Some(l) = lettering {
            let text = format!("{y:.1}");
            let (px, py) = at(0.0, y);
            l.draw(&mut img, &text, (px as f32 - 8.0 - l.width(&text, 12.0), py as f32 - 7.0), 12.0, label);
        }
    }
    for i in 0..=((x_top / x_step).round() as usize) {
        let x = i as f64 * x_step;
        draw_line(&mut img, at(x, 0.0), at(x, y_top), grid);
        if let Some(l) = lettering {
            let text = format!("{x:.0}");
            let (px, py) = at(x, 0.0);
            l.draw(&mut img, &text, (px as f32 - l.width(&text, 12.0) / 2.0, py as f32 + 6.0), 12.0, label);
        }
    }
    draw_line(&mut img, at(0.0, 0.0), at(x_top, 0.0), label);
    draw_line(&mut img, at(0.0, 0.0), at(0.0, y_top), label);
    for s in series {
        for w in s.points.windows(2) {
            if w.iter().all(|(x, y)| x.is_finite() && y.is_finite()) {
                draw_line(&mut img, at(w[0].0, w[0].1), at(w[1].0, w[1].1), s.colour);
                draw_line(
                    &mut img,
                    at(w[0].0, w[0].1 + 0.5 * y_top / ph),
                    at(w[1].0, w[1].1 + 0.5 * y_top / ph),
                    s.colour,
                );
            }
        }
    }
    if let Some(l) = lettering {
        l.draw(&mut img, title, (left as f32, 8.0), 16.0, [255, 255, 255]);
        l.draw(
            &mut img,
            x_label,
            ((left + pw / 2.0) as f32 - l.width(x_label, 13.0) / 2.0, h as f32 - 20.0),
            13.0,
            label,
        );
        l.draw(&mut img, y_label, (left as f32 + 6.0, top as f32 + 4.0), 13.0, label);
        let mut y = top as f32 + 8.0;
        let x = (left + pw) as f32 - 10.0 - series.iter().map(|s| l.width(s.name, 13.0)).fold(0.0, f32::max) - 26.0;
        // The legend on a panel of the background's colour, over the lines it may cross.
        let panel_h = 18.0 * series.len() as f32 + 6.0;
        for py in (y - 4.0) as u32..((y + panel_h) as u32).min(h) {
            for px in (x - 6.0).max(0.0) as u32..((left + pw) as u32 - 4).min(w) {
                img.put_pixel(px, py, Rgb([24, 28, 34]));
            }
        }
        for s in series {
            for dy in [-1.0, 0.0, 1.0] {
                draw_line(
                    &mut img,
                    (x as f64, (y + 8.0) as f64 + dy),
                    (x as f64 + 18.0, (y + 8.0) as f64 + dy),
                    s.colour,
                );
            }
            l.draw(&mut img, s.name, (x + 24.0, y), 13.0, [235, 235, 235]);
            y += 18.0;
        }
    }
    img
}
