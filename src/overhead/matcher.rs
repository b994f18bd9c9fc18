//! The global matcher: a local submap of sonar points (the last keyframes' CFAR points placed by
//! the SLAM's own relative poses) against the static-structure map over a wide window, the whole
//! harbour when nothing is known. It is a correlative matcher with branch and bound, as
//! Cartographer's fast correlative scan matcher: the map becomes a score grid (each cell the
//! likelihood of a return there, a Gaussian of the distance to the nearest structure), and a
//! pyramid of max-pooled copies of it, level `h` holding the best cell of each `2^h x 2^h`
//! block. A candidate translation at level `h` stands for `2^h x 2^h` translations, and its
//! score over the pooled grid bounds theirs: the search descends only where the bound beats what
//! has been found. It returns the best few distinct hypotheses, ranked, never the best alone, so
//! that the caller can tell a clear answer from a repetitive marina's several equal ones.
//!
//! Pure and deterministic: the same map, points and window give the same hypotheses.
#![warn(missing_docs)]

use super::grid::MaskClass;
use super::mask::OverheadMap;
use crate::geometry::{Mat3, Point2, Pose2, Tangent, wrap_angle};
use serde::{Deserialize, Serialize};

#[derive(Debug, Clone, Copy, PartialEq, Serialize, Deserialize)]
/// The global matcher's settings (`[slam.localisation.matcher]`).
#[serde(deny_unknown_fields, default)]
pub struct MatcherConfig {
    /// Cell size of the score grid, metres.
    pub resolution_m: f64,
    /// How far a return may lie from the mapped structure and still score (the score's
    /// Gaussian sigma), metres: the sonar's points lie within a few decimetres of a structure's
    /// waterline, the map's edge within its own resolution and georeference.
    pub score_sigma_m: f64,
    /// Levels of the pyramid above the score grid: the coarsest candidate covers
    /// `2^levels` cells a side.
    pub levels: usize,
    /// Angular step, degrees (0: the resolution over the submap's radius, so that the farthest
    /// point moves about one cell a step).
    pub angular_step_deg: f64,
    /// Hypotheses scoring below this (the mean likelihood over the points, 0 to 1) are none.
    pub min_score: f64,
    /// How many distinct hypotheses to return at most, and what makes two distinct: farther
    /// apart than this, or turned by more than this.
    pub hypotheses: usize,
    /// Distinct when the positions are farther apart than this, metres.
    pub distinct_m: f64,
    /// Distinct when the headings differ by more than this, degrees.
    pub distinct_deg: f64,
}

impl Default for MatcherConfig {
    fn default() -> Self {
        Self {
            resolution_m: 0.5,
            score_sigma_m: 0.75,
            levels: 6,
            angular_step_deg: 0.0,
            min_score: 0.3,
            hypotheses: 5,
            distinct_m: 4.0,
            distinct_deg: 10.0,
        }
    }
}

/// Where to look: translations within `half_extent_m` (north, east) of `centre`'s position, or
/// the whole map when None; headings within `half_angle_rad` of `centre`'s yaw, or all of them.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct SearchWindow {
    /// The window's centre: a prior pose of the submap's frame in the map frame.
    pub centre: Pose2,
    /// Half the window's size (north, east), metres; None: the whole map.
    pub half_extent_m: Option<[f64; 2]>,
    /// Half the window's heading range, rad; None: every heading.
    pub half_angle_rad: Option<f64>,
}

impl SearchWindow {
    /// The whole harbour at every heading: nothing known.
    pub fn everywhere() -> Self {
        Self { centre: Pose2::IDENTITY, half_extent_m: None, half_angle_rad: None }
    }
}

/// One answer: the submap's pose in the map frame, its score (mean likelihood of its points),
/// and a covariance from the score's fall-off around it.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct Hypothesis {
    /// The submap frame's pose in the map frame.
    pub pose: Pose2,
    /// The mean likelihood of the submap's points at that pose, 0 to 1.
    pub score: f64,
    /// The score-weighted spread of the poses around it (north, east, yaw), plus the grid's
    /// quantisation.
    pub covariance: Mat3,
}

