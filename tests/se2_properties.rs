//! SE(2) properties: exp/log, compose/inverse, adjoint, Jacobians, near 0 and near +-pi.

use oislam::geometry::{Mat3, Pose2, Tangent, right_jacobian, wrap_angle};
use proptest::prelude::*;
use std::f64::consts::PI;

fn pose() -> impl Strategy<Value = Pose2> {
    prop_oneof![
        (-50.0..50.0f64, -50.0..50.0f64, -PI..PI).prop_map(|(x, y, t)| Pose2::new(x, y, t)),
        // Near 0 and near +-pi, where the formulas switch to series or wrap.
        (-1.0..1.0f64, -1.0..1.0f64, -1e-7..1e-7f64).prop_map(|(x, y, t)| Pose2::new(x, y, t)),
        (-5.0..5.0f64, -5.0..5.0f64, -1e-6..1e-6f64).prop_map(|(x, y, t)| Pose2::new(x, y, PI - t.abs())),
        (-5.0..5.0f64, -5.0..5.0f64, 0.0..1e-6f64).prop_map(|(x, y, t)| Pose2::new(x, y, -PI + t + 1e-9)),
    ]
}

fn tangent() -> impl Strategy<Value = Tangent> {
    prop_oneof![
        (-20.0..20.0f64, -20.0..20.0f64, -3.1..3.1f64).prop_map(|(a, b, c)| Tangent::new(a, b, c)),
        (-1.0..1.0f64, -1.0..1.0f64, -1e-8..1e-8f64).prop_map(|(a, b, c)| Tangent::new(a, b, c)),
    ]
}

fn close(a: &Pose2, b: &Pose2, tol: f64) -> bool {
    (a.x - b.x).abs() < tol && (a.y - b.y).abs() < tol && wrap_angle(a.yaw - b.yaw).abs() < tol
}

proptest! {
    #[test]
    fn exp_log_round_trip(p in pose()) {
        prop_assert!(close(&Pose2::exp(&p.log()), &p, 1e-9));
    }

    #[test]
    fn log_exp_round_trip(v in tangent()) {
        let back = Pose2::exp(&v).log();
        prop_assert!((back - v).norm() < 1e-8 * (1.0 + v.norm()), "{v} -> {back}");
    }

    #[test]
    fn compose_inverse_and_associativity(a in pose(), b in pose(), c in pose()) {
        prop_assert!(close(&a.compose(&a.inverse()), &Pose2::IDENTITY, 1e-9));
        prop_assert!(close(&a.inverse().compose(&a), &Pose2::IDENTITY, 1e-9));
        prop_assert!(close(&a.compose(&b).compose(&c), &a.compose(&b.compose(&c)), 1e-8));
        prop_assert!(close(&a.compose(&b).inverse(), &b.inverse().compose(&a.inverse()), 1e-8));
        prop_assert!(close(&a.compose(&a.between(&b)), &b, 1e-8));
    }

    #[test]
    fn adjoint_moves_perturbations_across(a in pose(), v in tangent()) {
        let left = a.compose(&Pose2::exp(&v));
        let right = Pose2::exp(&(a.adjoint() * v)).compose(&a);
        prop_assert!(close(&left, &right, 1e-7 * (1.0 + v.norm())));
    }

    #[test]
    fn right_jacobian_matches_numerical_differentiation(v in tangent()) {
        let jr = right_jacobian(&v);
        let h = 1e-6;
        let mut num = Mat3::zeros();
        let base = Pose2::exp(&v);
        for k in 0..3 {
            let mut d = Tangent::zeros();
            d[k] = h;
            let plus = base.local(&Pose2::exp(&(v + d)));
            d[k] = -h;
            let minus = base.local(&Pose2::exp(&(v + d)));
            num.set_column(k, &((plus - minus) / (2.0 * h)));
        }
        prop_assert!((jr - num).abs().max() < 1e-5 * (1.0 + v.norm()), "{jr} vs {num}");
    }
}
