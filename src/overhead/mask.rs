//! The static-structure mask in memory: which pixel of the harbour is structure, which a
//! vessel, held in tiles so that a 400 Mpx harbour costs memory only where there is something,
//! with the affine transform from pixels to NED metres. A leaf below the loaders (`map.rs`),
//! the outline rasteriser and the relief correction, which all build or edit it.

use super::georef::{Georeference, utm_forward};
use super::grid::{ImageGrid, MaskClass};
use crate::geometry::Point2;

/// Pixel centres to NED metres: `ned = origin + col * column_step + row * row_step`, pixel
/// `(0, 0)` centred at `origin` (as a world file states it).
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct PixelTransform {
    pub origin: Point2,
    pub column_step: Point2,
    pub row_step: Point2,
}

impl PixelTransform {
    pub fn north_up(grid: &ImageGrid) -> Self {
        Self {
            origin: grid.pixel_center(0.0, 0.0),
            column_step: Point2::new(0.0, grid.resolution),
            row_step: Point2::new(-grid.resolution, 0.0),
        }
    }

    pub fn pixel_to_ned(&self, col: f64, row: f64) -> Point2 {
        self.origin + self.column_step.scale(col) + self.row_step.scale(row)
    }

    /// Continuous pixel coordinates whose rounding indexes the pixel containing `p`.
    pub fn ned_to_pixel(&self, p: Point2) -> (f64, f64) {
        let d = p - self.origin;
        let det = self.column_step.cross(self.row_step);
        (d.cross(self.row_step) / det, self.column_step.cross(d) / det)
    }

    /// Metres per pixel (the mean of the two steps).
    pub fn resolution(&self) -> f64 {
        0.5 * (self.column_step.norm() + self.row_step.norm())
    }

    /// Clockwise rotation of the image's up direction from north, degrees.
    pub fn rotation_deg(&self) -> f64 {
        let up = self.row_step.scale(-1.0);
        up.y.atan2(up.x).to_degrees()
    }

    /// From an ESRI world file (`A D B E C F`: map x = A col + B row + C, y = D col + E row + F,
    /// in UTM metres of `zone`), through the local tangent plane at the georeference. UTM is
    /// conformal, so over a harbour the map from the tangent plane is affine to millimetres.
    pub fn from_world_file(text: &str, zone: u8, north: bool, georef: &Georeference) -> Result<Self, String> {
        let v: Vec<f64> = text
            .split_whitespace()
            .map(|t| t.parse::<f64>().map_err(|_| format!("{t:?} is not a number")))
            .collect::<Result<_, _>>()?;
        if v.len() != 6 || v.iter().any(|x| !x.is_finite()) {
            return Err(format!("a world file has 6 numbers, this one {}", v.len()));
        }
        Self::from_utm_affine([v[0], v[1], v[2], v[3], v[4], v[5]], zone, north, georef)
    }

    /// From the six terms of a world file (pixel centres, UTM metres of `zone`).
    pub fn from_utm_affine(v: [f64; 6], zone: u8, north: bool, georef: &Georeference) -> Result<Self, String> {
        let utm = |p: Point2| {
            let (lat, lon) = georef.ned_to_geodetic(p);
            let u = utm_forward(lat, lon, zone, north);
            Point2::new(u.easting, u.northing)
        };
        // d(easting, northing) / d(north, east) at the origin, by central differences over 10 m.
        let o = utm(Point2::default());
        let h = 10.0;
        let dn = (utm(Point2::new(h, 0.0)) - utm(Point2::new(-h, 0.0))).scale(0.5 / h);
        let de = (utm(Point2::new(0.0, h)) - utm(Point2::new(0.0, -h))).scale(0.5 / h);
        let det = dn.cross(de);
        if det.abs() < 1e-9 {
            return Err("the georeference is degenerate".into());
        }
        // NED of a UTM offset: solve [dn de] * ned = offset.
        let to_ned = |u: Point2| Point2::new(u.cross(de) / det, dn.cross(u) / det);
        let origin = to_ned(Point2::new(v[4], v[5]) - o);
        let column_step = to_ned(Point2::new(v[0], v[1]));
        let row_step = to_ned(Point2::new(v[2], v[3]));
        if column_step.cross(row_step).abs() < 1e-12 {
            return Err("its pixel axes are parallel".into());
        }
        Ok(Self { origin, column_step, row_step })
    }