/// A grid of scores (0 to 255) over the map's extent, north rows, east columns.
#[derive(Debug, Clone)]
struct ScoreGrid {
    rows: usize,
    cols: usize,
    cells: Vec<u8>,
}

impl ScoreGrid {
    fn at(&self, row: i64, col: i64) -> u8 {
        if row < 0 || col < 0 || row as usize >= self.rows || col as usize >= self.cols {
            return 0;
        }
        self.cells[row as usize * self.cols + col as usize]
    }

    /// Each cell the best of the `2 step x 2 step` block from it (this grid pooling `step`).
    fn pooled(&self, step: i64) -> ScoreGrid {
        let mut cells = vec![0u8; self.cells.len()];
        for r in 0..self.rows {
            for c in 0..self.cols {
                let (ri, ci) = (r as i64, c as i64);
                cells[r * self.cols + c] = self
                    .at(ri, ci)
                    .max(self.at(ri + step, ci))
                    .max(self.at(ri, ci + step))
                    .max(self.at(ri + step, ci + step));
            }
        }
        ScoreGrid { rows: self.rows, cols: self.cols, cells }
    }
}

/// The map's score grid and its pyramid, built once per map.
pub struct CorrelativeMatcher {
    config: MatcherConfig,
    /// NED of cell (0, 0)'s corner.
    origin: Point2,
    /// Level 0 is the score grid; level `h` pools `2^h` cells.
    pyramid: Vec<ScoreGrid>,
    /// The waterline's cells (row, column) bucketed by `BUCKET` cells, for what a view predicts.
    waterline: std::collections::HashMap<(i64, i64), Vec<(i64, i64)>>,
}

/// Side of the waterline's buckets, in cells.
const BUCKET: i64 = 16;

/// A sonar view of the submap: the sonar's pose in the submap's frame and its field of view.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct View {
    /// The sonar's pose in the submap's frame.
    pub sonar: Pose2,
    /// What the sonar covers from there (aperture and range).
    pub fan: crate::sonar::Fan,
}

/// A discretised submap at one heading: each point's cell relative to the translation's.
struct RotatedSubmap {
    angle: f64,
    cells: Vec<(i64, i64)>,
}

#[derive(Debug, Clone, Copy)]
struct Candidate {
    angle: usize,
    row: i64,
    col: i64,
    /// The sum of the points' (pooled) scores.
    score: u32,
}

