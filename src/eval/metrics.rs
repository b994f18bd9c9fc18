//! Trajectories and the paper's metrics: mean absolute error and RMSE of position and yaw
//! relative to the first pose (no alignment), and ATE after a rigid SE(2) alignment.

use crate::geometry::{Point2, Pose2, wrap_angle};
use serde::Serialize;
use std::fmt::Write as _;
use thiserror::Error;

#[derive(Debug, Error)]
pub enum MetricsError {
    #[error("{path}: {source}")]
    Io { path: String, source: std::io::Error },
    #[error("{path}:{line}: {message}")]
    Parse { path: String, line: usize, message: String },
    #[error("no estimate lies within the ground truth's time span ({est_span} vs {truth_span})")]
    NoOverlap { est_span: String, truth_span: String },
}

/// Timed planar poses (seconds, NED metres, yaw about down).
#[derive(Debug, Clone, PartialEq, Default)]
pub struct Trajectory {
    pub stamps: Vec<f64>,
    pub poses: Vec<Pose2>,
}

impl Trajectory {
    pub fn push(&mut self, t: f64, p: Pose2) {
        self.stamps.push(t);
        self.poses.push(p);
    }

    pub fn len(&self) -> usize {
        self.stamps.len()
    }

    pub fn is_empty(&self) -> bool {
        self.stamps.is_empty()
    }

    /// TUM text: `t x y z qx qy qz qw` (z = `depth`, rotation about the down axis).
    pub fn to_tum(&self, depth: f64) -> String {
        let mut s = String::new();
        for (t, p) in self.stamps.iter().zip(&self.poses) {
            let (sn, c) = (p.yaw / 2.0).sin_cos();
            let _ = writeln!(s, "{t:.6} {:.6} {:.6} {depth:.6} 0 0 {sn:.9} {c:.9}", p.x, p.y);
        }
        s
    }

    pub fn parse_tum(text: &str, path: &str) -> Result<Self, MetricsError> {
        let mut tr = Trajectory::default();
        for (i, line) in text.lines().enumerate() {
            let line = line.trim();
            if line.is_empty() || line.starts_with('#') {
                continue;
            }
            let err = |m: String| MetricsError::Parse { path: path.into(), line: i + 1, message: m };
            let v: Vec<f64> = line
                .split_whitespace()
                .map(|x| x.parse::<f64>())
                .collect::<Result<_, _>>()
                .map_err(|e| err(e.to_string()))?;
            if v.len() != 8 || v.iter().any(|x| !x.is_finite()) {
                return Err(err(format!("expected 8 finite numbers (t x y z qx qy qz qw), found {}", v.len())));
            }
            // Yaw of the quaternion's rotation about z.
            let yaw = 2.0 * v[6].atan2(v[7]);
            if tr.stamps.last().is_some_and(|&t| v[0] <= t) {
                return Err(err(format!("time {} does not increase", v[0])));
            }
            tr.push(v[0], Pose2::new(v[1], v[2], yaw));
        }
        Ok(tr)
    }

    pub fn load_tum(path: &std::path::Path) -> Result<Self, MetricsError> {
        let name = path.display().to_string();
        let text = std::fs::read_to_string(path).map_err(|source| MetricsError::Io { path: name.clone(), source })?;
        Self::parse_tum(&text, &name)
    }

    /// The pose at `t`, interpolated; `None` outside the span.
    pub fn at(&self, t: f64) -> Option<Pose2> {
        let i = self.stamps.partition_point(|&s| s < t);
        if i == self.stamps.len() || (i == 0 && self.stamps.first() != Some(&t)) {
            return None;
        }
        if self.stamps[i] == t || i == 0 {
            return Some(self.poses[i]);
        }
        let (ta, tb) = (self.stamps[i - 1], self.stamps[i]);
        let (a, b) = (self.poses[i - 1], self.poses[i]);
        let u = (t - ta) / (tb - ta);
        Some(Pose2::new(a.x + u * (b.x - a.x), a.y + u * (b.y - a.y), a.yaw + u * wrap_angle(b.yaw - a.yaw)))
    }

    fn span(&self) -> String {
        match (self.stamps.first(), self.stamps.last()) {
            (Some(a), Some(b)) => format!("{a:.3}..{b:.3} s"),
            _ => "empty".into(),
        }
    }
}

