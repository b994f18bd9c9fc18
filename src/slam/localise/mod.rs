//! Localisation in the map without a good fix, and finding the way back when lost. The global
//! matcher ([`CorrelativeMatcher`]) is asked, every few keyframes, where the local submap (the
//! last tens of metres of keyframes' CFAR points, placed by the SLAM's own poses) lies in the
//! structure map: the whole harbour when no position is known, else the estimate's 3-sigma
//! window. The compass narrows the headings searched to `compass_trust_deg` either side.
//!
//! A hypothesis is kept as the rigid motion from the graph's frame to the map's, so that it is
//! followed through the odometry for free, and one is accepted only when it is clearly the best
//! (`[acceptance]`: a score, a ratio to the second's, held over several searches in a row that
//! agree on where it puts the vehicle). A repetitive marina's equal hypotheses, another
//! harbour's low scores, and a map that fits nowhere never pass; the state stays "localising"
//! and nothing goes to the autopilot in the map's frame.
//!
//! Once localised, the overhead-image factors take over. When the sonar keeps seeing structure
//! the registrations cannot place, or the estimate's position sigma grows too large
//! (`[way_back] lost_*`), the state is "lost" and the matcher searches again within the
//! estimate's 3 sigma and `margin_m` (at most `within_m`) and within `heading_deg` of the
//! compass, with the same rule made stricter: the way back contradicts what the graph held. An
//! answer that agrees with the estimate confirms it; one that does not relocalises the graph
//! (`Slam::anchor`), the fix and the factors that put it there withdrawn. One not found within
//! `[way_back] keyframes` is given up for the dive: true ways back came 7 to 16 keyframes after
//! being lost on the fly-throughs, and the longer the search, the likelier a wrong map fits
//! somewhere (a map turned by 5 deg did, 66 keyframes on).
//!
//! Pure and deterministic, as the rest of the SLAM: no clock, the same keyframes give the same
//! decisions.

use super::driver::Slam;
use super::global::GlobalMeasurement;
use super::projection::voxel_downsample;
use crate::geometry::{Mat3, Point2, Pose2, Tangent, wrap_angle};
use crate::overhead::matcher::{CorrelativeMatcher, Hypothesis, SearchWindow, View};
use serde::Serialize;

pub mod config;
pub use config::LocalisationConfig;

/// Where the estimate stands against the map.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Serialize)]
#[serde(rename_all = "lowercase")]
pub enum LocalisationState {
    /// Not yet in the map's frame: searching, nothing sent in it.
    Localising,
    /// In the map's frame: from a good fix or an accepted hypothesis.
    Localised,
    /// In the map's frame but doubted: searching for the way back, the estimate still sent.
    Lost,
}

impl LocalisationState {
    pub fn describe(&self) -> &'static str {
        match self {
            Self::Localising => "localising",
            Self::Localised => "localised",
            Self::Lost => "lost",
        }
    }
}

/// What a search decided, when it decided something.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Serialize)]
#[serde(rename_all = "lowercase")]
pub enum Decision {
    /// The first answer accepted: the graph anchored in the map.
    Localised,
    /// Registrations kept failing or the uncertainty grew: searching again.
    Lost,
    /// The way back agreed with the estimate: nothing moved.
    Confirmed,
    /// The way back disagreed: the graph moved onto it.
    Relocalised,
    /// No way back within `[way_back] keyframes`: the map and the sonar disagree, and the map
    /// is not searched again this dive (the estimate goes on, its sigma growing).
    GaveUp,
    /// The pilot gave a coarse start: localising again within it.
    CoarseStart,
}

/// A coarse start the pilot gives on the page: the vehicle is within `radius_m` of this point of
/// the map now, heading this way when given (else the compass's).
#[derive(Debug, Clone, Copy, PartialEq, Serialize, serde::Deserialize)]
#[serde(deny_unknown_fields)]
pub struct CoarseStart {
    pub north_m: f64,
    pub east_m: f64,
    pub radius_m: f64,
    #[serde(default)]
    pub heading_deg: Option<f64>,
}

