//! What the pilot's web page shows, as one snapshot of the core: the track, the map points, the
//! latest sonar fan, the overhead-image factors and the health of every input. The page keeps
//! no state of its own; each snapshot is whole, so a reload shows the same.

use crate::geometry::{Point2, Pose2};
use serde::Serialize;

/// Map points sent at most: the latest keyframes' detections, newest first.
const MAX_MAP_POINTS: usize = 4000;
/// Overhead-image registrations listed at most (the newest).
const MAX_OI_FACTORS: usize = 300;
/// Points on the sonar fan's arc.
const FAN_ARC_POINTS: usize = 16;

/// (north, east) metres in the map frame, to the centimetre.
pub type MapPoint = [f32; 2];

pub fn map_point(p: Point2) -> MapPoint {
    [(p.x * 100.0).round() as f32 / 100.0, (p.y * 100.0).round() as f32 / 100.0]
}

#[derive(Debug, Clone, Default, Serialize)]
pub struct LiveView {
    /// The companion's clock (seconds) at the snapshot.
    pub t_s: f64,
    /// The estimates as they went out, in the map frame (thinned to 0.2 m or 1 s apart).
    pub track: Vec<MapPoint>,
    /// The keyframes as the graph has them now (smoothed).
    pub keyframes: Vec<MapPoint>,
    /// The vehicle: north, east, heading (deg) of the latest estimate.
    pub vehicle: Option<[f32; 3]>,
    pub map_points: Vec<MapPoint>,
    /// The latest keyframe's sonar field of view, a polygon.
    pub fan: Vec<MapPoint>,
    pub oi_factors: Vec<OiFactorView>,
    /// Where the global matcher looks for the vehicle, with a map.
    pub localisation: Option<LocalisationView>,
    pub status: StatusView,
    /// The newest notices, oldest first.
    pub notices: Vec<String>,
}

/// The localisation in the map: its state, the last search's hypotheses (best first) and the
/// poses it accepted. While localising, the track and keyframes are in dead reckoning's frame,
/// not the map's: only the hypotheses are where the map is.
#[derive(Debug, Clone, Serialize)]
pub struct LocalisationView {
    /// "localising", "localised" or "lost".
    pub state: &'static str,
    pub hypotheses: Vec<HypothesisView>,
    pub accepted: Vec<HypothesisView>,
}

#[derive(Debug, Clone, Copy, Serialize)]
pub struct HypothesisView {
    pub at: MapPoint,
    pub heading_deg: f32,
    /// The matcher's score (0 to 1) of the submap there.
    pub score: f32,
}

/// One overhead-image registration: where it put its keyframe, and what the graph made of it.
#[derive(Debug, Clone, Serialize)]
pub struct OiFactorView {
    pub key: usize,
    pub at: MapPoint,
    pub accepted: bool,
}

#[derive(Debug, Clone, Default, Serialize)]
pub struct StatusView {
    pub estimates_sent: u64,
    /// Estimates per second over the last ten seconds.
    pub estimate_rate_hz: f64,
    pub resets: u64,
    pub autopilot: bool,
    pub ekf: Option<EkfView>,
    pub sonar: SonarView,
    /// "ok", "silent" or "none yet".
    pub dvl: &'static str,
    /// Whether the heading is known, else what it waits for: no estimate goes out before it is.
    pub heading: &'static str,
    pub keyframes: usize,
    pub oi_registered: u64,
    pub oi_rejected: u64,
    pub oi_accepted: u64,
}

/// The autopilot's EKF_STATUS_REPORT, as last received.
#[derive(Debug, Clone, Copy, Serialize)]
pub struct EkfView {
    /// EKF_POS_HORIZ_ABS: the EKF holds an absolute horizontal position (ours, without GPS).
    pub horizontal_position: bool,
    pub position_variance: f32,
    pub age_s: f64,
}