impl CorrelativeMatcher {
    /// Builds the score grid of `map`'s static structure and its max-pooled pyramid.
    pub fn new(map: &OverheadMap, config: MatcherConfig) -> Self {
        let r = config.resolution_m.max(0.05);
        let corners = map.corners();
        let lo = corners
            .iter()
            .fold(Point2::new(f64::INFINITY, f64::INFINITY), |a, p| Point2::new(a.x.min(p.x), a.y.min(p.y)));
        let hi = corners
            .iter()
            .fold(Point2::new(f64::NEG_INFINITY, f64::NEG_INFINITY), |a, p| Point2::new(a.x.max(p.x), a.y.max(p.y)));
        let (rows, cols) = (((hi.x - lo.x) / r).ceil().max(1.0) as usize, ((hi.y - lo.y) / r).ceil().max(1.0) as usize);
        let mut occupied = vec![false; rows * cols];
        for (c, row) in map.pixels_of(MaskClass::Structure) {
            let p = map.transform.pixel_to_ned(c as f64, row as f64);
            let (i, j) = (((p.x - lo.x) / r).floor(), ((p.y - lo.y) / r).floor());
            if i >= 0.0 && j >= 0.0 && (i as usize) < rows && (j as usize) < cols {
                occupied[i as usize * cols + j as usize] = true;
            }
        }
        // The sonar hears a structure's waterline, not its inside: only structure cells beside
        // water count (a quay's land behind its face would otherwise fit any submap).
        let at = |i: i64, j: i64| {
            i >= 0 && j >= 0 && (i as usize) < rows && (j as usize) < cols && occupied[i as usize * cols + j as usize]
        };
        let outline: Vec<(i64, i64)> = (0..rows as i64)
            .flat_map(|i| (0..cols as i64).map(move |j| (i, j)))
            .filter(|&(i, j)| at(i, j) && !(at(i - 1, j) && at(i + 1, j) && at(i, j - 1) && at(i, j + 1)))
            .collect();
        // The likelihood of a return at each cell: a Gaussian of its distance to the nearest
        // outline cell, stamped around each (out to 3 sigma).
        let sigma = config.score_sigma_m.max(0.05);
        let reach = (3.0 * sigma / r).ceil() as i64;
        let kernel: Vec<(i64, i64, u8)> = (-reach..=reach)
            .flat_map(|di| (-reach..=reach).map(move |dj| (di, dj)))
            .filter_map(|(di, dj)| {
                let d2 = ((di * di + dj * dj) as f64) * r * r;
                let v = (255.0 * (-d2 / (2.0 * sigma * sigma)).exp()).round();
                (v >= 1.0).then_some((di, dj, v as u8))
            })
            .collect();
        let mut cells = vec![0u8; rows * cols];
        for &(i, j) in &outline {
            for &(di, dj, v) in &kernel {
                let (a, b) = (i + di, j + dj);
                if a >= 0 && b >= 0 && (a as usize) < rows && (b as usize) < cols {
                    let cell = &mut cells[a as usize * cols + b as usize];
                    *cell = (*cell).max(v);
                }
            }
        }
        let mut pyramid = vec![ScoreGrid { rows, cols, cells }];
        for h in 1..=config.levels {
            let next = pyramid[h - 1].pooled(1 << (h - 1));
            pyramid.push(next);
        }
        let mut waterline: std::collections::HashMap<(i64, i64), Vec<(i64, i64)>> = Default::default();
        for &(i, j) in &outline {
            waterline.entry((i.div_euclid(BUCKET), j.div_euclid(BUCKET))).or_default().push((i, j));
        }
        Self { config, origin: lo, pyramid, waterline }
    }

    /// How much of the waterline the map predicts the sonar saw, had the submap been at `pose`,
    /// lies within `near_m` of one of its `points` (both in the submap's frame): in each view,
    /// the nearest waterline along each degree of bearing within 90 % of the fan's range (what
    /// is behind it is hidden), over the views together. A hypothesis that puts the vehicle
    /// where the map has structure the sonar never heard is not where the vehicle is, however
    /// well its returns fit; a repetitive marina's shifted twin differs from the truth there,
    /// where the repetition ends. None when the views predict no structure at all.
    pub fn predicted_seen(&self, pose: &Pose2, views: &[View], points: &[Point2], near_m: f64) -> Option<f64> {
        let r = self.config.resolution_m.max(0.05);
        let cell_of = |p: Point2| ((p.x / near_m).floor() as i64, (p.y / near_m).floor() as i64);
        let heard: std::collections::HashSet<(i64, i64)> = points.iter().map(|&p| cell_of(p)).collect();
        let near = |p: Point2| {
            let (a, b) = cell_of(p);
            (-1..=1).any(|da| (-1..=1).any(|db| heard.contains(&(a + da, b + db))))
        };
        let mut predicted = std::collections::BTreeSet::new();
        for v in views {
            let sonar = pose.compose(&v.sonar);
            let range = 0.9 * v.fan.range_m;
            let centre = (sonar.translation() - self.origin).scale(1.0 / r);
            let reach = (range / r / BUCKET as f64).ceil() as i64 + 1;
            let (bi, bj) = ((centre.x as i64).div_euclid(BUCKET), (centre.y as i64).div_euclid(BUCKET));
            let to_sonar = sonar.inverse();
            // Per degree of bearing: the nearest waterline cells (within a cell of the nearest).
            let mut nearest: std::collections::BTreeMap<i64, (f64, Vec<(i64, i64)>)> = Default::default();
            for di in -reach..=reach {
                for dj in -reach..=reach {
                    let Some(cells) = self.waterline.get(&(bi + di, bj + dj)) else { continue };
                    for &(i, j) in cells {
                        let p = self.origin + Point2::new((i as f64 + 0.5) * r, (j as f64 + 0.5) * r);
                        let q = to_sonar.transform_point(p);
                        if !v.fan.contains(q.x, q.y) || q.norm() > range {
                            continue;
                        }
                        let bin = q.y.atan2(q.x).to_degrees().floor() as i64;
                        let d = q.norm();
                        let entry = nearest.entry(bin).or_insert((f64::INFINITY, Vec::new()));
                        if d < entry.0 - r {
                            *entry = (d, vec![(i, j)]);
                        } else if d <= entry.0 + r {
                            entry.0 = entry.0.min(d);
                            entry.1.push((i, j));
                        }
                    }
                }
            }
            predicted.extend(nearest.into_values().flat_map(|(_, cells)| cells));
        }
        if predicted.is_empty() {
            return None;
        }
        let to_submap = pose.inverse();
        let seen = predicted
            .iter()
            .filter(|&&(i, j)| {
                near(to_submap.transform_point(self.origin + Point2::new((i as f64 + 0.5) * r, (j as f64 + 0.5) * r)))
            })
            .count();
        Some(seen as f64 / predicted.len() as f64)
    }

