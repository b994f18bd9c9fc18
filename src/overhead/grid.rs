//! The pixel grid of a north-up overhead image in NED metres, its class mask colours, and the
//! GIS files that georeference it.

use super::georef::{Georeference, utm_forward, utm_zone};
use crate::geometry::Point2;
use std::io;
use std::path::Path;

/// A north-up raster: column `c` runs east, row `r` runs south. Pixel `(c, r)` is centred at
/// north `north_max - (r + 0.5) res`, east `east_min + (c + 0.5) res` (NED metres from the
/// georeference origin).
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct ImageGrid {
    pub north_max: f64,
    pub east_min: f64,
    /// Metres per pixel.
    pub resolution: f64,
    pub width: u32,
    pub height: u32,
}

impl ImageGrid {
    /// The smallest grid at `resolution` covering NED points `lo..hi`.
    pub fn covering(lo: Point2, hi: Point2, resolution: f64) -> Self {
        Self {
            north_max: hi.x,
            east_min: lo.y,
            resolution,
            width: ((hi.y - lo.y) / resolution).ceil().max(1.0) as u32,
            height: ((hi.x - lo.x) / resolution).ceil().max(1.0) as u32,
        }
    }

    pub fn pixel_center(&self, col: f64, row: f64) -> Point2 {
        Point2::new(self.north_max - (row + 0.5) * self.resolution, self.east_min + (col + 0.5) * self.resolution)
    }

    /// Continuous pixel coordinates (col, row) of a NED point; integer parts index the pixel.
    pub fn ned_to_pixel(&self, ned: Point2) -> (f64, f64) {
        ((ned.y - self.east_min) / self.resolution, (self.north_max - ned.x) / self.resolution)
    }
}

/// Classes of the overhead mask, painted as pure colours so that a person can paint one too.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Hash)]
pub enum MaskClass {
    Water,
    Structure,
    Vessel,
}

impl MaskClass {
    pub const ALL: [MaskClass; 3] = [MaskClass::Water, MaskClass::Structure, MaskClass::Vessel];

    /// Water blue `#0000FF`, structure white `#FFFFFF`, vessel red `#FF0000`.
    pub fn rgb(self) -> [u8; 3] {
        match self {
            MaskClass::Water => [0, 0, 255],
            MaskClass::Structure => [255, 255, 255],
            MaskClass::Vessel => [255, 0, 0],
        }
    }

    /// The class whose colour is nearest (tolerates anti-aliased or JPEG-damaged masks).
    pub fn from_rgb(c: [u8; 3]) -> MaskClass {
        let d = |k: MaskClass| k.rgb().iter().zip(c).map(|(a, b)| (*a as i32 - b as i32).pow(2)).sum::<i32>();
        *Self::ALL.iter().min_by_key(|k| d(**k)).expect("three classes")
    }
}

/// Writes `<png>.pgw` (ESRI world file: pixel size and rotation terms, then the map position
/// of the upper-left pixel's centre) and `<png>.prj` (the UTM zone's WKT) beside an image.
/// The affine is fitted through the projected corners, so UTM's grid convergence and scale
/// factor are in its rotation and scale terms.
pub fn write_georeference_files(png: &Path, grid: &ImageGrid, georef: &Georeference) -> io::Result<()> {
    let zone = utm_zone(georef.longitude_deg);
    let north = georef.latitude_deg >= 0.0;
    let utm = |col: f64, row: f64| {
        let (lat, lon) = georef.ned_to_geodetic(grid.pixel_center(col, row));
        utm_forward(lat, lon, zone, north)
    };
    let (w, h) = ((grid.width.max(2) - 1) as f64, (grid.height.max(2) - 1) as f64);
    let o = utm(0.0, 0.0);
    let cx = utm(w, 0.0);
    let cy = utm(0.0, h);
    let a = (cx.easting - o.easting) / w;
    let d = (cx.northing - o.northing) / w;
    let b = (cy.easting - o.easting) / h;
    let e = (cy.northing - o.northing) / h;
    let pgw = format!("{a:.10}\n{d:.10}\n{b:.10}\n{e:.10}\n{:.4}\n{:.4}\n", o.easting, o.northing);
    std::fs::write(png.with_extension("pgw"), pgw)?;
    std::fs::write(png.with_extension("prj"), o.wkt())
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn pixel_round_trip_and_orientation() {
        let g = ImageGrid::covering(Point2::new(-10.0, -20.0), Point2::new(30.0, 40.0), 0.1);
        assert_eq!((g.width, g.height), (600, 400));
        let p = g.pixel_center(0.0, 0.0);
        assert!((p.x - 29.95).abs() < 1e-9 && (p.y + 19.95).abs() < 1e-9);
        let (c, r) = g.ned_to_pixel(Point2::new(0.0, 0.0));
        assert!((c - 200.0).abs() < 1e-9 && (r - 300.0).abs() < 1e-9);
    }

    #[test]
    fn world_file_maps_pixels_to_their_utm_coordinates() {
        let georef = Georeference { latitude_deg: 40.746, longitude_deg: -74.0255, x_axis_heading_deg: 75.0 };
        let grid = ImageGrid::covering(Point2::new(-60.0, -80.0), Point2::new(140.0, 190.0), 0.1);
        let dir = std::env::temp_dir().join(format!("oislam-pgw-{}", std::process::id()));
        std::fs::create_dir_all(&dir).unwrap();
        let png = dir.join("o.png");
        write_georeference_files(&png, &grid, &georef).unwrap();
        let v: Vec<f64> =
            std::fs::read_to_string(png.with_extension("pgw")).unwrap().lines().map(|l| l.parse().unwrap()).collect();
        let prj = std::fs::read_to_string(png.with_extension("prj")).unwrap();
        assert!(prj.contains("UTM zone 18N") && prj.contains("32618"), "{prj}");
        for (c, r) in [(0.0, 0.0), (1234.0, 987.0), (2699.0, 1999.0), (17.0, 1500.0)] {
            let (lat, lon) = georef.ned_to_geodetic(grid.pixel_center(c, r));
            let u = utm_forward(lat, lon, 18, true);
            let (e, n) = (v[0] * c + v[2] * r + v[4], v[1] * c + v[3] * r + v[5]);
            assert!((e - u.easting).abs() < 0.01 && (n - u.northing).abs() < 0.01, "{c},{r}: {e} {n} vs {u:?}");
        }
        // Pixel size is about 0.1 m times the UTM scale factor near the central meridian + 3 deg.
        assert!((v[0] - 0.1).abs() < 0.0002 && v[3] < 0.0 && v[1].abs() < 0.01 * 0.1 * 4.0);
        std::fs::remove_dir_all(&dir).ok();
    }

    #[test]
    fn mask_colours_round_trip() {
        for k in MaskClass::ALL {
            assert_eq!(MaskClass::from_rgb(k.rgb()), k);
        }
        assert_eq!(MaskClass::from_rgb([20, 10, 230]), MaskClass::Water);
    }
}