/// Longest request accepted, bytes.
const MAX_REQUEST_BYTES: usize = 1024;

impl CoarseStart {
    /// From the page's JSON; a clear reason when it is not one.
    pub fn decode(bytes: &[u8]) -> Result<Self, String> {
        if bytes.len() > MAX_REQUEST_BYTES {
            return Err(format!("a coarse start of {} bytes (at most {MAX_REQUEST_BYTES})", bytes.len()));
        }
        let c: CoarseStart = serde_json::from_slice(bytes).map_err(|e| format!("not a coarse start: {e}"))?;
        let finite =
            [c.north_m, c.east_m, c.radius_m].iter().all(|v| v.is_finite()) && c.heading_deg.is_none_or(f64::is_finite);
        if !(finite && c.radius_m > 0.0 && c.radius_m <= 2000.0) {
            return Err("a coarse start needs finite north_m and east_m and a radius_m of 0 to 2000 m".into());
        }
        Ok(c)
    }
}

/// One decision, for the report and the page.
#[derive(Debug, Clone, Copy, PartialEq, Serialize)]
pub struct LocalisationEvent {
    pub time: f64,
    pub keyframe: usize,
    pub decision: Decision,
    /// The keyframe's pose in the map frame that was accepted (or the estimate, when lost).
    pub north_m: f64,
    pub east_m: f64,
    pub heading_deg: f64,
    /// The best hypothesis's score, its ratio to the second's, and the share of the waterline
    /// its predicted view holds that the sonar heard (0 when lost).
    pub score: f64,
    pub ratio: f64,
    pub heard: f64,
}

#[derive(Debug, Clone, Default, Serialize)]
pub struct LocalisationReport {
    pub searches: u64,
    /// Searches whose best hypothesis was clear (score and ratio) but not yet confirmed.
    pub clear_searches: u64,
    /// The first keyframe that saw structure (`structure_points`), seconds.
    pub first_structure_time: Option<f64>,
    pub events: Vec<LocalisationEvent>,
}

/// The leading hypothesis of the last clear search, as the motion from the graph's frame to the
/// map's; how many clear searches in a row have agreed on it, and the product of their ratios.
#[derive(Debug, Clone, Copy)]
struct Leader {
    offset: Pose2,
    streak: usize,
    evidence: f64,
}

pub struct Localisation {
    config: LocalisationConfig,
    matcher: CorrelativeMatcher,
    state: LocalisationState,
    leader: Option<Leader>,
    last_search: Option<usize>,
    /// The keyframe the estimate was found lost at, while the way back is searched for.
    lost_at: Option<usize>,
    /// No way back was found in time: the map is not searched again this dive.
    given_up: bool,
    /// The pilot's coarse start: where it put the vehicle in the map, the graph's estimate of
    /// the vehicle then, and its radius.
    coarse: Option<(Pose2, Pose2, f64)>,
    /// Registrations since the last accepted factor that saw structure and gave none.
    failures: usize,
    accepted_seen: usize,
    /// The last search's hypotheses, map frame.
    hypotheses: Vec<Hypothesis>,
    report: LocalisationReport,
}

impl Localisation {
    /// Localising from `slam`'s initial fix: localised at once where the fix is within
    /// `trust_fix_*`, else searching (its window, or the whole map without a position).
    pub fn new(config: LocalisationConfig, matcher: CorrelativeMatcher, slam: &Slam) -> Self {
        let fix = slam.initial_fix();
        let trusted = fix.is_some_and(|f| {
            f.position.is_some()
                && f.sigmas[0].max(f.sigmas[1]) <= config.trust_fix_m
                && f.sigmas[2].to_degrees() <= config.trust_fix_deg
        });
        let state = if trusted { LocalisationState::Localised } else { LocalisationState::Localising };
        Self {
            config,
            matcher,
            state,
            leader: None,
            last_search: None,
            lost_at: None,
            given_up: false,
            coarse: None,
            failures: 0,
            accepted_seen: 0,
            hypotheses: Vec::new(),
            report: LocalisationReport::default(),
        }
    }

