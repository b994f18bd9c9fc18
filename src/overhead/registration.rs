//! Registration of a keyframe to the overhead map, behind one seam: a candidate image in, the
//! correction of the carving pose (with its information) out. The direct registration aligns
//! the sonar's CFAR points to the structure outlines of the candidate; the paper's network is a
//! second implementation of the same trait.

use super::candidate::CandidateImage;
use crate::geometry::{Mat3, Point2, Pose2};
use crate::slam::icp::{ConsensusGrid, GuessSearch, Icp, IcpConfig, ScanTarget};
use crate::slam::projection::voxel_downsample;
use serde::{Deserialize, Serialize};

/// Why a registration gave no factor (the keys of the report's counts).
pub type Rejection = &'static str;

/// What a registration found: the sonar's pose in the candidate's frame (the frame of the
/// carving pose), so that the sonar's map pose is `carving pose ∘ correction`.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct Registration {
    pub correction: Pose2,
    /// Information of `correction` (tangent x, y, yaw; right perturbation).
    pub information: Mat3,
    pub overlap: f64,
    pub source_points: usize,
    pub target_points: usize,
}

/// Seconds a registration spent per stage, from the caller's clock.
pub type StageSeconds = Vec<(&'static str, f64)>;

/// The seam: registers a candidate image (which carries the keyframe's CFAR points).
pub trait OverheadRegistration: Send {
    fn name(&self) -> &'static str;
    fn register(
        &self,
        candidate: &CandidateImage,
        now: &dyn Fn() -> f64,
    ) -> (Result<Registration, Rejection>, StageSeconds);
}

#[derive(Debug, Clone, Copy, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields, default)]
pub struct DirectRegistrationConfig {
    /// Voxel of the outline points, metres.
    pub voxel_size_m: f64,
    pub min_source_points: usize,
    pub min_target_points: usize,
    /// Search window of the initial guess around the carving pose.
    pub search: GuessSearch,
    pub icp: IcpConfig,
    /// Overlap: share of source points with a target point within `overlap_distance_m`.
    pub overlap_distance_m: f64,
    /// 0.8 in simulation (the paper), 0.95 for field data.
    pub min_overlap: f64,
    /// Largest correction accepted: beyond it the map is not where the estimate says.
    pub max_correction_m: f64,
    pub max_correction_deg: f64,
}

impl Default for DirectRegistrationConfig {
    fn default() -> Self {
        Self {
            voxel_size_m: 0.5,
            min_source_points: 30,
            min_target_points: 30,
            search: GuessSearch {
                half_width_m: 2.0,
                half_angle_deg: 4.0,
                translation_steps: 9,
                rotation_steps: 5,
                cell_m: 0.2,
                consensus_distance_m: 0.6,
            },
            icp: IcpConfig { max_correspondence_m: 1.5, overlap_distance_m: 1.0, ..IcpConfig::default() },
            overlap_distance_m: 1.0,
            min_overlap: 0.8,
            max_correction_m: 4.0,
            max_correction_deg: 6.0,
        }
    }
}

/// Sonar CFAR points straight to the mask's structure outlines.
pub struct DirectRegistration {
    config: DirectRegistrationConfig,
    icp: Icp,
}

impl DirectRegistration {
    pub fn new(config: DirectRegistrationConfig) -> Self {
        Self { icp: Icp::new(config.icp), config }
    }
}

impl OverheadRegistration for DirectRegistration {
    fn name(&self) -> &'static str {
        "direct"
    }

    fn register(
        &self,
        candidate: &CandidateImage,
        now: &dyn Fn() -> f64,
    ) -> (Result<Registration, Rejection>, StageSeconds) {
        let c = &self.config;
        let mut seconds = Vec::new();
        let t0 = now();
        let target: Vec<Point2> = voxel_downsample(&candidate.outline_points(), c.voxel_size_m);
        let t1 = now();
        seconds.push(("outline", t1 - t0));
        let source = &candidate.points;
        if source.len() < c.min_source_points {
            return (Err("too few sonar points"), seconds);
        }
        if target.len() < c.min_target_points {
            return (Err("too little structure in the footprint"), seconds);
        }
        let aligned = (|| {
            let grid = ConsensusGrid::new(&target, c.search.cell_m, c.search.consensus_distance_m)?;
            let (start, _) = grid.search(source, &Pose2::IDENTITY, &c.search);
            let target = ScanTarget::new(target.clone())?;
            let r = self.icp.align(source, &target, start)?;
            Some((r, target))
        })();
        let t2 = now();
        seconds.push(("icp", t2 - t1));
        let Some((r, target)) = aligned else { return (Err("icp failed"), seconds) };
        let overlap = target.overlap(source, &r.transform, c.overlap_distance_m);
        seconds.push(("overlap", now() - t2));
        if r.transform.translation().norm() > c.max_correction_m
            || r.transform.yaw.abs() > c.max_correction_deg.to_radians()
        {
            return (Err("correction too large"), seconds);
        }
        if overlap < c.min_overlap {
            return (Err("overlap too small"), seconds);
        }
        let reg = Registration {
            correction: r.transform,
            information: r.information,
            overlap,
            source_points: source.len(),
            target_points: target.points.len(),
        };
        (Ok(reg), seconds)
    }
}