#[derive(Debug, Clone, Copy, PartialEq, Default, Serialize)]
pub struct Metrics {
    pub matched: usize,
    pub position_mae_m: f64,
    pub position_rmse_m: f64,
    pub yaw_mae_deg: f64,
    pub yaw_rmse_deg: f64,
    /// Position RMSE after the best rigid alignment of the whole trajectory.
    pub ate_rmse_m: f64,
    pub final_position_error_m: f64,
}

/// Each estimate with the truth interpolated at its time.
fn matched_pairs(estimate: &Trajectory, truth: &Trajectory) -> Result<Vec<(Pose2, Pose2)>, MetricsError> {
    let pairs: Vec<(Pose2, Pose2)> =
        estimate.stamps.iter().zip(&estimate.poses).filter_map(|(t, e)| truth.at(*t).map(|g| (*e, g))).collect();
    if pairs.is_empty() {
        return Err(MetricsError::NoOverlap { est_span: estimate.span(), truth_span: truth.span() });
    }
    Ok(pairs)
}

/// The paper's metrics of `estimate` against `truth`, both made relative to their first
/// matched pose; each estimate is matched to the truth interpolated at its time.
pub fn evaluate(estimate: &Trajectory, truth: &Trajectory) -> Result<Metrics, MetricsError> {
    let pairs = matched_pairs(estimate, truth)?;
    let (e0, g0) = pairs[0];
    let rel: Vec<(Pose2, Pose2)> = pairs.iter().map(|(e, g)| (e0.between(e), g0.between(g))).collect();
    let n = rel.len() as f64;
    let pos: Vec<f64> = rel.iter().map(|(e, g)| e.translation().distance(g.translation())).collect();
    let yaw: Vec<f64> = rel.iter().map(|(e, g)| wrap_angle(e.yaw - g.yaw).abs().to_degrees()).collect();
    let mean = |v: &[f64]| v.iter().sum::<f64>() / n;
    let rms = |v: &[f64]| (v.iter().map(|x| x * x).sum::<f64>() / n).sqrt();
    // Rigid alignment of the raw positions (closed form in 2-D).
    let (ec, gc) = pairs
        .iter()
        .fold((Point2::default(), Point2::default()), |(a, b), (e, g)| (a + e.translation(), b + g.translation()));
    let (ec, gc) = (ec.scale(1.0 / n), gc.scale(1.0 / n));
    let (mut sxx, mut sxy) = (0.0, 0.0);
    for (e, g) in &pairs {
        let (a, b) = (e.translation() - ec, g.translation() - gc);
        sxx += a.dot(b);
        sxy += a.cross(b);
    }
    let rot = sxy.atan2(sxx);
    let ate: Vec<f64> =
        pairs.iter().map(|(e, g)| ((e.translation() - ec).rotate(rot) + gc).distance(g.translation())).collect();
    Ok(Metrics {
        matched: pairs.len(),
        position_mae_m: mean(&pos),
        position_rmse_m: rms(&pos),
        yaw_mae_deg: mean(&yaw),
        yaw_rmse_deg: rms(&yaw),
        ate_rmse_m: rms(&ate),
        final_position_error_m: *pos.last().unwrap_or(&0.0),
    })
}

/// Errors in the map frame itself, no alignment: what ArduSub navigates on.
#[derive(Debug, Clone, Copy, PartialEq, Default, Serialize)]
pub struct AbsoluteMetrics {
    pub matched: usize,
    pub position_mae_m: f64,
    pub position_rmse_m: f64,
    pub position_max_m: f64,
    pub yaw_mae_deg: f64,
}

pub fn evaluate_absolute(estimate: &Trajectory, truth: &Trajectory) -> Result<AbsoluteMetrics, MetricsError> {
    let pairs = matched_pairs(estimate, truth)?;
    let n = pairs.len() as f64;
    let pos: Vec<f64> = pairs.iter().map(|(e, g)| e.translation().distance(g.translation())).collect();
    Ok(AbsoluteMetrics {
        matched: pairs.len(),
        position_mae_m: pos.iter().sum::<f64>() / n,
        position_rmse_m: (pos.iter().map(|x| x * x).sum::<f64>() / n).sqrt(),
        position_max_m: pos.iter().copied().fold(0.0, f64::max),
        yaw_mae_deg: pairs.iter().map(|(e, g)| wrap_angle(e.yaw - g.yaw).abs().to_degrees()).sum::<f64>() / n,
    })
}