    /// The settings it was built with.
    pub fn config(&self) -> &MatcherConfig {
        &self.config
    }

    /// The ranked distinct hypotheses for `points` (in the submap's own frame) within `window`,
    /// best first; empty when none scores `min_score`.
    pub fn search(&self, points: &[Point2], window: &SearchWindow) -> Vec<Hypothesis> {
        if points.is_empty() {
            return Vec::new();
        }
        let c = &self.config;
        let r = c.resolution_m.max(0.05);
        let radius = points.iter().map(|p| p.norm()).fold(0.0, f64::max).max(r);
        let step =
            if c.angular_step_deg > 0.0 { c.angular_step_deg.to_radians() } else { (r / radius).clamp(0.002, 0.05) };
        let angles: Vec<f64> = match window.half_angle_rad {
            Some(half) => {
                let n = (half.max(0.0) / step).ceil() as i64;
                (-n..=n).map(|k| wrap_angle(window.centre.yaw + k as f64 * step)).collect()
            }
            None => {
                let n = (std::f64::consts::TAU / step).ceil() as usize;
                (0..n).map(|k| wrap_angle(k as f64 * std::f64::consts::TAU / n as f64)).collect()
            }
        };
        let submaps: Vec<RotatedSubmap> = angles
            .iter()
            .map(|&angle| RotatedSubmap {
                angle,
                cells: points
                    .iter()
                    .map(|p| {
                        let q = p.rotate(angle);
                        ((q.x / r).floor() as i64, (q.y / r).floor() as i64)
                    })
                    .collect(),
            })
            .collect();
        let base = &self.pyramid[0];
        let (rows, cols) = match window.half_extent_m {
            Some([hn, he]) => {
                let lo = (window.centre.translation() - self.origin).scale(1.0 / r);
                let (hn, he) = (hn / r, he / r);
                (
                    ((lo.x - hn).floor() as i64, (lo.x + hn).ceil() as i64),
                    ((lo.y - he).floor() as i64, (lo.y + he).ceil() as i64),
                )
            }
            None => ((0, base.rows as i64), (0, base.cols as i64)),
        };
        let top = self.pyramid.len() - 1;
        let w = 1i64 << top;
        let mut candidates = Vec::new();
        for a in 0..submaps.len() {
            let mut row = rows.0;
            while row <= rows.1 {
                let mut col = cols.0;
                while col <= cols.1 {
                    candidates.push(self.scored(&submaps, top, a, row, col));
                    col += w;
                }
                row += w;
            }
        }
        let mut found: Vec<Candidate> = Vec::new();
        let full = 255 * points.len() as u32;
        let min = (c.min_score * full as f64).ceil() as u32;
        self.descend(&submaps, top, candidates, (rows, cols), min, &mut found, step, r);
        found
            .iter()
            .map(|f| {
                let pose = Pose2::new(
                    self.origin.x + f.row as f64 * r,
                    self.origin.y + f.col as f64 * r,
                    submaps[f.angle].angle,
                );
                Hypothesis {
                    pose,
                    score: f.score as f64 / full as f64,
                    covariance: self.covariance(&submaps, f, step, r),
                }
            })
            .collect()
    }

