//! 2-D ICP: trimmed point-to-point on a k-d tree, returning the transform, fit quality,
//! overlap and an information matrix; and the global initial-guess search by consensus-set
//! maximisation over a bounded SE(2) window (a deterministic grid on a dilated occupancy
//! raster of the target).

use super::projection::kd_tree;
use crate::geometry::{Mat3, Point2, Pose2};
use kiddo::{ImmutableKdTree, SquaredEuclidean};
use serde::{Deserialize, Serialize};

#[derive(Debug, Clone, Copy, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields, default)]
pub struct IcpConfig {
    pub max_iterations: usize,
    /// Pairs farther apart than this are not correspondences, metres.
    pub max_correspondence_m: f64,
    /// Share of the remaining pairs kept (the closest), for robustness to partial overlap.
    pub trim_fraction: f64,
    /// Convergence: translation (m) and rotation (rad) change per iteration.
    pub epsilon_translation: f64,
    pub epsilon_rotation: f64,
    /// A source point "overlaps" when a target point lies within this distance, metres.
    pub overlap_distance_m: f64,
    /// Floor of the per-point noise used for the information matrix, metres.
    pub point_sigma_floor_m: f64,
    /// Share of the pairs counted as independent measurements in the information matrix.
    pub information_scale: f64,
}

impl Default for IcpConfig {
    fn default() -> Self {
        Self {
            max_iterations: 40,
            max_correspondence_m: 2.0,
            trim_fraction: 0.8,
            epsilon_translation: 1e-4,
            epsilon_rotation: 1e-5,
            overlap_distance_m: 0.5,
            point_sigma_floor_m: 0.1,
            information_scale: 0.3,
        }
    }
}

/// A point cloud prepared as a registration target: its k-d tree and, where the local shape
/// is a line (a wall, a hull side), its unit normal.
pub struct ScanTarget {
    pub points: Vec<Point2>,
    tree: ImmutableKdTree<f64, 2>,
    normals: Vec<Option<Point2>>,
}

/// Radius of the neighbourhood that defines a target point's normal, metres.
const NORMAL_RADIUS_M: f64 = 2.0;

impl ScanTarget {
    pub fn new(points: Vec<Point2>) -> Option<Self> {
        let tree = kd_tree(&points)?;
        let normals = points
            .iter()
            .map(|p| {
                let near = tree
                    .query(&[p.x, p.y])
                    .within::<SquaredEuclidean<f64>>(NORMAL_RADIUS_M * NORMAL_RADIUS_M)
                    .execute();
                if near.len() < 3 {
                    return None;
                }
                let pts: Vec<Point2> = near.iter().map(|n| points[n.item as usize]).collect();
                let c = pts.iter().fold(Point2::default(), |a, q| a + *q).scale(1.0 / pts.len() as f64);
                let (mut sxx, mut sxy, mut syy) = (0.0, 0.0, 0.0);
                for q in &pts {
                    let d = *q - c;
                    sxx += d.x * d.x;
                    sxy += d.x * d.y;
                    syy += d.y * d.y;
                }
                // Principal direction of the scatter; linear when one eigenvalue dominates.
                let half = 0.5 * (sxx - syy);
                let root = (half * half + sxy * sxy).sqrt();
                let (l1, l2) = (0.5 * (sxx + syy) + root, 0.5 * (sxx + syy) - root);
                if l1 <= 0.0 || l2 > 0.3 * l1 {
                    return None;
                }
                let angle = 0.5 * (2.0 * sxy).atan2(sxx - syy);
                Some(Point2::new(-angle.sin(), angle.cos()))
            })
            .collect();
        Some(Self { points, tree, normals })
    }

    /// Nearest target point and its squared distance.
    pub fn nearest(&self, p: Point2) -> (usize, f64) {
        let n = self.tree.query(&[p.x, p.y]).nearest_one::<SquaredEuclidean<f64>>().execute();
        (n.item as usize, n.distance)
    }

