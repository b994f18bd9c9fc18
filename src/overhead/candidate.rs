//! The candidate overhead image: the sonar's field-of-view footprint carved out of the mask at
//! the current estimate and resampled to a grid in the sonar frame, with the keyframe's CFAR
//! points rasterised on the same grid. One function for SLAM, the live runtime and training.

use super::mask::OverheadMap;
use crate::geometry::{Point2, Pose2};
pub use crate::sonar::Fan;

/// Cells across the fan (port to starboard) and along it (far range to near).
pub const CANDIDATE_COLUMNS: usize = 256;
pub const CANDIDATE_ROWS: usize = 128;

/// The grid in the sonar frame covering the fan's Cartesian footprint: rows run from the far
/// range (row 0) to the sonar, columns from port to starboard.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct SonarGrid {
    pub fan: Fan,
    y_min: f64,
    /// Cell size along the range axis and across it, metres.
    pub cell_x: f64,
    pub cell_y: f64,
}

impl SonarGrid {
    pub fn new(fan: Fan) -> Self {
        let y_min = fan.range_m * fan.min_bearing.sin().min(0.0);
        let y_max = fan.range_m * fan.max_bearing.sin().max(0.0);
        Self {
            fan,
            y_min,
            cell_x: fan.range_m / CANDIDATE_ROWS as f64,
            cell_y: (y_max - y_min) / CANDIDATE_COLUMNS as f64,
        }
    }

    pub fn cell_centre(&self, col: usize, row: usize) -> Point2 {
        Point2::new(self.fan.range_m - (row as f64 + 0.5) * self.cell_x, self.y_min + (col as f64 + 0.5) * self.cell_y)
    }

    /// The cell holding a sonar-frame point, if on the grid.
    pub fn cell_of(&self, p: Point2) -> Option<(usize, usize)> {
        let row = (self.fan.range_m - p.x) / self.cell_x;
        let col = (p.y - self.y_min) / self.cell_y;
        (row >= 0.0 && col >= 0.0 && row < CANDIDATE_ROWS as f64 && col < CANDIDATE_COLUMNS as f64)
            .then_some((col as usize, row as usize))
    }
}

/// Cell values of the two images, row-major (`row * CANDIDATE_COLUMNS + col`).
#[derive(Debug, Clone, PartialEq)]
pub struct CandidateImage {
    pub grid: SonarGrid,
    /// Where the sonar was taken to be when carving (map frame).
    pub sonar_pose: Pose2,
    /// 1 where the mask is static structure, 0 elsewhere. Carved over the whole grid, the
    /// corners beside the fan too: a registration searching around the carving pose needs the
    /// structure just outside the fan (`inside` masks the fan itself).
    pub structure: Vec<u8>,
    /// 1 where the image shows a vessel (it may have left, or another come, since).
    pub vessels: Vec<u8>,
    /// 1 where a CFAR point falls.
    pub cfar: Vec<u8>,
    /// 1 for cells inside the fan.
    pub inside: Vec<u8>,
    /// The CFAR points themselves, sonar frame.
    pub points: Vec<Point2>,
    /// Cells of the fan on the map at all.
    pub on_map: usize,
}

/// Carves the footprint of `fan` at `sonar_pose` (map frame) out of `map` and rasterises the
/// sonar-frame `points` on the same grid.
pub fn carve(map: &OverheadMap, sonar_pose: Pose2, fan: Fan, points: &[Point2]) -> CandidateImage {
    let grid = SonarGrid::new(fan);
    let n = CANDIDATE_COLUMNS * CANDIDATE_ROWS;
    let (mut structure, mut vessels, mut inside, mut cfar) = (vec![0u8; n], vec![0u8; n], vec![0u8; n], vec![0u8; n]);
    let mut on_map = 0;
    for row in 0..CANDIDATE_ROWS {
        for col in 0..CANDIDATE_COLUMNS {
            let p = grid.cell_centre(col, row);
            let i = row * CANDIDATE_COLUMNS + col;
            let q = sonar_pose.transform_point(p);
            structure[i] = map.structure_at(q) as u8;
            vessels[i] = map.vessel_at(q) as u8;
            if fan.contains(p.x, p.y) {
                inside[i] = 1;
                on_map += map.contains(q) as usize;
            }
        }
    }
    for p in points {
        if let Some((col, row)) = grid.cell_of(*p) {
            cfar[row * CANDIDATE_COLUMNS + col] = 1;
        }
    }
    CandidateImage { grid, sonar_pose, structure, vessels, cfar, inside, points: points.to_vec(), on_map }
}