    fn scored(&self, submaps: &[RotatedSubmap], level: usize, angle: usize, row: i64, col: i64) -> Candidate {
        let grid = &self.pyramid[level];
        let score = submaps[angle].cells.iter().map(|&(i, j)| grid.at(i + row, j + col) as u32).sum();
        Candidate { angle, row, col, score }
    }

    /// Depth first, best child first; a candidate whose bound does not beat the worst kept
    /// hypothesis (or `min`) is not opened.
    #[allow(clippy::too_many_arguments)]
    fn descend(
        &self,
        submaps: &[RotatedSubmap],
        level: usize,
        mut candidates: Vec<Candidate>,
        window: ((i64, i64), (i64, i64)),
        min: u32,
        found: &mut Vec<Candidate>,
        step: f64,
        r: f64,
    ) {
        candidates.sort_by(|a, b| b.score.cmp(&a.score).then((a.angle, a.row, a.col).cmp(&(b.angle, b.row, b.col))));
        for c in candidates {
            let threshold = if found.len() >= self.config.hypotheses { found[found.len() - 1].score } else { min };
            if c.score < threshold.max(min) || (found.len() >= self.config.hypotheses && c.score == threshold) {
                return;
            }
            if level == 0 {
                self.keep(found, c, step, r);
                continue;
            }
            let half = 1i64 << (level - 1);
            let children = [(0, 0), (half, 0), (0, half), (half, half)]
                .into_iter()
                .map(|(dr, dc)| (c.row + dr, c.col + dc))
                .filter(|&(row, col)| row <= window.0.1 && col <= window.1.1)
                .map(|(row, col)| self.scored(submaps, level - 1, c.angle, row, col))
                .collect();
            self.descend(submaps, level - 1, children, window, min, found, step, r);
        }
    }

    /// Adds a leaf to the hypotheses unless a better one lies within the distinct radius;
    /// replaces the worse ones that do.
    fn keep(&self, found: &mut Vec<Candidate>, c: Candidate, step: f64, r: f64) {
        let near = |a: &Candidate| {
            let d = ((a.row - c.row) as f64).hypot((a.col - c.col) as f64) * r;
            let turn = (a.angle as f64 - c.angle as f64).abs() * step;
            d < self.config.distinct_m && turn.min(std::f64::consts::TAU - turn) < self.config.distinct_deg.to_radians()
        };
        if found.iter().any(|a| near(a) && a.score >= c.score) {
            return;
        }
        found.retain(|a| !near(a));
        found.push(c);
        found.sort_by(|a, b| b.score.cmp(&a.score).then((a.angle, a.row, a.col).cmp(&(b.angle, b.row, b.col))));
        found.truncate(self.config.hypotheses);
    }