    /// Share of `source` points, transformed by `t`, with a target point within `d` metres.
    pub fn overlap(&self, source: &[Point2], t: &Pose2, d: f64) -> f64 {
        if source.is_empty() {
            return 0.0;
        }
        let hits = source.iter().filter(|p| self.nearest(t.transform_point(**p)).1 <= d * d).count();
        hits as f64 / source.len() as f64
    }
}

#[derive(Debug, Clone, Copy, PartialEq)]
pub struct IcpResult {
    /// Maps source points into the target frame.
    pub transform: Pose2,
    /// Root-mean-square distance of the kept pairs, metres.
    pub rmse: f64,
    pub overlap: f64,
    pub pairs: usize,
    pub iterations: usize,
    pub converged: bool,
    /// Information of the transform (tangent order x, y, theta, right perturbation).
    pub information: Mat3,
}

pub struct Icp {
    config: IcpConfig,
}

/// The rigid transform minimising the squared distances of the pairs (closed form in 2-D).
fn best_rigid(pairs: &[(Point2, Point2)]) -> Option<Pose2> {
    if pairs.len() < 3 {
        return None;
    }
    let n = pairs.len() as f64;
    let (ps, qs) = pairs.iter().fold((Point2::default(), Point2::default()), |(a, b), (p, q)| (a + *p, b + *q));
    let (pc, qc) = (ps.scale(1.0 / n), qs.scale(1.0 / n));
    let (mut sxx, mut sxy) = (0.0, 0.0);
    for (p, q) in pairs {
        let (a, b) = (*p - pc, *q - qc);
        sxx += a.dot(b);
        sxy += a.cross(b);
    }
    let yaw = sxy.atan2(sxx);
    let t = qc - pc.rotate(yaw);
    Some(Pose2::new(t.x, t.y, yaw))
}

impl Icp {
    pub fn new(config: IcpConfig) -> Self {
        Self { config }
    }

    /// Aligns `source` to `target` starting from `guess`. `None` when too few points match.
    pub fn align(&self, source: &[Point2], target: &ScanTarget, guess: Pose2) -> Option<IcpResult> {
        let c = &self.config;
        let mut t = guess;
        let mut pairs: Vec<(Point2, Point2, f64)> = Vec::with_capacity(source.len());
        let mut kept: Vec<(Point2, Point2)> = Vec::with_capacity(source.len());
        let (mut iterations, mut converged) = (0, false);
        let max_d2 = c.max_correspondence_m * c.max_correspondence_m;
        while iterations < c.max_iterations {
            iterations += 1;
            pairs.clear();
            for p in source {
                let (j, d2) = target.nearest(t.transform_point(*p));
                if d2 <= max_d2 {
                    pairs.push((*p, target.points[j], d2));
                }
            }
            pairs.sort_by(|a, b| a.2.total_cmp(&b.2));
            let keep = ((pairs.len() as f64 * c.trim_fraction).ceil() as usize).min(pairs.len());
            kept.clear();
            kept.extend(pairs[..keep].iter().map(|(p, q, _)| (*p, *q)));
            let next = best_rigid(&kept)?;
            let step = t.between(&next);
            t = next;
            if step.translation().norm() < c.epsilon_translation && step.yaw.abs() < c.epsilon_rotation {
                converged = true;
                break;
            }
        }
        if kept.len() < 3 {
            return None;
        }
        let rmse = (kept.iter().map(|(p, q)| t.transform_point(*p).distance(*q).powi(2)).sum::<f64>()
            / kept.len() as f64)
            .sqrt();
        // Information of the alignment: point-to-line residuals where the target is a line (so a
        // wall constrains only across itself), point-to-point where it is not (pilings).
        // d(T Exp(d) p)/d(d) = R [I | (-p.y, p.x)].
        let sigma2 = rmse.max(c.point_sigma_floor_m).powi(2);
        let (s, co) = t.yaw.sin_cos();
        let rot = nalgebra::Matrix2::new(co, -s, s, co);
        let mut info = Mat3::zeros();
        for (p, q) in &kept {
            let j = rot * nalgebra::Matrix2x3::new(1.0, 0.0, -p.y, 0.0, 1.0, p.x);
            let (qi, _) = target.nearest(*q);
            info += match target.normals[qi] {
                Some(n) => {
                    let jn = nalgebra::RowVector2::new(n.x, n.y) * j;
                    jn.transpose() * jn
                }
                None => j.transpose() * j,
            };
        }
        // Neighbouring sonar returns are not independent: count them as fewer.
        info *= c.information_scale / sigma2;
        Some(IcpResult {
            transform: t,
            rmse,
            overlap: target.overlap(source, &t, c.overlap_distance_m),
            pairs: kept.len(),
            iterations,
            converged,
            information: info,
        })
    }
}