/// Errors of one lap of a looped mission.
#[derive(Debug, Clone, Copy, PartialEq, Default, Serialize)]
pub struct LapMetrics {
    pub lap: usize,
    pub matched: usize,
    /// Relative to the mission's first matched pose (the paper's metric), over this lap.
    pub position_mae_m: f64,
    /// In the map frame, over this lap.
    pub map_position_mae_m: f64,
}

/// The errors of `estimate` lap by lap: a pose belongs to lap `i` when the truth has travelled
/// between `i` and `i + 1` lap lengths (the whole distance over `laps`) by its time.
pub fn evaluate_laps(estimate: &Trajectory, truth: &Trajectory, laps: usize) -> Result<Vec<LapMetrics>, MetricsError> {
    let pairs = matched_pairs(estimate, truth)?;
    let mut travelled = vec![0.0];
    for w in pairs.windows(2) {
        travelled.push(travelled.last().unwrap_or(&0.0) + w[0].1.translation().distance(w[1].1.translation()));
    }
    let lap_length = travelled.last().copied().unwrap_or(0.0) / laps.max(1) as f64;
    let (e0, g0) = pairs[0];
    let mut out: Vec<LapMetrics> = (0..laps.max(1)).map(|lap| LapMetrics { lap, ..LapMetrics::default() }).collect();
    for ((e, g), d) in pairs.iter().zip(&travelled) {
        let lap = if lap_length > 0.0 { ((d / lap_length) as usize).min(out.len() - 1) } else { 0 };
        let o = &mut out[lap];
        o.matched += 1;
        o.position_mae_m += e0.between(e).translation().distance(g0.between(g).translation());
        o.map_position_mae_m += e.translation().distance(g.translation());
    }
    for o in &mut out {
        let n = o.matched.max(1) as f64;
        o.position_mae_m /= n;
        o.map_position_mae_m /= n;
    }
    Ok(out)
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn laps_split_by_distance_travelled() {
        let (mut est, mut truth) = (Trajectory::default(), Trajectory::default());
        // Four laps of a 10 m line, out and back twice; the estimate drifts 0.1 m per lap.
        for i in 0..40 {
            let lap = i / 10;
            let x = if lap % 2 == 0 { (i % 10) as f64 } else { 10.0 - (i % 10) as f64 };
            truth.push(i as f64, Pose2::new(x, 0.0, 0.0));
            est.push(i as f64, Pose2::new(x, 0.1 * lap as f64, 0.0));
        }
        let laps = evaluate_laps(&est, &truth, 4).unwrap();
        assert!(laps.iter().all(|l| l.matched == 10), "{laps:?}");
        for (k, l) in laps.iter().enumerate() {
            assert!((l.map_position_mae_m - 0.1 * k as f64).abs() < 1e-9, "{l:?}");
        }
    }

    #[test]
    fn identical_trajectories_in_different_frames_have_zero_error() {
        let mut a = Trajectory::default();
        let mut b = Trajectory::default();
        let off = Pose2::new(10.0, -3.0, 1.0);
        for i in 0..50 {
            let p = Pose2::new(i as f64 * 0.5, (i as f64 * 0.1).sin(), i as f64 * 0.05);
            a.push(i as f64, p);
            b.push(i as f64, off.compose(&p));
        }
        a.push(80.0, Pose2::IDENTITY);
        let m = evaluate(&a, &b).unwrap();
        assert_eq!(m.matched, 50, "the estimate after the truth's end is not matched");
        assert!(m.yaw_mae_deg < 1e-9 && m.position_mae_m < 1e-9 && m.ate_rmse_m < 1e-9, "{m:?}");
        // A constant position error of 1 m after the first pose.
        let mut c = Trajectory::default();
        for (t, p) in b.stamps.iter().zip(&b.poses) {
            let shift = if *t == 0.0 { Pose2::IDENTITY } else { Pose2::new(0.0, 1.0, 0.0) };
            c.push(*t, shift.compose(&p.compose(&Pose2::IDENTITY)));
        }
        let m = evaluate(&c, &b).unwrap();
        assert!((m.position_mae_m - 49.0 / 50.0).abs() < 1e-9, "{m:?}");
        let text = a.to_tum(2.0);
        let back = Trajectory::parse_tum(&text, "a.tum").unwrap();
        assert!((back.poses[10].yaw - a.poses[10].yaw).abs() < 1e-8);
        let mut far = Trajectory::default();
        far.push(1e6, Pose2::IDENTITY);
        assert!(matches!(evaluate(&far, &a), Err(MetricsError::NoOverlap { .. })));
    }
}
