//! Pairwise consistent measurement set maximisation (PCM): of a set of loop closures, keep
//! the largest subset whose members are pairwise consistent with each other and with the
//! odometry between them (Mayer et al.'s test, as the authors' system runs it, symmetrised).
//!
//! For loop closures `a: s_a -> t_a` and `b: s_b -> t_b` (measured `Z`, target-to-source), the
//! cycle `t_b -> t_a` (current estimate) `-> s_a` (`Z_a`) `-> s_b` (estimate) must reproduce
//! `Z_b`; the error's Mahalanobis norm under `C_a + C_b` must be below the chi-square bound.
//! The maximum clique of the consistency graph is exact (branch and bound), which is cheap
//! for the handful of candidates a sliding window holds.

use crate::geometry::{Mat3, Pose2};

/// One loop-closure candidate.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct LoopCandidate {
    pub source: usize,
    pub target: usize,
    /// Pose of the source keyframe in the target keyframe's frame.
    pub measured: Pose2,
    pub covariance: Mat3,
}

/// chi-square 0.99 quantile for 3 degrees of freedom.
pub const CHI2_3DOF_99: f64 = 11.345;

/// Whether two loop closures agree given the current pose estimates `poses`.
pub fn consistent(a: &LoopCandidate, b: &LoopCandidate, poses: &[Pose2], bound: f64) -> bool {
    let predicted_b = poses[b.target]
        .between(&poses[a.target])
        .compose(&a.measured)
        .compose(&poses[a.source].between(&poses[b.source]));
    let e = b.measured.local(&predicted_b);
    let cov = a.covariance + b.covariance;
    match cov.try_inverse() {
        Some(inf) => (e.transpose() * inf * e)[(0, 0)] < bound,
        None => false,
    }
}

/// Indices of the largest pairwise-consistent subset (ties: the lexicographically first).
pub fn maximum_consistent_set(candidates: &[LoopCandidate], poses: &[Pose2], bound: f64) -> Vec<usize> {
    let n = candidates.len();
    let adj: Vec<Vec<bool>> = (0..n)
        .map(|i| {
            (0..n)
                .map(|j| {
                    i != j
                        && consistent(&candidates[i], &candidates[j], poses, bound)
                        && consistent(&candidates[j], &candidates[i], poses, bound)
                })
                .collect()
        })
        .collect();
    maximum_clique(&adj)
}

/// The largest clique of a symmetric consistency graph (exact: branch and bound), ties to
/// the lexicographically first.
pub fn maximum_clique(adj: &[Vec<bool>]) -> Vec<usize> {
    let mut best = Vec::new();
    let mut current = Vec::new();
    fn grow(adj: &[Vec<bool>], from: usize, current: &mut Vec<usize>, best: &mut Vec<usize>) {
        if current.len() > best.len() {
            *best = current.clone();
        }
        for v in from..adj.len() {
            // Bound: even taking every remaining vertex cannot beat the best.
            if current.len() + (adj.len() - v) <= best.len() {
                return;
            }
            if current.iter().all(|&u| adj[u][v]) {
                current.push(v);
                grow(adj, v + 1, current, best);
                current.pop();
            }
        }
    }
    grow(adj, 0, &mut current, &mut best);
    best
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn a_planted_false_loop_closure_is_rejected() {
        // A straight corridor walked twice: keyframes 0..5 and 10..15 see the same places.
        let mut poses = Vec::new();
        for i in 0..20 {
            let x = if i < 10 { i as f64 } else { (i - 10) as f64 };
            poses.push(Pose2::new(x, if i < 10 { 0.0 } else { 0.3 }, 0.0));
        }
        let cov = Mat3::from_diagonal(&nalgebra::Vector3::new(0.01, 0.01, 0.0004));
        let truth = |s: usize, t: usize| poses[t].between(&poses[s]);
        let mut c: Vec<LoopCandidate> = (0..4)
            .map(|k| LoopCandidate { source: 10 + k, target: k, measured: truth(10 + k, k), covariance: cov })
            .collect();
        // The false one: keyframe 15 "matched" to keyframe 1 with a 3 m offset.
        c.insert(2, LoopCandidate { source: 15, target: 1, measured: Pose2::new(3.0, 0.3, 0.0), covariance: cov });
        let set = maximum_consistent_set(&c, &poses, CHI2_3DOF_99);
        assert_eq!(set, vec![0, 1, 3, 4]);
    }
}
