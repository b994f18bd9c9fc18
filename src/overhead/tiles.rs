//! The map as web tiles for the pilot's page, in Leaflet's simple CRS: x east and y south in
//! metres of the map frame times 2^zoom, 256-pixel tiles. Each tile is sampled on demand from
//! the overhead image where it is loaded (a PNG of at most `PHOTO_MAX_PIXELS`), else from the
//! structure mask, which is itself tiled: a 2 km harbour is never held twice.

use super::map::{MapConfig, is_tiff, raster_georeference};
use super::mask::{OverheadMap, PixelTransform};
use crate::geometry::Point2;
use std::path::Path;
use std::sync::Arc;

pub const TILE_PX: u32 = 256;
/// Zoom levels served: 2^-5 px/m (a 8 km tile) to 2^4 px/m.
pub const MIN_ZOOM: i32 = -5;
pub const MAX_ZOOM: i32 = 4;
/// A larger overhead image is not decoded for the page: the mask is drawn instead.
const PHOTO_MAX_PIXELS: usize = 64 << 20;

const WATER: [u8; 4] = [20, 50, 110, 255];
const STRUCTURE: [u8; 4] = [235, 235, 225, 255];

pub struct MapTiles {
    mask: Arc<OverheadMap>,
    photo: Option<(image::RgbImage, PixelTransform)>,
}

impl MapTiles {
    /// The mask's tiles, over the configured overhead image when it can be shown; the reason
    /// when it cannot.
    fn new(mask: Arc<OverheadMap>, config: &MapConfig) -> (Self, Option<String>) {
        let photo = config.overhead_image.as_deref().map(|p| load_photo(Path::new(p), config));
        let (photo, why) = match photo {
            Some(Ok(p)) => (Some(p), None),
            Some(Err(e)) => (None, Some(e)),
            None => (None, None),
        };
        (Self { mask, photo }, why)
    }

    /// The tiles of the configured map, when its mask is loaded; with why the overhead image
    /// cannot be shown, if it cannot.
    pub fn of_map(mask: Option<&Arc<OverheadMap>>, config: Option<&MapConfig>) -> (Option<Arc<Self>>, Option<String>) {
        match (mask, config) {
            (Some(mask), Some(config)) => {
                let (tiles, why) = Self::new(mask.clone(), config);
                (Some(Arc::new(tiles)), why)
            }
            _ => (None, None),
        }
    }

    /// South-west and north-east corners (north, east) of the map.
    pub fn bounds(&self) -> [[f64; 2]; 2] {
        let c = self.mask.corners();
        let (n, e) = (c.map(|p| p.x), c.map(|p| p.y));
        let min = |v: [f64; 4]| v.into_iter().fold(f64::INFINITY, f64::min);
        let max = |v: [f64; 4]| v.into_iter().fold(f64::NEG_INFINITY, f64::max);
        [[min(n), min(e)], [max(n), max(e)]]
    }

    pub fn has_photo(&self) -> bool {
        self.photo.is_some()
    }

    /// Tile (x, y) at `zoom`; `None` outside the zoom range or the map.
    pub fn tile(&self, zoom: i32, x: i64, y: i64) -> Option<image::RgbaImage> {
        if !(MIN_ZOOM..=MAX_ZOOM).contains(&zoom) {
            return None;
        }
        let m_per_px = 2f64.powi(-zoom);
        let span = TILE_PX as f64 * m_per_px;
        let [[s, w], [n, e]] = self.bounds();
        let (west, north) = (x as f64 * span, -(y as f64) * span);
        if west > e || west + span < w || north < s || north - span > n {
            return None;
        }
        Some(image::RgbaImage::from_fn(TILE_PX, TILE_PX, |i, j| {
            let p = Point2::new(north - (j as f64 + 0.5) * m_per_px, west + (i as f64 + 0.5) * m_per_px);
            image::Rgba(self.colour_at(p))
        }))
    }

    fn colour_at(&self, p: Point2) -> [u8; 4] {
        if let Some((img, t)) = &self.photo {
            let (c, r) = t.ned_to_pixel(p);
            let (c, r) = (c.round(), r.round());
            if c >= 0.0 && r >= 0.0 && (c as u32) < img.width() && (r as u32) < img.height() {
                let [r, g, b] = img.get_pixel(c as u32, r as u32).0;
                return [r, g, b, 255];
            }
            return [0; 4];
        }
        if !self.mask.contains(p) {
            return [0; 4];
        }
        if self.mask.structure_at(p) { STRUCTURE } else { WATER }
    }
}

fn load_photo(path: &Path, config: &MapConfig) -> Result<(image::RgbImage, PixelTransform), String> {
    let shown = || path.display().to_string();
    if is_tiff(path) {
        return Err(format!("{}: GeoTIFF images are drawn as their mask on the page", shown()));
    }
    let (w, h, transform) = raster_georeference(path, &config.georef).map_err(|e| e.to_string())?;
    if w * h > PHOTO_MAX_PIXELS {
        return Err(format!("{}: {w}x{h} pixels is too large to show; the page draws the mask", shown()));
    }
    let img = image::open(path).map_err(|e| format!("{}: {e}", shown()))?.to_rgb8();
    Ok((img, transform))
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::overhead::mask::MaskBuilder;
    use crate::overhead::{Georeference, ImageGrid, MaskClass};

    fn mask() -> Arc<OverheadMap> {
        // 100 x 50 m at 1 m/px, north-up; a structure band across rows 20-24.
        let grid = ImageGrid { north_max: 50.0, east_min: 0.0, resolution: 1.0, width: 100, height: 50 };
        let georef = Georeference { latitude_deg: 40.0, longitude_deg: -74.0, x_axis_heading_deg: 0.0 };
        let mut b = MaskBuilder::new(georef, PixelTransform::north_up(&grid), 100, 50);
        for row in 0..50 {
            let class = if (20..25).contains(&row) { MaskClass::Structure } else { MaskClass::Water };
            b.push_row(std::iter::repeat_n(class, 100));
        }
        Arc::new(b.finish())
    }

    #[test]
    fn tiles_sample_the_mask_where_leaflet_puts_them() {
        let tiles = MapTiles { mask: mask(), photo: None };
        let [[s, w], [n, e]] = tiles.bounds();
        assert!(
            (s - 0.0).abs() < 1e-9 && (w - 0.0).abs() < 1e-9 && (n - 50.0).abs() < 1e-9 && (e - 100.0).abs() < 1e-9
        );
        // Zoom 0: 1 px per metre; tile (0, -1) spans east 0-256 m, north 0-256 m.
        let t = tiles.tile(0, 0, -1).expect("the tile over the map");
        // Pixel row j is at north 256 - j - 0.5: north 27.5 (row 22 of the mask) is structure.
        assert_eq!(t.get_pixel(10, 256 - 28).0, STRUCTURE);
        assert_eq!(t.get_pixel(10, 256 - 10).0, WATER);
        assert_eq!(t.get_pixel(150, 256 - 10).0, [0; 4], "east of the map: transparent");
        assert!(tiles.tile(0, 5, 5).is_none(), "far away: no tile");
        assert!(tiles.tile(MAX_ZOOM + 1, 0, -1).is_none());
    }
}