    /// The spread of the score's likelihood over the cells and headings next to `f`: each
    /// neighbour weighted by exp(n (s - s_best)), `n` a tenth of the points (neighbouring
    /// returns off one structure are not independent), plus the grid's own quantisation.
    fn covariance(&self, submaps: &[RotatedSubmap], f: &Candidate, step: f64, r: f64) -> Mat3 {
        let n = submaps[f.angle].cells.len() as f64;
        let best = f.score as f64 / (255.0 * n);
        let (mut sum, mut weight) = (Mat3::zeros(), 0.0);
        for da in -2i64..=2 {
            let a = f.angle as i64 + da;
            if a < 0 || a as usize >= submaps.len() {
                continue;
            }
            for dr in -3i64..=3 {
                for dc in -3i64..=3 {
                    let s = self.scored(submaps, 0, a as usize, f.row + dr, f.col + dc).score as f64 / (255.0 * n);
                    let w = ((s - best) * n / 10.0).exp();
                    let e = Tangent::new(dr as f64 * r, dc as f64 * r, da as f64 * step);
                    sum += e * e.transpose() * w;
                    weight += w;
                }
            }
        }
        let quantisation = Mat3::from_diagonal(&Tangent::new(r * r / 12.0, r * r / 12.0, step * step / 12.0));
        sum / weight.max(1e-12) + quantisation
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::overhead::Georeference;
    use crate::overhead::mask::{MaskBuilder, PixelTransform};

    /// A 200 m square map at 0.1 m/px painted by `structure(north, east)`.
    fn map(structure: impl Fn(f64, f64) -> bool) -> OverheadMap {
        let georef = Georeference { latitude_deg: 40.0, longitude_deg: -74.0, x_axis_heading_deg: 0.0 };
        let res = 0.1;
        let n = 2000;
        let transform = PixelTransform {
            origin: Point2::new(100.0 - res / 2.0, -100.0 + res / 2.0),
            column_step: Point2::new(0.0, res),
            row_step: Point2::new(-res, 0.0),
        };
        let mut b = MaskBuilder::new(georef, transform, n, n);
        for row in 0..n {
            let classes = (0..n).map(|col| {
                let p = transform.pixel_to_ned(col as f64, row as f64);
                if structure(p.x, p.y) { MaskClass::Structure } else { MaskClass::Water }
            });
            b.push_row(classes);
        }
        b.finish()
    }

    /// An irregular harbour: a quay, three piers of different lengths, a breakwater bend.
    fn harbour(n: f64, e: f64) -> bool {
        let quay = (n - 80.0).abs() < 0.5 && e.abs() < 90.0;
        let pier = |e0: f64, len: f64| (e - e0).abs() < 0.6 && n < 80.0 && n > 80.0 - len;
        let breakwater = ((n + 40.0) - 0.5 * (e - 20.0)).abs() < 0.7 && e > -30.0 && e < 70.0;
        quay || pier(-50.0, 30.0) || pier(-10.0, 55.0) || pier(40.0, 20.0) || breakwater
    }

    /// The structure a sonar at `pose` would hear within `range` m: the map's own structure
    /// points there, in the vehicle frame, thinned to one every 0.5 m.
    fn submap(m: &OverheadMap, pose: Pose2, range: f64) -> Vec<Point2> {
        let inv = pose.inverse();
        let mut pts = Vec::new();
        let mut n = -range;
        while n <= range {
            let mut e = -range;
            while e <= range {
                let p = pose.translation() + Point2::new(n, e);
                if Point2::new(n, e).norm() <= range && m.structure_at(p) {
                    pts.push(inv.transform_point(p));
                }
                e += 0.5;
            }
            n += 0.5;
        }
        pts
    }

    #[test]
    fn the_whole_harbour_at_every_heading_finds_the_pose_first() {
        let m = map(harbour);
        let matcher = CorrelativeMatcher::new(&m, MatcherConfig::default());
        let truth = Pose2::new(55.0, -20.0, 0.7);
        let points = submap(&m, truth, 40.0);
        assert!(points.len() > 100, "{}", points.len());
        let found = matcher.search(&points, &SearchWindow::everywhere());
        assert!(!found.is_empty());
        let best = found[0];
        let d = best.pose.translation().distance(truth.translation());
        let turn = wrap_angle(best.pose.yaw - truth.yaw).abs().to_degrees();
        assert!(d < 0.8 && turn < 1.5, "{best:?} against {truth:?}");
        assert!(best.score > 0.8, "{}", best.score);
        // Distinct and ranked; the covariance is a covariance and covers the error.
        for w in found.windows(2) {
            assert!(w[0].score >= w[1].score);
            assert!(
                w[0].pose.translation().distance(w[1].pose.translation()) >= 4.0
                    || wrap_angle(w[0].pose.yaw - w[1].pose.yaw).abs() >= 10f64.to_radians()
            );
        }
        let cov = best.covariance;
        assert!(cov.symmetric_eigenvalues().iter().all(|&v| v > 0.0), "{cov}");
        assert!(d <= 3.0 * (cov[(0, 0)] + cov[(1, 1)]).sqrt(), "{d} {cov}");
    }

    #[test]
    fn a_compass_window_gives_the_same_answer_and_a_far_window_none_as_good() {
        let m = map(harbour);
        let matcher = CorrelativeMatcher::new(&m, MatcherConfig::default());
        let truth = Pose2::new(60.0, 5.0, -2.0);
        let points = submap(&m, truth, 40.0);
        let compass = SearchWindow {
            centre: Pose2::new(0.0, 0.0, truth.yaw + 0.05),
            half_extent_m: None,
            half_angle_rad: Some(10f64.to_radians()),
        };
        let best = matcher.search(&points, &compass)[0];
        assert!(best.pose.translation().distance(truth.translation()) < 0.8, "{best:?}");
        // A prior 40 m off with a 10 m window holds no pose that explains the points as well.
        let away = SearchWindow {
            centre: Pose2::new(truth.x - 40.0, truth.y, truth.yaw),
            half_extent_m: Some([10.0, 10.0]),
            half_angle_rad: Some(5f64.to_radians()),
        };
        let elsewhere = matcher.search(&points, &away);
        assert!(elsewhere.iter().all(|h| h.score < best.score - 0.2), "{elsewhere:?}");
    }

    #[test]
    fn identical_piers_give_equal_hypotheses_one_pier_apart() {
        // Six identical piers 20 m apart off a long quay: a submap that sees one pier end and
        // nothing of the quay's ends is ambiguous, and the matcher says so with near-equal
        // scores one pier apart.
        let m = map(|n, e| {
            let quay = (n - 60.0).abs() < 0.5 && e.abs() < 95.0;
            let pier =
                ((e + 50.0).rem_euclid(20.0) - 10.0).abs() < 0.6 && n < 60.0 && n > 30.0 && e > -50.0 && e < 70.0;
            quay || pier
        });
        let matcher = CorrelativeMatcher::new(&m, MatcherConfig::default());
        let truth = Pose2::new(40.0, 0.0, 0.0);
        let points = submap(&m, truth, 15.0);
        let found = matcher.search(&points, &SearchWindow { half_angle_rad: Some(0.1), ..SearchWindow::everywhere() });
        assert!(found.len() >= 2, "{found:?}");
        assert!(found[1].score > 0.9 * found[0].score, "{found:?}");
        let apart = found[0].pose.translation().distance(found[1].pose.translation());
        assert!((apart - 20.0).abs() < 1.0, "{apart}");
    }

    #[test]
    fn a_submap_of_another_harbour_scores_low_and_nothing_is_not_searched() {
        let m = map(harbour);
        let matcher = CorrelativeMatcher::new(&m, MatcherConfig::default());
        // A ring of pilings this harbour does not have.
        let ring: Vec<Point2> = (0..120).map(|k| Point2::new(12.0, 0.0).rotate(k as f64 * 0.0524)).collect();
        let found = matcher.search(&ring, &SearchWindow::everywhere());
        assert!(found.iter().all(|h| h.score < 0.6), "{found:?}");
        assert!(matcher.search(&[], &SearchWindow::everywhere()).is_empty());
    }
}