#[derive(Debug, Clone, Copy, Default, Serialize)]
pub struct SonarView {
    pub pinging: bool,
    pub ping_rate_hz: Option<f64>,
    /// 0 ok, 1 overheating (reduced ping rate), 2 over the maximum (stopped).
    pub temperature_state: u32,
    pub transmit_failure: bool,
}

/// The estimates' track, thinned as it grows: a point when the vehicle moved 0.2 m or a second
/// passed, every other one dropped once it holds `cap`.
#[derive(Debug, Clone)]
pub struct Track {
    points: Vec<MapPoint>,
    last: Option<(f64, Point2)>,
    cap: usize,
}

impl Default for Track {
    fn default() -> Self {
        Self { points: Vec::new(), last: None, cap: 20_000 }
    }
}

impl Track {
    pub fn push(&mut self, t: f64, p: Point2) {
        if self.last.is_some_and(|(lt, lp)| t - lt < 1.0 && lp.distance(p) < 0.2) {
            return;
        }
        self.last = Some((t, p));
        self.points.push(map_point(p));
        if self.points.len() >= self.cap {
            self.points = self.points.iter().step_by(2).copied().collect();
        }
    }

    pub fn points(&self) -> &[MapPoint] {
        &self.points
    }
}

/// Detections of the newest keyframes in the map frame, up to the budget.
pub fn map_points<'a>(keyframes: impl DoubleEndedIterator<Item = (Pose2, &'a [Point2])>) -> Vec<MapPoint> {
    let mut out = Vec::new();
    for (pose, points) in keyframes.rev() {
        if out.len() + points.len() > MAX_MAP_POINTS {
            break;
        }
        out.extend(points.iter().map(|p| map_point(pose.transform_point(*p))));
    }
    out
}

/// The fan of a sonar at `sonar` (map frame) as a polygon: apex, then the arc.
pub fn fan_polygon(sonar: Pose2, fan: &crate::sonar::Fan) -> Vec<MapPoint> {
    let mut out = vec![map_point(sonar.translation())];
    for i in 0..=FAN_ARC_POINTS {
        let b = fan.min_bearing + (fan.max_bearing - fan.min_bearing) * i as f64 / FAN_ARC_POINTS as f64;
        out.push(map_point(sonar.transform_point(Point2::new(fan.range_m * b.cos(), fan.range_m * b.sin()))));
    }
    out
}

/// The newest registrations, oldest first.
pub fn newest_oi(mut factors: Vec<OiFactorView>) -> Vec<OiFactorView> {
    let skip = factors.len().saturating_sub(MAX_OI_FACTORS);
    factors.drain(..skip);
    factors
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn the_track_thins_by_distance_and_time_and_halves_at_its_cap() {
        let mut t = Track { cap: 8, ..Track::default() };
        t.push(0.0, Point2::new(0.0, 0.0));
        t.push(0.5, Point2::new(0.1, 0.0));
        assert_eq!(t.points().len(), 1, "0.1 m in 0.5 s is the same point");
        t.push(1.2, Point2::new(0.1, 0.0));
        assert_eq!(t.points().len(), 2, "a second later it is not");
        for i in 0..6 {
            t.push(2.0 + i as f64 * 0.1, Point2::new(1.0 + i as f64, 0.0));
        }
        assert_eq!(t.points().len(), 4, "eight points halved to four");
        assert_eq!(t.points()[0], [0.0, 0.0]);
    }

    #[test]
    fn the_fan_opens_from_the_sonar_along_its_heading() {
        let fan = crate::sonar::Fan { min_bearing: -0.5, max_bearing: 0.5, range_m: 10.0 };
        let p = fan_polygon(Pose2::new(5.0, 5.0, std::f64::consts::FRAC_PI_2), &fan);
        assert_eq!(p[0], [5.0, 5.0]);
        let middle = p[1 + FAN_ARC_POINTS / 2];
        assert!((middle[0] - 5.0).abs() < 0.01 && (middle[1] - 15.0).abs() < 0.01, "{middle:?}");
    }
}
