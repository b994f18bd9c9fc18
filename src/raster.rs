//! Filling and stroking outlines on RGB images (pixel coordinates: x right, y down).

use image::{Rgb, RgbImage};

/// Fills a polygon given in continuous pixel coordinates (even-odd rule, pixel centres),
/// calling `paint(x, y)` for every covered pixel.
pub fn fill_polygon(pts: &[(f64, f64)], width: u32, height: u32, mut paint: impl FnMut(u32, u32)) {
    if pts.len() < 3 {
        return;
    }
    let (mut y_lo, mut y_hi) = (f64::INFINITY, f64::NEG_INFINITY);
    for &(_, y) in pts {
        y_lo = y_lo.min(y);
        y_hi = y_hi.max(y);
    }
    let r0 = (y_lo - 0.5).ceil().max(0.0) as i64;
    let r1 = ((y_hi - 0.5).floor() as i64).min(height as i64 - 1);
    let mut xs = Vec::new();
    for row in r0..=r1 {
        let yc = row as f64 + 0.5;
        xs.clear();
        for i in 0..pts.len() {
            let (a, b) = (pts[i], pts[(i + 1) % pts.len()]);
            if (a.1 > yc) != (b.1 > yc) {
                xs.push(a.0 + (yc - a.1) / (b.1 - a.1) * (b.0 - a.0));
            }
        }
        xs.sort_by(f64::total_cmp);
        for pair in xs.chunks_exact(2) {
            let c0 = (pair[0] - 0.5).ceil().max(0.0) as i64;
            let c1 = ((pair[1] - 0.5).floor() as i64).min(width as i64 - 1);
            for col in c0..=c1 {
                paint(col as u32, row as u32);
            }
        }
    }
}

/// A line of the given colour, clipped to the image.
pub fn draw_line(img: &mut RgbImage, a: (f64, f64), b: (f64, f64), colour: [u8; 3]) {
    let n = (b.0 - a.0).abs().max((b.1 - a.1).abs()).ceil().max(1.0) as usize;
    for i in 0..=n {
        let t = i as f64 / n as f64;
        let (x, y) = (a.0 + (b.0 - a.0) * t, a.1 + (b.1 - a.1) * t);
        if x >= 0.0 && y >= 0.0 && (x as u32) < img.width() && (y as u32) < img.height() {
            img.put_pixel(x as u32, y as u32, Rgb(colour));
        }
    }
}

/// A closed outline.
pub fn draw_outline(img: &mut RgbImage, pts: &[(f64, f64)], colour: [u8; 3]) {
    for i in 0..pts.len() {
        draw_line(img, pts[i], pts[(i + 1) % pts.len()], colour);
    }
}

/// A filled square dot of side `2 r + 1`.
pub fn draw_dot(img: &mut RgbImage, p: (f64, f64), r: i64, colour: [u8; 3]) {
    for dy in -r..=r {
        for dx in -r..=r {
            let (x, y) = (p.0 as i64 + dx, p.1 as i64 + dy);
            if x >= 0 && y >= 0 && (x as u32) < img.width() && (y as u32) < img.height() {
                img.put_pixel(x as u32, y as u32, Rgb(colour));
            }
        }
    }
}
