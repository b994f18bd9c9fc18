//! Registration of a keyframe to the overhead map, behind one seam: a candidate image in, the
//! correction of the carving pose (with its information) out. Both implementations end in the
//! same alignment to the candidate's structure outlines: the direct registration aligns the
//! sonar's CFAR points, the paper's network (`network.rs`) the outlines of its synthetic image.
#![warn(missing_docs)]

use super::candidate::CandidateImage;
use crate::clock::{StageClock, timed};
use crate::geometry::{Mat3, Point2, Pose2, Tangent};
use crate::slam::icp::{ConsensusGrid, GuessSearch, Icp, IcpConfig, ScanTarget, WindowScores};
use crate::slam::pcm::CHI2_3DOF_99;
use crate::slam::projection::voxel_downsample;
use serde::{Deserialize, Serialize};

/// Why a registration gave no factor (the keys of the report's counts).
pub type Rejection = &'static str;

/// What a registration found: the sonar's pose in the candidate's frame (the frame of the
/// carving pose), so that the sonar's map pose is `carving pose ∘ correction`.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct Registration {
    /// The sonar's pose in the candidate's frame.
    pub correction: Pose2,
    /// Information of `correction` (tangent x, y, yaw; right perturbation).
    pub information: Mat3,
    /// Share of the aligned points within `overlap_distance_m` of the map's outline.
    pub overlap: f64,
    /// Points aligned (the sonar's, or the synthetic image's outline).
    pub source_points: usize,
    /// Points of the map's outline in the candidate.
    pub target_points: usize,
    /// The registration that found it (`OverheadRegistration::name`).
    pub by: &'static str,
}

/// Seconds a registration spent per stage, by the caller's clock.
pub type StageSeconds = Vec<(&'static str, f64)>;

/// The seam: registers a candidate image (which carries the keyframe's CFAR points).
pub trait OverheadRegistration: Send + Sync {
    /// The name the configuration and the reports use (`direct`, `network`, `hybrid`).
    fn name(&self) -> &'static str;
    /// Registers `candidate`: the correction, or why there is none, and the seconds each stage
    /// took by `clock` (which only times; the answer never depends on it).
    fn register(
        &self,
        candidate: &CandidateImage,
        clock: &dyn StageClock,
    ) -> (Result<Registration, Rejection>, StageSeconds);
}

#[derive(Debug, Clone, Copy, PartialEq, Serialize, Deserialize)]
/// How a registration aligns to the map's outlines and which answers it gates out
/// (`[slam.overhead.alignment]`).
#[serde(deny_unknown_fields, default)]
pub struct AlignmentConfig {
    /// Voxel of the outline points, metres.
    pub voxel_size_m: f64,
    /// Points the aligned source needs (the sonar's, or the synthetic image's outline).
    pub min_source_points: usize,
    /// Outline points the map needs within the candidate.
    pub min_target_points: usize,
    /// Search window of the initial guess around the carving pose. Wider windows were tried
    /// (three sigmas of the marginal): in a marina they find the wrong slip more often than
    /// they rescue a keyframe carved more than 2 m off.
    pub search: GuessSearch,
    /// A second peak of the search far from the match (beyond what its information allows)
    /// scoring at least this share of the best makes the match ambiguous: piers, fingers and
    /// pilings repeat every few metres.
    pub ambiguity_ratio: f64,
    /// The point-to-point ICP that refines the search's best guess.
    pub icp: IcpConfig,
    /// Overlap: share of source points with a target point within `overlap_distance_m`.
    pub overlap_distance_m: f64,
    /// 0.8 in simulation (the paper), 0.95 for field data.
    pub min_overlap: f64,
    /// Largest correction accepted: beyond it the map is not where the estimate says.
    pub max_correction_m: f64,
    /// Largest turn accepted, degrees.
    pub max_correction_deg: f64,
}

impl Default for AlignmentConfig {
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
            ambiguity_ratio: 0.9,
            icp: IcpConfig { max_correspondence_m: 1.5, overlap_distance_m: 1.0, ..IcpConfig::default() },
            overlap_distance_m: 1.0,
            min_overlap: 0.8,
            max_correction_m: 4.0,
            max_correction_deg: 6.0,
        }
    }
}