    pub fn state(&self) -> LocalisationState {
        self.state
    }

    /// The last search's hypotheses (map frame), best first.
    pub fn hypotheses(&self) -> &[Hypothesis] {
        &self.hypotheses
    }

    pub fn report(&self) -> &LocalisationReport {
        &self.report
    }

    /// Whether keyframes should be registered to the overhead map: not while the estimate is
    /// in no map frame.
    pub fn registers(&self) -> bool {
        self.state != LocalisationState::Localising
    }

    /// The pilot's coarse start, given when the graph put the vehicle at `estimate`: localising
    /// again, searching within its radius (whatever the graph held: the pilot says it is wrong),
    /// the compass's heading unless the pilot gave one.
    pub fn coarse_start(&mut self, slam: &Slam, estimate: Pose2, start: CoarseStart) {
        let heading = start.heading_deg.map_or(estimate.yaw, f64::to_radians);
        self.coarse = Some((Pose2::new(start.north_m, start.east_m, heading), estimate, start.radius_m));
        self.state = LocalisationState::Localising;
        (self.leader, self.last_search, self.lost_at, self.given_up) = (None, None, None, false);
        if let Some(k) = slam.keyframes().len().checked_sub(1) {
            self.event(slam, k, Decision::CoarseStart, Pose2::new(start.north_m, start.east_m, heading), [0.0; 3]);
        }
    }

    /// A registration of a keyframe came back: `failed` when the sonar saw structure the map has
    /// there and no measurement came of it (or one that the gate will judge: counted until a
    /// factor is accepted).
    pub fn registration(&mut self, failed: bool) {
        if failed {
            self.failures += 1;
        }
    }

    /// After keyframe `k` (the newest) entered the graph: watch for being lost, search when due,
    /// and anchor or relocalise on an accepted answer.
    pub fn after_keyframe(&mut self, slam: &mut Slam, k: usize) -> Option<Decision> {
        self.observe(slam, k);
        let due = self.last_search.is_none_or(|last| k >= last + self.config.search_every_keyframes.max(1));
        if let Some(d) = self.watch(slam, k, due) {
            return Some(d);
        }
        if !due || self.given_up || self.state == LocalisationState::Localised {
            return None;
        }
        let (best, ratio, heard) = self.search(slam, k)?;
        if !self.confirmed(slam, k, &best, ratio) {
            return None;
        }
        let decision = self.accept(slam, k, &best);
        self.event(slam, k, decision, best.pose, [best.score, ratio, heard]);
        Some(decision)
    }

    /// The first structure seen, and registrations accepted since the last keyframe.
    fn observe(&mut self, slam: &Slam, k: usize) {
        let kf = &slam.keyframes()[k];
        if self.report.first_structure_time.is_none() && kf.points.len() >= self.config.structure_points {
            self.report.first_structure_time = Some(kf.time);
        }
        let accepted = slam.global().accepted.len();
        if accepted != self.accepted_seen {
            self.failures = 0;
            self.accepted_seen = accepted;
        }
    }

    /// Localised: lost when registrations keep failing or (when a search is due) the sigma has
    /// grown too large. Lost: the way back given up after `[way_back] keyframes`.
    fn watch(&mut self, slam: &mut Slam, k: usize, due: bool) -> Option<Decision> {
        let c = self.config;
        let pose = slam.values().at(k);
        match self.state {
            LocalisationState::Localised => {
                let uncertain = due && {
                    self.last_search = Some(k);
                    slam.latest_covariance().is_some_and(|cov| position_sigma(&cov) > c.way_back.lost_sigma_m)
                };
                if self.failures < c.way_back.lost_after_failures && !uncertain {
                    return None;
                }
                self.state = LocalisationState::Lost;
                (self.lost_at, self.leader, self.last_search) = (Some(k), None, None);
                self.event(slam, k, Decision::Lost, pose, [0.0; 3]);
                Some(Decision::Lost)
            }
            LocalisationState::Lost if self.lost_at.is_some_and(|at| k > at + c.way_back.keyframes) => {
                (self.lost_at, self.given_up) = (None, true);
                self.event(slam, k, Decision::GaveUp, pose, [0.0; 3]);
                Some(Decision::GaveUp)
            }
            _ => None,
        }
    }

