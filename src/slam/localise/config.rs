//! The localisation's settings (`[slam.localisation]`, with `[slam.localisation.acceptance]`
//! and `[slam.localisation.way_back]`): apart from its driver, as `SlamConfig` holds them.

use crate::overhead::matcher::MatcherConfig;
use serde::{Deserialize, Serialize};

#[derive(Debug, Clone, Copy, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields, default)]
pub struct LocalisationConfig {
    /// Localise with the global matcher where the fix is missing or loose, and watch for being
    /// lost (with a map only).
    pub enable: bool,
    /// A fix this good (sigmas, m and degrees) is taken as localised at once: the overhead-image
    /// registration's own search covers it (the paper's 1 m / 1 deg).
    pub trust_fix_m: f64,
    pub trust_fix_deg: f64,
    /// The submap: keyframes back along the track over this much travel, metres; no search
    /// before `min_travel_m`, or with fewer than `min_submap_points` after a voxel filter.
    pub submap_travel_m: f64,
    pub min_travel_m: f64,
    pub submap_voxel_m: f64,
    pub min_submap_points: usize,
    /// A keyframe with this many CFAR points sees structure (for the time to localise).
    pub structure_points: usize,
    /// Searches while localising or lost: every this many keyframes.
    pub search_every_keyframes: usize,
    /// How far the compass heading is trusted, degrees either side: the matcher's angular window
    /// for the first localisation.
    pub compass_trust_deg: f64,
    /// Added to the matcher's covariance when an answer anchors the graph (sigmas: m, m, deg).
    /// The 40 poses accepted in `benches/localisation_table.py` were up to 0.97 m and 1.8 deg
    /// off the truth: within three of these with the matcher's own. (1 m / 1 deg was tried: the
    /// table's MAE after localising 0.39 / 0.37 / 0.41 m against 0.37 / 0.34 / 0.37 m.)
    pub anchor_sigmas: [f64; 3],
    pub acceptance: AcceptanceConfig,
    pub way_back: WayBackConfig,
    pub matcher: MatcherConfig,
}

/// When a hypothesis is accepted.
#[derive(Debug, Clone, Copy, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields, default)]
pub struct AcceptanceConfig {
    /// The best hypothesis scores at least this (mean likelihood of the submap's points, 0 to 1)
    /// and at least `min_ratio` times the second's, in `confirmations` or more searches in a row
    /// that agree within `agree_m` and `agree_deg`, until the product of their ratios reaches
    /// `evidence_ratio`: a clear answer at once, a narrow one held for longer.
    pub score: f64,
    pub min_ratio: f64,
    pub confirmations: usize,
    pub evidence_ratio: f64,
    pub agree_m: f64,
    pub agree_deg: f64,
    /// A hypothesis is dropped where less than `min_seen` of the waterline the map predicts in
    /// the submap's views lies within `seen_within_m` of its returns
    /// (`CorrelativeMatcher::predicted_seen`).
    pub min_seen: f64,
    pub seen_within_m: f64,
}

/// When the estimate is lost, and how the way back is searched for.
#[derive(Debug, Clone, Copy, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields, default)]
pub struct WayBackConfig {
    /// Lost: this many registrations in a row that saw structure and gave no accepted factor.
    pub lost_after_failures: usize,
    /// Lost: the estimate's position sigma (root of the position block's trace) above this, m.
    pub lost_sigma_m: f64,
    /// How far from the estimate the way back is looked for, metres (north and east either
    /// side): `margin_m` wider than the estimate's 3 sigma, but never beyond `within_m`, as the
    /// sigma grows without bound while nothing registers. An estimate or a fix that is off by
    /// more than that cannot be told from a map whose georeference is that far off, which must
    /// never be taken.
    pub margin_m: f64,
    pub within_m: f64,
    /// Its headings, degrees either side of the compass: a map turned by a few degrees fits a
    /// submap a few metres off as well as the truth does (a mask turned 5 deg about its centre
    /// was taken at 2.8 deg, at 3 deg), so only a heading the compass holds to is searched. A
    /// compass worse than this leaves the vehicle lost, not misplaced.
    pub heading_deg: f64,
    /// The way back contradicts what the graph held: each of its searches must score this well
    /// and be this clear (`[acceptance] score` and `min_ratio` for the first localisation, where
    /// nothing is contradicted). On the fly-throughs the true ways back score 0.69 to 0.83 with
    /// ratios of 1.23 to 1.40; a map 30 m off fitted at 0.54 and 0.58 (docs/results.md).
    pub score: f64,
    pub min_ratio: f64,
    /// Keyframes the way back is searched for before it is given up for the dive.
    pub keyframes: usize,
}

impl Default for LocalisationConfig {
    fn default() -> Self {
        Self {
            enable: true,
            trust_fix_m: 2.0,
            trust_fix_deg: 5.0,
            submap_travel_m: 60.0,
            min_travel_m: 15.0,
            submap_voxel_m: 0.5,
            min_submap_points: 300,
            structure_points: 30,
            search_every_keyframes: 3,
            compass_trust_deg: 10.0,
            anchor_sigmas: [0.5, 0.5, 1.0],
            acceptance: AcceptanceConfig::default(),
            way_back: WayBackConfig::default(),
            matcher: MatcherConfig::default(),
        }
    }
}

impl Default for AcceptanceConfig {
    fn default() -> Self {
        Self {
            score: 0.5,
            min_ratio: 1.03,
            confirmations: 3,
            evidence_ratio: 1.5,
            agree_m: 2.0,
            agree_deg: 3.0,
            min_seen: 0.3,
            seen_within_m: 1.0,
        }
    }
}

impl Default for WayBackConfig {
    fn default() -> Self {
        Self {
            lost_after_failures: 20,
            lost_sigma_m: 5.0,
            margin_m: 15.0,
            within_m: 25.0,
            heading_deg: 2.0,
            score: 0.65,
            min_ratio: 1.2,
            keyframes: 30,
        }
    }
}