/// Aligns points in the sonar's frame to the candidate's structure outlines: the consensus
/// search around the carving pose, ICP, then the gates (overlap, size of the correction,
/// ambiguity).
pub struct OutlineAlignment {
    config: AlignmentConfig,
    icp: Icp,
}

impl OutlineAlignment {
    /// An alignment with these settings.
    pub fn new(config: AlignmentConfig) -> Self {
        Self { icp: Icp::new(config.icp), config }
    }

    /// The settings it was built with.
    pub fn config(&self) -> &AlignmentConfig {
        &self.config
    }

    /// Registers `source` (sonar frame) to `candidate`'s `outlines_of` for the registration `by`,
    /// adding its stages to `seconds`.
    pub fn align(
        &self,
        by: &'static str,
        source: &[Point2],
        candidate: &CandidateImage,
        outlines_of: Outlines,
        clock: &dyn StageClock,
        seconds: &mut StageSeconds,
    ) -> Result<Registration, Rejection> {
        let c = &self.config;
        let (target, dt) = timed(clock, || {
            let mut outlines = candidate.outline_points();
            if outlines_of == Outlines::StructureAndVessels {
                outlines.extend(candidate.vessel_outline_points());
            }
            voxel_downsample(&outlines, c.voxel_size_m)
        });
        seconds.push(("outline", dt));
        if source.len() < c.min_source_points {
            return Err("too few synthetic outline points");
        }
        if target.len() < c.min_target_points {
            return Err("too little structure in the footprint");
        }
        let (aligned, dt) = timed(clock, || {
            let grid = ConsensusGrid::new(&target, c.search.cell_m, c.search.consensus_distance_m)?;
            let scored = grid.score_window(source, &Pose2::IDENTITY, &c.search);
            let best = scored.best();
            let target = ScanTarget::new(target.clone())?;
            let r = self.icp.align(source, &target, scored.poses[best])?;
            let rival = strongest_rival(&scored, best, &r.transform, &r.information, &c.search);
            Some((r, target, rival))
        });
        seconds.push(("icp", dt));
        let Some((r, target, rival)) = aligned else { return Err("icp failed") };
        let (overlap, dt) = timed(clock, || target.overlap(source, &r.transform, c.overlap_distance_m));
        seconds.push(("overlap", dt));
        if r.transform.translation().norm() > c.max_correction_m
            || r.transform.yaw.abs() > c.max_correction_deg.to_radians()
        {
            return Err("correction too large");
        }
        if overlap < c.min_overlap {
            return Err("overlap too small");
        }
        if rival >= c.ambiguity_ratio {
            return Err("ambiguous");
        }
        Ok(Registration {
            correction: r.transform,
            information: r.information,
            overlap,
            source_points: source.len(),
            target_points: target.points.len(),
            by,
        })
    }
}

/// What a registration aligns to.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum Outlines {
    /// The static structure: what the factor measures against.
    Structure,
    /// The structure and the vessels the image shows: what the sonar heard, where the
    /// vessels have not moved since.
    StructureAndVessels,
}

/// Sonar CFAR points straight to the mask's structure outlines. The sonar hears hulls, and a
/// row of moored hulls shifted by one slip fits the finger docks beside them as well as the
/// truth fits the pier's pilings: with `vessel_check`, where the image shows vessels in the
/// footprint, the points are aligned to the structure and vessels together as well, and where
/// that finds another solution than the structure alone (`same_solution`) the keyframe gives
/// no factor. Vessels move, so they only ever veto.
pub struct DirectRegistration {
    alignment: OutlineAlignment,
    vessel_check: bool,
}