/// Bounds and resolution of the initial-guess search, as a window around a predicted pose
/// (the delta composes on the right: it is expressed in the source frame).
#[derive(Debug, Clone, Copy, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields, default)]
pub struct GuessSearch {
    pub half_width_m: f64,
    pub half_angle_deg: f64,
    pub translation_steps: usize,
    pub rotation_steps: usize,
    /// Raster cell of the target, metres, and the consensus distance.
    pub cell_m: f64,
    pub consensus_distance_m: f64,
}

impl Default for GuessSearch {
    fn default() -> Self {
        Self {
            half_width_m: 1.0,
            half_angle_deg: 6.0,
            translation_steps: 9,
            rotation_steps: 9,
            cell_m: 0.1,
            consensus_distance_m: 0.5,
        }
    }
}

/// The target rasterised and dilated by the consensus distance: a source point agrees with
/// the target when it lands on a marked cell.
pub struct ConsensusGrid {
    origin: Point2,
    cell: f64,
    width: usize,
    height: usize,
    marked: Vec<bool>,
}

impl ConsensusGrid {
    pub fn new(target: &[Point2], cell: f64, radius: f64) -> Option<Self> {
        let (mut lo, mut hi) =
            (Point2::new(f64::INFINITY, f64::INFINITY), Point2::new(f64::NEG_INFINITY, f64::NEG_INFINITY));
        for p in target {
            lo = Point2::new(lo.x.min(p.x), lo.y.min(p.y));
            hi = Point2::new(hi.x.max(p.x), hi.y.max(p.y));
        }
        if !(lo.is_finite() && hi.is_finite()) || cell <= 0.0 {
            return None;
        }
        let origin = lo - Point2::new(radius + cell, radius + cell);
        let width = (((hi.x - lo.x) + 2.0 * radius) / cell).ceil() as usize + 3;
        let height = (((hi.y - lo.y) + 2.0 * radius) / cell).ceil() as usize + 3;
        if width * height > 50_000_000 {
            return None;
        }
        let mut marked = vec![false; width * height];
        let r = (radius / cell).ceil() as i64;
        for p in target {
            let (cx, cy) = (((p.x - origin.x) / cell) as i64, ((p.y - origin.y) / cell) as i64);
            for dy in -r..=r {
                for dx in -r..=r {
                    if ((dx * dx + dy * dy) as f64) * cell * cell <= radius * radius {
                        let (x, y) = (cx + dx, cy + dy);
                        if x >= 0 && y >= 0 && (x as usize) < width && (y as usize) < height {
                            marked[y as usize * width + x as usize] = true;
                        }
                    }
                }
            }
        }
        Some(Self { origin, cell, width, height, marked })
    }

    /// How many of `points`, transformed by `t`, agree with the target.
    pub fn consensus(&self, points: &[Point2], t: &Pose2) -> usize {
        points
            .iter()
            .filter(|p| {
                let q = t.transform_point(**p) - self.origin;
                let (x, y) = ((q.x / self.cell).floor(), (q.y / self.cell).floor());
                x >= 0.0
                    && y >= 0.0
                    && (x as usize) < self.width
                    && (y as usize) < self.height
                    && self.marked[y as usize * self.width + x as usize]
            })
            .count()
    }

