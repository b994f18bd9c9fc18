//! Words on the pictures: a TrueType font (DejaVu Sans, Debian's `fonts-dejavu-core`, which
//! `.ci/setup` installs) rasterised by `ab_glyph`. Without the font the pictures are drawn
//! without words, and the caller says so.

use ab_glyph::{Font, FontVec, PxScale, ScaleFont, point};
use image::RgbImage;
use std::path::PathBuf;

/// Where Debian, Arch and Fedora put DejaVu Sans; `OISLAM_FONT` names another TTF.
const FONT_PATHS: [&str; 3] = [
    "/usr/share/fonts/truetype/dejavu/DejaVuSans.ttf",
    "/usr/share/fonts/TTF/DejaVuSans.ttf",
    "/usr/share/fonts/dejavu-sans-fonts/DejaVuSans.ttf",
];

pub struct Lettering {
    font: FontVec,
}

impl Lettering {
    /// The font from `OISLAM_FONT` or the system's DejaVu Sans; None when neither loads.
    pub fn system() -> Option<Self> {
        let named = std::env::var_os("OISLAM_FONT").map(PathBuf::from);
        named.into_iter().chain(FONT_PATHS.iter().map(PathBuf::from)).find_map(|p| {
            let bytes = std::fs::read(&p).ok()?;
            FontVec::try_from_vec(bytes).ok().map(|font| Lettering { font })
        })
    }

    /// Each glyph of `text` at `px` pixels a line with its pen position from the start, kerned,
    /// and the width of the whole.
    fn layout(&self, text: &str, px: f32) -> (Vec<(ab_glyph::GlyphId, f32)>, f32) {
        let font = self.font.as_scaled(PxScale::from(px));
        let (mut pen, mut previous, mut glyphs) = (0.0, None, Vec::new());
        for c in text.chars() {
            let id = font.glyph_id(c);
            if let Some(p) = previous {
                pen += font.kern(p, id);
            }
            glyphs.push((id, pen));
            pen += font.h_advance(id);
            previous = Some(id);
        }
        (glyphs, pen)
    }

    /// The width of `text` at `px` pixels a line, pixels.
    pub fn width(&self, text: &str, px: f32) -> f32 {
        self.layout(text, px).1
    }

    /// Writes `text` with its top-left corner at `(x, y)`, `px` pixels a line, blended over the
    /// picture by each pixel's coverage.
    pub fn draw(&self, img: &mut RgbImage, text: &str, (x, y): (f32, f32), px: f32, colour: [u8; 3]) {
        let baseline = y + self.font.as_scaled(PxScale::from(px)).ascent();
        for (id, pen) in self.layout(text, px).0 {
            let glyph = id.with_scale_and_position(PxScale::from(px), point(x + pen, baseline));
            let Some(outlined) = self.font.outline_glyph(glyph) else { continue };
            let bounds = outlined.px_bounds();
            outlined.draw(|gx, gy, coverage| {
                let (px_x, px_y) = (bounds.min.x as i64 + gx as i64, bounds.min.y as i64 + gy as i64);
                if px_x < 0 || px_y < 0 || px_x >= img.width() as i64 || px_y >= img.height() as i64 {
                    return;
                }
                let p = img.get_pixel_mut(px_x as u32, px_y as u32);
                let a = coverage.clamp(0.0, 1.0);
                for (dst, src) in p.0.iter_mut().zip(colour) {
                    *dst = (*dst as f32 * (1.0 - a) + src as f32 * a).round() as u8;
                }
            });
        }
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn words_cover_pixels_and_measure_wider_when_longer() {
        let Some(l) = Lettering::system() else {
            eprintln!("SKIPPED: no DejaVu Sans (apt install fonts-dejavu-core, or set OISLAM_FONT)");
            return;
        };
        let mut img = RgbImage::new(200, 40);
        l.draw(&mut img, "10 m", (2.0, 2.0), 20.0, [255, 255, 255]);
        let lit = img.pixels().filter(|p| p.0[0] > 128).count();
        assert!(lit > 40, "{lit} pixels lit");
        assert!(l.width("overhead-image factor", 14.0) > l.width("truth", 14.0));
        // Nothing drawn past the text's own width.
        let w = l.width("10 m", 20.0).ceil() as u32 + 4;
        assert!(img.enumerate_pixels().all(|(x, _, p)| x <= w || p.0 == [0, 0, 0]));
    }
}