    /// From the six terms of a world file in WGS84 degrees (longitude, latitude).
    pub fn from_geographic_affine(v: [f64; 6], georef: &Georeference) -> Result<Self, String> {
        let ned = |lon: f64, lat: f64| georef.geodetic_to_ned(lat, lon);
        let origin = ned(v[4], v[5]);
        let column_step = ned(v[4] + v[0], v[5] + v[1]) - origin;
        let row_step = ned(v[4] + v[2], v[5] + v[3]) - origin;
        if !(origin.is_finite() && column_step.cross(row_step).abs() > 1e-12) {
            return Err("its pixel axes are parallel".into());
        }
        Ok(Self { origin, column_step, row_step })
    }
}

/// Side length of a mask tile, pixels.
pub const TILE: usize = 256;

/// The static-structure mask (a pixel is structure or not) and the vessels' beside it. Tiles
/// holding neither are not stored.
#[derive(Debug, Clone)]
pub struct OverheadMap {
    pub georef: Georeference,
    pub transform: PixelTransform,
    pub width: usize,
    pub height: usize,
    tiles_x: usize,
    tiles: Vec<Option<Box<[bool]>>>,
    /// The vessels the image shows, tiled the same way. They come and go, so they are no
    /// structure, but a sonar return from where one lay may be its hull (`vessel_at`).
    vessel_tiles: Vec<Option<Box<[bool]>>>,
    /// Pixels per class (water, structure, vessel) as painted.
    pub class_counts: [u64; 3],
}

/// Builds a map row by row.
pub struct MaskBuilder {
    map: OverheadMap,
    row: usize,
}

impl MaskBuilder {
    pub fn new(georef: Georeference, transform: PixelTransform, width: usize, height: usize) -> Self {
        let (tiles_x, tiles_y) = (width.div_ceil(TILE), height.div_ceil(TILE));
        let map = OverheadMap {
            georef,
            transform,
            width,
            height,
            tiles_x,
            tiles: vec![None; tiles_x * tiles_y],
            vessel_tiles: vec![None; tiles_x * tiles_y],
            class_counts: [0; 3],
        };
        Self { map, row: 0 }
    }

    /// The next row's classes, west to east (in image order).
    pub fn push_row(&mut self, classes: impl Iterator<Item = MaskClass>) {
        let r = self.row;
        if r >= self.map.height {
            return;
        }
        for (c, class) in classes.take(self.map.width).enumerate() {
            let i = match class {
                MaskClass::Water => 0,
                MaskClass::Structure => 1,
                MaskClass::Vessel => 2,
            };
            self.map.class_counts[i] += 1;
            let layer = match class {
                MaskClass::Water => continue,
                MaskClass::Structure => &mut self.map.tiles,
                MaskClass::Vessel => &mut self.map.vessel_tiles,
            };
            let tile = layer[(r / TILE) * self.map.tiles_x + c / TILE]
                .get_or_insert_with(|| vec![false; TILE * TILE].into_boxed_slice());
            tile[(r % TILE) * TILE + c % TILE] = true;
        }
        self.row += 1;
    }

    pub fn finish(self) -> OverheadMap {
        self.map
    }
}

impl OverheadMap {
    /// Whether the pixel under NED point `p` is static structure (outside the map: no).
    pub fn structure_at(&self, p: Point2) -> bool {
        let (c, r) = self.transform.ned_to_pixel(p);
        if !(c.is_finite() && r.is_finite()) {
            return false;
        }
        self.is_class(MaskClass::Structure, c.round() as i64, r.round() as i64)
    }

    /// Whether the image shows a vessel under NED point `p`.
    pub fn vessel_at(&self, p: Point2) -> bool {
        let (c, r) = self.transform.ned_to_pixel(p);
        c.is_finite() && r.is_finite() && self.is_class(MaskClass::Vessel, c.round() as i64, r.round() as i64)
    }

    fn layer(&self, class: MaskClass) -> Option<&[Option<Box<[bool]>>]> {
        match class {
            MaskClass::Water => None,
            MaskClass::Structure => Some(&self.tiles),
            MaskClass::Vessel => Some(&self.vessel_tiles),
        }
    }

