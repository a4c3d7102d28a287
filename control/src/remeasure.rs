//! The second look from the standoff: compare and fuse two estimates of one target.
//!
//! No seed paper re-measures: each localises once from its scan view and goes in open loop. For a
//! camera on the flange the runner looks again from beside the target's pre-approach point, the
//! camera orbited about the target ([`crate::planner::Planner::views_for`]), and the two estimates
//! are compared and fused here before the final approach.
//!
//! Why it helps: stereo depth error grows as Z² / (f B), and the standoff view is closer than the
//! scan (about 300 mm against 400-600 mm for the default bracket); the lever arm of a hand-eye
//! rotation error shrinks the same way; and a second viewpoint sees round a leaf the first did not.
//!
//! What it can and cannot see: each estimate is converted to the base frame through the flange pose
//! of its own capture, so an error `d` in the hand-eye translation moves the two by `R₁ d` and
//! `R₂ d`, and their difference is `(R₂ − R₁) d`: nothing along the axis of the rotation between the
//! two views, and nothing at all if the views share one orientation (which is why the view is
//! turned about the target rather than taken in the approach orientation).
//!
//! The difference is judged by its Mahalanobis distance under the sum of both covariances, each with
//! a pose share added (`pose_sigma`: the arm's repeatability and the hand-eye residual, which
//! perception's covariance does not hold). Fusion is the information-weighted mean, the linear
//! minimum-variance combination of two independent Gaussian estimates.

use handeye::{Base, Camera, Point};
use nalgebra::{Matrix3, Vector3};

/// A difference beyond this many sigma is reported as a discrepancy.
pub const DISCREPANCY_SIGMA: f64 = 3.0;

/// How the second look is judged, metres and radians.
#[derive(Clone, Copy, Debug, PartialEq)]
pub struct Policy {
    /// Targets whose estimates disagree (beyond [`DISCREPANCY_SIGMA`]) by more than this are skipped.
    pub skip_beyond: f64,
    /// Each estimate's pose share, 1 sigma per axis.
    pub pose_sigma: f64,
    /// How far the view orbits the target about the vertical from the pre-approach pose.
    pub view_turn: f64,
}

/// A target a capture expects to see, in its camera's frame: a second look searches where the
/// first put it.
#[derive(Clone, Copy, Debug, PartialEq)]
pub struct Expected {
    pub centre: Point<Camera>,
    pub radius: f64,
}

/// One estimate of a target's centre, base frame: the point and its covariance (m²).
#[derive(Clone, Copy, Debug, PartialEq)]
pub struct Estimate {
    pub point: Point<Base>,
    pub covariance: Matrix3<f64>,
}

/// What the second look found, for the report.
#[derive(Clone, Debug, PartialEq)]
pub enum Remeasured {
    /// Seen again and fused.
    Fused {
        /// The scan's estimate.
        scan: Point<Base>,
        /// The fused estimate less the scan's, metres.
        correction: Vector3<f64>,
        /// The distance between the two estimates, metres.
        difference: f64,
        /// The same in sigma of the difference.
        sigma: f64,
    },
    /// Not looked at again, or not seen again: the scan's estimate stands, for this reason.
    Unavailable(String),
}

impl Remeasured {
    /// The two estimates disagree beyond [`DISCREPANCY_SIGMA`].
    pub fn is_discrepant(&self) -> bool {
        matches!(self, Remeasured::Fused { sigma, .. } if *sigma > DISCREPANCY_SIGMA)
    }
}

/// The scan's and the standoff's estimate compared and fused.
#[derive(Clone, Copy, Debug, PartialEq)]
pub struct Comparison {
    pub fused: Estimate,
    /// Second less first, metres.
    pub difference: Vector3<f64>,
    /// The difference's Mahalanobis distance.
    pub sigma: f64,
}

impl Policy {
    fn with_pose_share(&self, c: &Matrix3<f64>) -> Matrix3<f64> {
        c + Matrix3::identity() * self.pose_sigma.powi(2)
    }

    /// Compares and fuses two estimates of one target. With a positive pose share both covariances
    /// are positive definite, so the inverses exist for any covariance perception returns (a
    /// non-finite one gives `None`).
    pub fn compare(&self, first: &Estimate, second: &Estimate) -> Option<Comparison> {
        let c1 = self.with_pose_share(&first.covariance);
        let c2 = self.with_pose_share(&second.covariance);
        let difference = second.point.coords() - first.point.coords();
        let sigma = (difference.transpose() * (c1 + c2).try_inverse()? * difference)[(0, 0)]
            .max(0.0)
            .sqrt();
        let (w1, w2) = (c1.try_inverse()?, c2.try_inverse()?);
        let covariance = (w1 + w2).try_inverse()?;
        let point = covariance * (w1 * first.point.coords() + w2 * second.point.coords());
        let fused = Estimate {
            point: Point::new(point.x, point.y, point.z),
            covariance,
        };
        (sigma.is_finite() && point.iter().all(|v| v.is_finite())).then_some(Comparison {
            fused,
            difference,
            sigma,
        })
    }
}

