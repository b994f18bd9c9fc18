//! Detections to points: (row, beam) to (range, bearing) with the ping's own bearing table and
//! range resolution, to x, y in the sonar frame (elevation unknown: points in the plane), to
//! the vehicle frame through the sonar's mounting; then voxel down-sampling and radius outlier
//! removal.

use crate::geometry::{Point2, Pose2};
use crate::sonar::PolarImage;
use kiddo::{ImmutableKdTree, SquaredEuclidean};
use serde::{Deserialize, Serialize};
use std::collections::BTreeMap;

#[derive(Debug, Clone, Copy, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields, default)]
pub struct ProjectionConfig {
    /// Sonar head in the vehicle frame (FRD): forward, starboard offsets (m) and yaw (deg).
    pub sonar_x_m: f64,
    pub sonar_y_m: f64,
    pub sonar_yaw_deg: f64,
    /// Points nearer than this are the vehicle or ringing.
    pub min_range_m: f64,
    pub voxel_size_m: f64,
    pub outlier_radius_m: f64,
    /// Neighbours (other points) needed within the radius to keep a point.
    pub outlier_min_neighbours: usize,
    /// Keep only the leading edge of each run of detections along a beam. A wall or hull
    /// returns over a band of slant ranges (its parts at other depths); the leading edge is the
    /// part level with the sonar, whose slant range is its horizontal range, so this removes
    /// the range bias of putting the whole band in the plane.
    pub leading_edges_only: bool,
    /// Detections closer than this behind a kept one belong to its run, metres.
    pub edge_gap_m: f64,
}

impl Default for ProjectionConfig {
    fn default() -> Self {
        Self {
            sonar_x_m: 0.25,
            sonar_y_m: 0.0,
            sonar_yaw_deg: 0.0,
            min_range_m: 1.0,
            voxel_size_m: 0.5,
            outlier_radius_m: 1.0,
            outlier_min_neighbours: 2,
            leading_edges_only: true,
            edge_gap_m: 1.0,
        }
    }
}

pub struct Projector {
    config: ProjectionConfig,
    mounting: Pose2,
}

impl Projector {
    pub fn new(config: ProjectionConfig) -> Self {
        let mounting = Pose2::new(config.sonar_x_m, config.sonar_y_m, config.sonar_yaw_deg.to_radians());
        Self { config, mounting }
    }

    /// The sonar head in the vehicle frame.
    pub fn mounting(&self) -> Pose2 {
        self.mounting
    }

    /// Detections of `img` as points in the vehicle frame, down-sampled and filtered.
    pub fn project(&self, img: &PolarImage, detections: &[(usize, usize)]) -> Vec<Point2> {
        self.filter(&self.points(img, detections))
    }

    /// Voxel down-sampling, then radius outlier removal.
    pub fn filter(&self, points: &[Point2]) -> Vec<Point2> {
        let down = voxel_downsample(points, self.config.voxel_size_m);
        remove_radius_outliers(&down, self.config.outlier_radius_m, self.config.outlier_min_neighbours)
    }

    /// Detections of `img` as points in the vehicle frame, unfiltered.
    pub fn points(&self, img: &PolarImage, detections: &[(usize, usize)]) -> Vec<Point2> {
        let edges;
        let detections = if self.config.leading_edges_only {
            edges =
                leading_edges(detections, img.n_beams, (self.config.edge_gap_m / img.range_resolution).ceil() as usize);
            &edges[..]
        } else {
            detections
        };
        let raw: Vec<Point2> = detections
            .iter()
            .filter_map(|&(row, beam)| {
                let r = img.range_of_row(row);
                let b = *img.bearings.get(beam)?;
                (r >= self.config.min_range_m)
                    .then(|| self.mounting.transform_point(Point2::new(r * b.cos(), r * b.sin())))
            })
            .collect();
        let down = voxel_downsample(&raw, self.config.voxel_size_m);
        remove_radius_outliers(&down, self.config.outlier_radius_m, self.config.outlier_min_neighbours)
    }
}

/// The first detection of each run along every beam; `detections` in row-major order.
pub fn leading_edges(detections: &[(usize, usize)], n_beams: usize, gap_rows: usize) -> Vec<(usize, usize)> {
    let mut last: Vec<Option<usize>> = vec![None; n_beams];
    let mut out = Vec::new();
    for &(row, beam) in detections {
        let Some(slot) = last.get_mut(beam) else { continue };
        if slot.is_none_or(|r| row > r.saturating_add(gap_rows)) {
            out.push((row, beam));
        }
        *slot = Some(row);
    }
    out
}

/// One point per occupied voxel: the centroid of its points. Deterministic order (by voxel).
pub fn voxel_downsample(points: &[Point2], size: f64) -> Vec<Point2> {
    if size <= 0.0 {
        return points.to_vec();
    }
    let mut cells: BTreeMap<(i64, i64), (f64, f64, usize)> = BTreeMap::new();
    for p in points {
        let key = ((p.x / size).floor() as i64, (p.y / size).floor() as i64);
        let c = cells.entry(key).or_insert((0.0, 0.0, 0));
        c.0 += p.x;
        c.1 += p.y;
        c.2 += 1;
    }
    cells.values().map(|&(x, y, n)| Point2::new(x / n as f64, y / n as f64)).collect()
}

/// Keeps points with at least `min_neighbours` other points within `radius`.
pub fn remove_radius_outliers(points: &[Point2], radius: f64, min_neighbours: usize) -> Vec<Point2> {
    if min_neighbours == 0 || points.is_empty() {
        return points.to_vec();
    }
    let Some(tree) = kd_tree(points) else { return Vec::new() };
    points
        .iter()
        .filter(|p| {
            tree.query(&[p.x, p.y]).within::<SquaredEuclidean<f64>>(radius * radius).execute().len() > min_neighbours
        })
        .copied()
        .collect()
}

/// A k-d tree over points (items are indices into `points`); `None` for no points.
pub fn kd_tree(points: &[Point2]) -> Option<ImmutableKdTree<f64, 2>> {
    let entries: Vec<[f64; 2]> = points.iter().filter(|p| p.is_finite()).map(|p| [p.x, p.y]).collect();
    if entries.len() != points.len() || entries.is_empty() {
        return None;
    }
    ImmutableKdTree::new_from_slice(&entries).ok()
}