    /// Whether pixel (`col`, `row`) is of `class` (structure or vessel; off the image: no).
    pub fn is_class(&self, class: MaskClass, col: i64, row: i64) -> bool {
        let Some(layer) = self.layer(class) else { return false };
        if !(col >= 0 && row >= 0 && (col as usize) < self.width && (row as usize) < self.height) {
            return false;
        }
        let (c, r) = (col as usize, row as usize);
        layer[(r / TILE) * self.tiles_x + c / TILE].as_ref().is_some_and(|t| t[(r % TILE) * TILE + c % TILE])
    }

    /// Every pixel of `class` (structure or vessel) as (column, row), tile by tile.
    pub fn pixels_of(&self, class: MaskClass) -> impl Iterator<Item = (usize, usize)> + '_ {
        let layer = self.layer(class).unwrap_or_default();
        layer.iter().enumerate().filter_map(|(i, t)| t.as_ref().map(|t| (i, t))).flat_map(move |(i, t)| {
            let (c0, r0) = ((i % self.tiles_x) * TILE, (i / self.tiles_x) * TILE);
            t.iter().enumerate().filter(|(_, s)| **s).map(move |(j, _)| (c0 + j % TILE, r0 + j / TILE))
        })
    }

    /// Paints pixel (`col`, `row`) of `class` water.
    pub(crate) fn clear(&mut self, class: MaskClass, col: usize, row: usize) {
        let (layer, count) = match class {
            MaskClass::Water => return,
            MaskClass::Structure => (&mut self.tiles, 1),
            MaskClass::Vessel => (&mut self.vessel_tiles, 2),
        };
        let Some(Some(tile)) = layer.get_mut((row / TILE) * self.tiles_x + col / TILE) else { return };
        let cell = &mut tile[(row % TILE) * TILE + col % TILE];
        if *cell {
            *cell = false;
            self.class_counts[count] -= 1;
            self.class_counts[0] += 1;
        }
    }

    /// Whether `p` lies on the map at all.
    pub fn contains(&self, p: Point2) -> bool {
        let (c, r) = self.transform.ned_to_pixel(p);
        c > -0.5 && r > -0.5 && c < self.width as f64 - 0.5 && r < self.height as f64 - 0.5
    }

    /// Tiles holding structure, of all tiles (what the tiling saves).
    pub fn stored_tiles(&self) -> (usize, usize) {
        (self.tiles.iter().filter(|t| t.is_some()).count(), self.tiles.len())
    }

    /// NED corners of the image, clockwise from the top-left.
    pub fn corners(&self) -> [Point2; 4] {
        let (w, h) = (self.width as f64 - 0.5, self.height as f64 - 0.5);
        [(-0.5, -0.5), (w, -0.5), (w, h), (-0.5, h)].map(|(c, r)| self.transform.pixel_to_ned(c, r))
    }

    /// A copy of the map moved rigidly by `shift` (NED metres) and turned by `angle` about
    /// `centre`: what a wrong georeference gives.
    pub fn moved(&self, shift: Point2, angle: f64, centre: Point2) -> Self {
        let t = &self.transform;
        let origin = centre + (t.origin - centre).rotate(angle) + shift;
        let transform =
            PixelTransform { origin, column_step: t.column_step.rotate(angle), row_step: t.row_step.rotate(angle) };
        Self { transform, ..self.clone() }
    }

    /// A north-up preview of at most `max_side` pixels a side: structure white, else blue.
    pub fn preview(&self, max_side: u32) -> image::RgbImage {
        let step = (self.width.max(self.height) as f64 / max_side.max(1) as f64).max(1.0);
        let (w, h) = ((self.width as f64 / step).ceil() as u32, (self.height as f64 / step).ceil() as u32);
        image::RgbImage::from_fn(w.max(1), h.max(1), |x, y| {
            let p = self.transform.pixel_to_ned((x as f64 + 0.5) * step - 0.5, (y as f64 + 0.5) * step - 0.5);
            image::Rgb(if self.structure_at(p) { MaskClass::Structure.rgb() } else { MaskClass::Water.rgb() })
        })
    }
}