/// The estimate among `seen` nearest to `first`, if one lies within `gate` metres (a centre
/// further away than the target's own radius belongs to another target).
pub fn nearest(first: &Point<Base>, gate: f64, seen: &[Estimate]) -> Option<usize> {
    seen.iter()
        .enumerate()
        .map(|(k, e)| (k, e.point.distance(first)))
        .filter(|(_, d)| *d <= gate)
        .min_by(|a, b| a.1.total_cmp(&b.1))
        .map(|(k, _)| k)
}

#[cfg(test)]
mod tests {
    use super::*;

    const POLICY: Policy = Policy {
        skip_beyond: 0.005,
        pose_sigma: 0.0005,
        view_turn: 0.35,
    };

    fn estimate(p: [f64; 3], sigma: [f64; 3]) -> Estimate {
        Estimate {
            point: Point::new(p[0], p[1], p[2]),
            covariance: Matrix3::from_diagonal(&Vector3::from(sigma.map(|s| s * s))),
        }
    }

    #[test]
    fn the_fused_estimate_leans_to_the_tighter_one_axis_by_axis() {
        // The scan is 1.5 mm unsure in depth (x here), the close view 0.5 mm; pose share 0.5 mm.
        let scan = estimate([0.500, 0.0, 0.4], [0.0015, 0.0005, 0.0005]);
        let close = estimate([0.502, 0.001, 0.4], [0.0005, 0.0005, 0.0005]);
        let c = POLICY.compare(&scan, &close).unwrap();
        // Along x the variances are 2.5e-6 and 0.5e-6: weights 1/6 and 5/6.
        let fused = c.fused.point.coords();
        assert!(
            (fused.x - (0.500 + 0.002 * 5.0 / 6.0)).abs() < 1e-12,
            "{fused}"
        );
        // Along y they are equal: the mean.
        assert!((fused.y - 0.0005).abs() < 1e-12, "{fused}");
        assert!((c.fused.covariance[(0, 0)] - 1.0 / (1.0 / 2.5e-6 + 1.0 / 0.5e-6)).abs() < 1e-18);
        // sigma² = 2²/3 + 1²/1 (mm², over the summed variances 3 and 1 mm²).
        assert!(
            (c.sigma - (4.0f64 / 3.0 + 1.0).sqrt()).abs() < 1e-9,
            "{}",
            c.sigma
        );
        assert!((c.difference - Vector3::new(0.002, 0.001, 0.0)).norm() < 1e-12);
    }

    #[test]
    fn agreeing_estimates_are_not_a_discrepancy_and_a_far_one_is() {
        let scan = estimate([0.5, 0.0, 0.4], [0.001; 3]);
        let near = estimate([0.5005, 0.0, 0.4], [0.0005; 3]);
        let far = estimate([0.5065, 0.0, 0.4], [0.0005; 3]);
        let judge = |e: &Estimate| {
            let c = POLICY.compare(&scan, e).unwrap();
            Remeasured::Fused {
                scan: scan.point,
                correction: c.fused.point.coords() - scan.point.coords(),
                difference: c.difference.norm(),
                sigma: c.sigma,
            }
        };
        assert!(!judge(&near).is_discrepant());
        assert!(judge(&far).is_discrepant());
        assert!(!Remeasured::Unavailable("not seen".into()).is_discrepant());
    }

    #[test]
    fn a_non_finite_covariance_gives_no_comparison() {
        let scan = estimate([0.5, 0.0, 0.4], [0.001; 3]);
        let bad = estimate([0.5, 0.0, 0.4], [f64::NAN, 0.001, 0.001]);
        assert_eq!(POLICY.compare(&scan, &bad), None);
    }

    #[test]
    fn the_nearest_within_the_gate_is_taken_and_none_beyond_it() {
        let seen = [
            estimate([0.56, 0.0, 0.4], [0.001; 3]),
            estimate([0.503, 0.0, 0.4], [0.001; 3]),
            estimate([0.5, 0.02, 0.4], [0.001; 3]),
        ];
        let first = Point::new(0.5, 0.0, 0.4);
        assert_eq!(nearest(&first, 0.03, &seen), Some(1));
        assert_eq!(nearest(&first, 0.002, &seen), None);
        assert_eq!(nearest(&first, 0.03, &[]), None);
    }
}