    /// The matcher over the submap in the window; the best hypothesis whose predicted view was
    /// heard, its ratio to the second's and its share heard, when it is clear (score and ratio).
    fn search(&mut self, slam: &mut Slam, k: usize) -> Option<(Hypothesis, f64, f64)> {
        let c = self.config;
        let (submap, views) = self.submap(slam, k)?;
        self.last_search = Some(k);
        let window = self.window(slam, k);
        let found = self.matcher.search(&submap, &window);
        self.report.searches += 1;
        // What the map predicts in view must have been heard: a hypothesis that puts the vehicle
        // beside structure the sonar never saw is none.
        let heard: Vec<(Hypothesis, f64)> = found
            .into_iter()
            .filter_map(|h| {
                let seen = self.matcher.predicted_seen(&h.pose, &views, &submap, c.acceptance.seen_within_m)?;
                (seen >= c.acceptance.min_seen).then_some((h, seen))
            })
            .collect();
        self.hypotheses = heard.iter().map(|(h, _)| *h).collect();
        let clear = heard.first().and_then(|&(best, best_heard)| {
            let second = self.hypotheses.get(1).map_or(self.matcher.config().min_score, |h| h.score);
            let ratio = best.score / second.max(1e-9);
            let (min_score, min_ratio) = match self.state {
                LocalisationState::Lost => (c.way_back.score, c.way_back.min_ratio),
                _ => (c.acceptance.score, c.acceptance.min_ratio),
            };
            (best.score >= min_score && ratio >= min_ratio).then_some((best, ratio, best_heard))
        });
        if clear.is_none() {
            self.leader = None;
        }
        clear
    }

    /// Whether `best` (clear, with `ratio`) has now held over enough agreeing searches.
    fn confirmed(&mut self, slam: &Slam, k: usize, best: &Hypothesis, ratio: f64) -> bool {
        let c = self.config;
        self.report.clear_searches += 1;
        let estimate = slam.values().at(k);
        let offset = best.pose.compose(&estimate.inverse());
        let (streak, evidence) = match self.leader {
            Some(l) if self.agree(&l.offset.compose(&estimate), &best.pose) => (l.streak + 1, l.evidence * ratio),
            _ => (1, ratio),
        };
        self.leader = Some(Leader { offset, streak, evidence });
        streak >= c.acceptance.confirmations.max(1) && evidence >= c.acceptance.evidence_ratio
    }

    /// The accepted `best` at keyframe `k`: confirms the estimate, relocalises or anchors it.
    fn accept(&mut self, slam: &mut Slam, k: usize, best: &Hypothesis) -> Decision {
        let s = self.config.anchor_sigmas;
        let floor = Tangent::new(s[0].powi(2), s[1].powi(2), s[2].to_radians().powi(2));
        let m =
            GlobalMeasurement { key: k, pose: best.pose, covariance: best.covariance + Mat3::from_diagonal(&floor) };
        let decision = match self.state {
            LocalisationState::Lost if self.agree(&slam.values().at(k), &best.pose) => Decision::Confirmed,
            LocalisationState::Lost => {
                slam.anchor(m, true);
                Decision::Relocalised
            }
            _ => {
                // After a coarse start the graph's anchoring is what the pilot disowned.
                slam.anchor(m, self.coarse.is_some() && slam.is_anchored());
                Decision::Localised
            }
        };
        self.state = LocalisationState::Localised;
        (self.leader, self.lost_at, self.coarse, self.failures) = (None, None, None, 0);
        decision
    }

    /// `judged`: the best hypothesis's score, its ratio to the second's, and its predicted view's
    /// share heard.
    fn event(&mut self, slam: &Slam, k: usize, decision: Decision, pose: Pose2, judged: [f64; 3]) {
        let [score, ratio, heard] = judged;
        self.report.events.push(LocalisationEvent {
            time: slam.keyframes()[k].time,
            keyframe: k,
            decision,
            north_m: pose.x,
            east_m: pose.y,
            heading_deg: pose.yaw.to_degrees(),
            score,
            ratio,
            heard,
        });
    }