impl DirectRegistration {
    /// A direct registration; `vessel_check` lets the image's vessels veto a factor.
    pub fn new(config: AlignmentConfig, vessel_check: bool) -> Self {
        Self { alignment: OutlineAlignment::new(config), vessel_check }
    }
}

/// Whether two registrations of the same keyframe found the same solution: hulls pull an
/// alignment by a few decimetres (their outlines are rougher than a pier's), a slip over is
/// metres, so the bound is what makes a factor wrong (1 m, 2 deg), not their covariances.
fn same_solution(a: &Registration, b: &Registration) -> bool {
    let e = a.correction.local(&b.correction);
    e.fixed_rows::<2>(0).norm() <= SAME_SOLUTION_M && e[2].abs() <= SAME_SOLUTION_DEG.to_radians()
}

const SAME_SOLUTION_M: f64 = 1.0;
const SAME_SOLUTION_DEG: f64 = 2.0;

impl OverheadRegistration for DirectRegistration {
    fn name(&self) -> &'static str {
        "direct"
    }

    fn register(
        &self,
        candidate: &CandidateImage,
        clock: &dyn StageClock,
    ) -> (Result<Registration, Rejection>, StageSeconds) {
        let mut seconds = Vec::new();
        if candidate.points.len() < self.alignment.config.min_source_points {
            return (Err("too few sonar points"), seconds);
        }
        let r =
            self.alignment.align(self.name(), &candidate.points, candidate, Outlines::Structure, clock, &mut seconds);
        let r = match r {
            Ok(r) if self.vessel_check && candidate.vessels.contains(&1) => {
                let with = self.alignment.align(
                    self.name(),
                    &candidate.points,
                    candidate,
                    Outlines::StructureAndVessels,
                    clock,
                    &mut seconds,
                );
                match with {
                    Ok(w) if !same_solution(&r, &w) => Err("vessels disagree"),
                    _ => Ok(r),
                }
            }
            r => r,
        };
        (r, seconds)
    }
}

/// One registration, and where it gives no factor, another: the direct registration first,
/// whose factors are the more precise (the sonar's own points on the mask), then the network,
/// which registers where the direct one cannot (too few points for it, or returns from boats
/// and pilings that the mask does not hold).
pub struct Fallback {
    /// Tried first; its answer stands when it gives one.
    pub first: Box<dyn OverheadRegistration>,
    /// Tried where the first gives no factor.
    pub then: Box<dyn OverheadRegistration>,
}

impl OverheadRegistration for Fallback {
    fn name(&self) -> &'static str {
        "hybrid"
    }

    fn register(
        &self,
        candidate: &CandidateImage,
        clock: &dyn StageClock,
    ) -> (Result<Registration, Rejection>, StageSeconds) {
        let (r, mut seconds) = self.first.register(candidate, clock);
        if r.is_ok() {
            return (r, seconds);
        }
        let (r, more) = self.then.register(candidate, clock);
        seconds.extend(more);
        (r, seconds)
    }
}