    /// The pose in the window around `predicted` that most source points agree with (ties go
    /// to the one nearest the prediction), and its consensus count.
    pub fn search(&self, source: &[Point2], predicted: &Pose2, window: &GuessSearch) -> (Pose2, usize) {
        let scored = self.score_window(source, predicted, window);
        let best = scored.best();
        (scored.poses[best], scored.scores[best])
    }

    /// Every pose of the window around `predicted` with its consensus count.
    pub fn score_window(&self, source: &[Point2], predicted: &Pose2, window: &GuessSearch) -> WindowScores {
        let steps = |n: usize, half: f64| -> Vec<f64> {
            if n <= 1 || half == 0.0 {
                return vec![0.0];
            }
            (0..n).map(|i| -half + 2.0 * half * i as f64 / (n - 1) as f64).collect()
        };
        let (xs, ths) = (
            steps(window.translation_steps, window.half_width_m),
            steps(window.rotation_steps, window.half_angle_deg.to_radians()),
        );
        let mut out = WindowScores {
            poses: Vec::with_capacity(xs.len() * xs.len() * ths.len()),
            deltas: Vec::with_capacity(xs.len() * xs.len() * ths.len()),
            scores: Vec::with_capacity(xs.len() * xs.len() * ths.len()),
            translation_steps: xs.len(),
            rotation_steps: ths.len(),
        };
        for &th in &ths {
            for &dx in &xs {
                for &dy in &xs {
                    let d = Pose2::new(dx, dy, th);
                    let t = predicted.compose(&d);
                    out.scores.push(self.consensus(source, &t));
                    out.poses.push(t);
                    out.deltas.push(d);
                }
            }
        }
        out
    }
}

/// The consensus counts of a search window, indexed `(rotation, x, y)` in row-major order.
pub struct WindowScores {
    pub poses: Vec<Pose2>,
    deltas: Vec<Pose2>,
    pub scores: Vec<usize>,
    translation_steps: usize,
    rotation_steps: usize,
}

impl WindowScores {
    /// Index of the best pose: the highest count, ties to the one nearest the prediction (the
    /// prediction itself wins a tie with its neighbours).
    pub fn best(&self) -> usize {
        let dist = |d: &Pose2| d.x * d.x + d.y * d.y + d.yaw * d.yaw;
        (0..self.scores.len())
            .min_by(|&a, &b| {
                self.scores[b].cmp(&self.scores[a]).then(dist(&self.deltas[a]).total_cmp(&dist(&self.deltas[b])))
            })
            .unwrap_or(0)
    }

    /// Indices of the local maxima: no neighbour in the window (in x, y and rotation) scores more.
    pub fn peaks(&self) -> Vec<usize> {
        let (n, r) = (self.translation_steps as i64, self.rotation_steps as i64);
        let at = |k: i64, i: i64, j: i64| ((k * n + i) * n + j) as usize;
        let mut out = Vec::new();
        for k in 0..r {
            for i in 0..n {
                for j in 0..n {
                    let s = self.scores[at(k, i, j)];
                    let mut top = s > 0;
                    for (dk, di, dj) in
                        (-1..=1).flat_map(|a| (-1..=1).flat_map(move |b| (-1..=1).map(move |c| (a, b, c))))
                    {
                        let (kk, ii, jj) = (k + dk, i + di, j + dj);
                        if kk >= 0
                            && ii >= 0
                            && jj >= 0
                            && kk < r
                            && ii < n
                            && jj < n
                            && self.scores[at(kk, ii, jj)] > s
                        {
                            top = false;
                        }
                    }
                    if top {
                        out.push(at(k, i, j));
                    }
                }
            }
        }
        out
    }
}