/// Centres of the cells of `structure` (row-major on `grid`, 1 = structure) on its outline:
/// those with a 4-neighbour that is not structure (the grid's own edge is not an outline);
/// only cells where `within` is 1, when given.
pub fn outline_points(grid: &SonarGrid, structure: &[u8], within: Option<&[u8]>) -> Vec<Point2> {
    let (w, h) = (CANDIDATE_COLUMNS, CANDIDATE_ROWS);
    let mut out = Vec::new();
    if structure.len() != w * h || within.is_some_and(|m| m.len() != w * h) {
        return out;
    }
    let open = |c: usize, r: usize| structure[r * w + c] == 0;
    for row in 0..h {
        for col in 0..w {
            let i = row * w + col;
            if structure[i] == 0 || within.is_some_and(|m| m[i] == 0) {
                continue;
            }
            let edge = (col > 0 && open(col - 1, row))
                || (col + 1 < w && open(col + 1, row))
                || (row > 0 && open(col, row - 1))
                || (row + 1 < h && open(col, row + 1));
            if edge {
                out.push(grid.cell_centre(col, row));
            }
        }
    }
    out
}

impl CandidateImage {
    /// Centres of the structure cells on the structure's outline, over the whole grid.
    pub fn outline_points(&self) -> Vec<Point2> {
        outline_points(&self.grid, &self.structure, None)
    }

    /// Centres of the vessel cells on the vessels' outline, over the whole grid.
    pub fn vessel_outline_points(&self) -> Vec<Point2> {
        outline_points(&self.grid, &self.vessels, None)
    }

    /// Share of the fan's cells that are structure.
    pub fn structure_share(&self) -> f64 {
        let inside = self.inside.iter().filter(|&&v| v == 1).count().max(1);
        let built = self.inside.iter().zip(&self.structure).filter(|&(&i, &s)| i == 1 && s == 1).count();
        built as f64 / inside as f64
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::overhead::mask::{MaskBuilder, PixelTransform};
    use crate::overhead::{Georeference, MaskClass};

    fn fan() -> Fan {
        Fan { min_bearing: -65f64.to_radians(), max_bearing: 65f64.to_radians(), range_m: 30.0 }
    }

    /// A 100 m map at 0.1 m/px with a wall along north = 20 m (all east).
    fn wall_map() -> OverheadMap {
        let georef = Georeference { latitude_deg: 40.0, longitude_deg: -74.0, x_axis_heading_deg: 0.0 };
        let t = PixelTransform {
            origin: Point2::new(50.0, -50.0),
            column_step: Point2::new(0.0, 0.1),
            row_step: Point2::new(-0.1, 0.0),
        };
        let mut b = MaskBuilder::new(georef, t, 1000, 1000);
        for r in 0..1000 {
            let north = 50.0 - r as f64 * 0.1;
            let class = if (20.0..22.0).contains(&north) { MaskClass::Structure } else { MaskClass::Water };
            b.push_row(std::iter::repeat_n(class, 1000));
        }
        b.finish()
    }

    #[test]
    fn carving_finds_the_wall_ahead_and_its_near_face() {
        let map = wall_map();
        let c = carve(&map, Pose2::new(0.0, 0.0, 0.0), fan(), &[Point2::new(20.0, 0.0), Point2::new(50.0, 0.0)]);
        assert_eq!(c.cfar.iter().filter(|&&v| v == 1).count(), 1, "the point beyond the range is off the grid");
        let outline = c.outline_points();
        assert!(!outline.is_empty());
        // The wall is 20..22 m ahead: its outline cells lie on both faces, none elsewhere.
        assert!(outline.iter().all(|p| (19.5..22.5).contains(&p.x)), "{:?}", &outline[..3]);
        assert!(outline.iter().any(|p| p.x < 20.5) && outline.iter().any(|p| p.x > 21.5));
        // Facing south, the sonar sees no structure.
        let away = carve(&map, Pose2::new(0.0, 0.0, std::f64::consts::PI), fan(), &[]);
        assert_eq!(away.structure_share(), 0.0);
        assert_eq!(away.on_map, c.on_map);
    }

    #[test]
    fn every_cell_maps_back_to_itself() {
        let g = SonarGrid::new(fan());
        for (col, row) in [(0, 0), (255, 127), (128, 64), (17, 99)] {
            assert_eq!(g.cell_of(g.cell_centre(col, row)), Some((col, row)));
        }
        assert_eq!(g.cell_of(Point2::new(-1.0, 0.0)), None);
        assert_eq!(g.cell_of(Point2::new(31.0, 0.0)), None);
    }
}