/// The score, as a share of the best's, of the strongest other peak of the search window that
/// the match's information (widened by the window's step) says cannot be the same pose.
fn strongest_rival(
    scored: &WindowScores,
    best: usize,
    matched: &Pose2,
    information: &Mat3,
    window: &GuessSearch,
) -> f64 {
    let top = scored.scores[best];
    if top == 0 {
        return 0.0;
    }
    let step = 2.0 * window.half_width_m / (window.translation_steps.max(2) - 1) as f64;
    let rot_step = 2.0 * window.half_angle_deg.to_radians() / (window.rotation_steps.max(2) - 1) as f64;
    let resolution = Mat3::from_diagonal(&Tangent::new(step * step, step * step, rot_step * rot_step));
    let Some(bound) = (information + Mat3::identity() * 1e-9).try_inverse().map(|c| c + resolution) else {
        return 0.0;
    };
    let Some(weight) = bound.try_inverse() else { return 0.0 };
    scored
        .peaks()
        .into_iter()
        .filter(|&i| {
            let e = matched.local(&scored.poses[i]);
            (e.transpose() * weight * e)[(0, 0)] > CHI2_3DOF_99
        })
        .map(|i| scored.scores[i] as f64 / top as f64)
        .fold(0.0, f64::max)
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::clock::NoClock;
    use crate::overhead::candidate::{Fan, carve};
    use crate::overhead::mask::{MaskBuilder, PixelTransform};
    use crate::overhead::{Georeference, MaskClass};

    /// A 60 m map at 0.1 m/px, north-up about the origin, painted by `class(north, east)`.
    fn painted(class: impl Fn(f64, f64) -> MaskClass) -> crate::overhead::OverheadMap {
        let georef = Georeference { latitude_deg: 40.0, longitude_deg: -74.0, x_axis_heading_deg: 0.0 };
        let t = PixelTransform {
            origin: Point2::new(30.0, -30.0),
            column_step: Point2::new(0.0, 0.1),
            row_step: Point2::new(-0.1, 0.0),
        };
        let mut b = MaskBuilder::new(georef, t, 600, 600);
        for r in 0..600 {
            let north = 30.0 - r as f64 * 0.1;
            b.push_row((0..600).map(|c| class(north, -30.0 + c as f64 * 0.1)));
        }
        b.finish()
    }

    /// 0.6 m square pilings at `centres` (north, east).
    fn pilings(centres: &[Point2]) -> crate::overhead::OverheadMap {
        painted(|north, east| {
            let on = centres.iter().any(|p| (p.x - north).abs() <= 0.3 && (p.y - east).abs() <= 0.3);
            if on { MaskClass::Structure } else { MaskClass::Water }
        })
    }

    /// What the sonar at the origin facing north hears: the near faces of the pilings in range.
    fn returns(centres: &[Point2]) -> Vec<Point2> {
        centres
            .iter()
            .filter(|p| p.x > 2.0 && p.norm() < 18.0)
            .flat_map(|p| (-2..=2).map(move |k| Point2::new(p.x - 0.3, p.y + 0.12 * k as f64)))
            .collect()
    }

    fn candidate(centres: &[Point2]) -> CandidateImage {
        let fan = Fan { min_bearing: -65f64.to_radians(), max_bearing: 65f64.to_radians(), range_m: 20.0 };
        carve(&pilings(centres), Pose2::IDENTITY, fan, &returns(centres))
    }

    fn register(centres: &[Point2]) -> Result<Registration, Rejection> {
        DirectRegistration::new(AlignmentConfig::default(), true).register(&candidate(centres), &NoClock).0
    }

    /// Pilings every 1.8 m: a shift by one spacing fits as well as the truth.
    fn lattice() -> Vec<Point2> {
        (-10..=10).flat_map(|i| (-10..=10).map(move |j| Point2::new(1.8 * i as f64, 1.8 * j as f64))).collect()
    }

    fn scattered_pilings() -> Vec<Point2> {
        let mut x = 0x9e37_79b9_7f4a_7c15u64;
        let mut next = || {
            x ^= x << 13;
            x ^= x >> 7;
            x ^= x << 17;
            (x >> 11) as f64 / (1u64 << 53) as f64
        };
        (0..60).map(|_| Point2::new(3.0 + 14.0 * next(), -14.0 + 28.0 * next())).collect()
    }

    #[test]
    fn a_lattice_of_pilings_is_ambiguous_and_an_irregular_field_is_not() {
        assert_eq!(register(&lattice()).err(), Some("ambiguous"));
        // The same number of pilings scattered: one pose fits.
        let r = register(&scattered_pilings()).expect("an irregular field registers");
        assert!(r.correction.translation().norm() < 0.3, "{:?}", r.correction);
        assert_eq!(r.by, "direct");
    }

    /// A pier along north (its deck east -14..-9 m, its pilings heard at irregular places along
    /// the edge: they fit any shift along it), a floating platform across at north 4.5..5.5 m,
    /// and a boat moored beyond it between two mooring pilings, whose hull's near face at 7 m (and the
    /// start of its sides) the sonar hears. Moved 1.5 m south the hull's face fits the platform's far face.
    fn moored_boat(boat_in_image: bool) -> CandidateImage {
        let within = |v: f64, lo: f64, hi: f64| (lo..=hi).contains(&v);
        let mooring = [Point2::new(7.5, 0.2), Point2::new(7.5, -8.2)];
        let map = painted(|n, e| {
            let deck = within(e, -14.0, -9.0) && within(n, -5.0, 25.0);
            let platform = within(n, 4.5, 5.5) && within(e, -7.0, -1.0);
            let piling = mooring.iter().any(|p| (p.x - n).abs() <= 0.3 && (p.y - e).abs() <= 0.3);
            if deck || platform || piling {
                MaskClass::Structure
            } else if boat_in_image && within(n, 7.0, 9.0) && within(e, -7.0, -1.0) {
                MaskClass::Vessel
            } else {
                MaskClass::Water
            }
        });
        let mut points: Vec<Point2> =
            [3.1, 5.3, 6.2, 9.9, 11.4, 13.0, 16.7, 17.5].iter().map(|&n| Point2::new(n, -8.95)).collect();
        points.extend((0..41).map(|k| Point2::new(7.05, -7.0 + 0.15 * k as f64)));
        points.extend([-6.95, -1.05].iter().flat_map(|&e| (1..7).map(move |k| Point2::new(7.05 + 0.25 * k as f64, e))));
        for p in mooring {
            points.extend((-2..=2).map(|k| Point2::new(p.x - 0.25, p.y + 0.12 * k as f64)));
        }
        let fan = Fan { min_bearing: -65f64.to_radians(), max_bearing: 65f64.to_radians(), range_m: 20.0 };
        carve(&map, Pose2::IDENTITY, fan, &points)
    }

    #[test]
    fn a_hull_that_fits_the_structure_a_berth_over_is_vetoed_by_the_vessel_the_image_shows() {
        let direct = |check: bool, c: &CandidateImage| {
            DirectRegistration::new(AlignmentConfig::default(), check).register(c, &NoClock).0
        };
        // The structure alone takes the hull for the platform: 1.5 m south, a wrong factor.
        let fooled = direct(false, &moored_boat(true)).expect("the structure alone registers");
        assert!((fooled.correction.x + 1.5).abs() < 0.3, "{:?}", fooled.correction);
        // With the boat the image shows, the truth explains more: the two disagree, no factor.
        assert_eq!(direct(true, &moored_boat(true)).err(), Some("vessels disagree"));
        // Where the image shows no vessel there is nothing to check against.
        assert_eq!(direct(true, &moored_boat(false)).map(|r| r.correction), Ok(fooled.correction));
    }

    #[test]
    fn the_fallback_registers_with_the_second_only_where_the_first_gives_no_factor() {
        let strict = AlignmentConfig { min_overlap: 1.01, ..AlignmentConfig::default() };
        let c = candidate(&scattered_pilings());
        let either = |first: AlignmentConfig| Fallback {
            first: Box::new(DirectRegistration::new(first, true)),
            then: Box::new(DirectRegistration::new(AlignmentConfig::default(), true)),
        };
        let icps = |s: &StageSeconds| s.iter().filter(|(stage, _)| *stage == "icp").count();
        // The first registers: the second is not asked.
        let (r, seconds) = either(AlignmentConfig::default()).register(&c, &NoClock);
        assert!(r.is_ok() && icps(&seconds) == 1, "{r:?} {seconds:?}");
        // The first rejects: the second's factor, with both stages' seconds.
        let (r, seconds) = either(strict).register(&c, &NoClock);
        assert!(r.is_ok() && icps(&seconds) == 2, "{r:?} {seconds:?}");
        // Both reject: the second's reason.
        let (r, _) = either(strict).register(&candidate(&lattice()), &NoClock);
        assert_eq!(r.err(), Some("ambiguous"));
    }
}