    fn agree(&self, a: &Pose2, b: &Pose2) -> bool {
        a.translation().distance(b.translation()) <= self.config.acceptance.agree_m
            && wrap_angle(a.yaw - b.yaw).abs() <= self.config.acceptance.agree_deg.to_radians()
    }

    /// The points of the keyframes over the last `submap_travel_m` of track, in keyframe `k`'s
    /// frame by the graph's poses, voxel-filtered; None when too short or too sparse.
    fn submap(&self, slam: &Slam, k: usize) -> Option<(Vec<Point2>, Vec<View>)> {
        let c = &self.config;
        let values = slam.values();
        let (mut first, mut travel) = (k, 0.0);
        while first > 0 && travel < c.submap_travel_m {
            travel += values.at(first).translation().distance(values.at(first - 1).translation());
            first -= 1;
        }
        if travel < c.min_travel_m {
            return None;
        }
        let to_k = values.at(k).inverse();
        let p = &slam.config().projection;
        let mount = Pose2::new(p.sonar_x_m, p.sonar_y_m, p.sonar_yaw_deg.to_radians());
        let views = (first..=k)
            .map(|j| View { sonar: to_k.compose(&values.at(j)).compose(&mount), fan: slam.keyframes()[j].fan })
            .collect();
        let points: Vec<Point2> = (first..=k)
            .flat_map(|j| {
                let t = to_k.compose(&values.at(j));
                slam.keyframes()[j].points.iter().map(move |p| t.transform_point(*p))
            })
            .collect();
        let points = voxel_downsample(&points, c.submap_voxel_m);
        (points.len() >= c.min_submap_points).then_some((points, views))
    }

    /// The whole map while no position is known, the estimate's 3-sigma box widened by
    /// `[way_back] margin_m` (at most `within_m`) when lost and by `agree_m`
    /// otherwise; headings within the compass's
    /// trust of its heading at the keyframe, or all of them without one.
    fn window(&self, slam: &mut Slam, k: usize) -> SearchWindow {
        let c = &self.config;
        let estimate = slam.values().at(k);
        let compass = slam.compass_at(slam.keyframes()[k].time);
        let centre = Pose2::new(estimate.x, estimate.y, compass.unwrap_or(estimate.yaw));
        let trust = match self.state {
            LocalisationState::Lost => c.way_back.heading_deg,
            _ => c.compass_trust_deg,
        };
        let half_angle_rad = compass.map(|_| trust.to_radians());
        // No position known yet, nor a coarse start: the whole map.
        if !slam.is_anchored() && self.coarse.is_none() {
            return SearchWindow { centre, half_extent_m: None, half_angle_rad };
        }
        if let (LocalisationState::Localising, Some((map, graph, radius))) = (self.state, self.coarse) {
            // Carried from the request by the graph's own motion since.
            let now = map.compose(&graph.between(&estimate));
            let centre = Pose2::new(now.x, now.y, compass.unwrap_or(now.yaw));
            let half = radius + c.acceptance.agree_m;
            return SearchWindow { centre, half_extent_m: Some([half, half]), half_angle_rad };
        }
        let half = |sigma: f64| match self.state {
            LocalisationState::Lost => (3.0 * sigma + c.way_back.margin_m).min(c.way_back.within_m),
            _ => 3.0 * sigma + c.acceptance.agree_m,
        };
        let cov = slam.latest_covariance().unwrap_or_else(Mat3::zeros);
        let half_extent_m = [half(cov[(0, 0)].max(0.0).sqrt()), half(cov[(1, 1)].max(0.0).sqrt())];
        SearchWindow { centre, half_extent_m: Some(half_extent_m), half_angle_rad }
    }
}

fn position_sigma(cov: &Mat3) -> f64 {
    (cov[(0, 0)] + cov[(1, 1)]).max(0.0).sqrt()
}
