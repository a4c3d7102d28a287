//! The centre of a berry cluster from the front of its envelope.
//!
//! A goji cluster is berries on a rough shell around its centre (paper 002 takes the cluster as the
//! target). Stereo sees the front berries, the flanks of berries beside them and, through the gaps,
//! berries at the back: every visible point lies on or inside the envelope sphere, none outside. So
//! each point, with the envelope radius R from the silhouette and the viewing ray through the
//! silhouette's centre, implies a centre depth (its depth along the ray plus the sphere's half-chord
//! there); points on the envelope imply the true depth and points inside imply deeper ones. A low
//! quantile of the implied depths is the estimate, after dropping implied depths without company
//! (wrong matches). The quantile was chosen by measurement on goji rows of the virtual row: 0.06
//! (seeds 2, 4, 6, 11: mean error 2.5, 2.3, 2.3, 2.7 mm at 0.06 against 2.6, 2.6, 2.8, 2.8 mm at
//! 0.12; at 0.03 single bad matches start to take over).

use crate::sphere_fit::SphereFit;
use nalgebra::{Matrix3, Point3, Vector3};

/// Half-width of the window in which an implied depth must have company, metres.
const DENSITY_WINDOW_M: f64 = 0.001;

/// Centre on the unit ray `axis` (camera frame, through the silhouette centre) of the envelope of
/// radius `radius` fronted by `points`; `None` with fewer than `min_points` inside the silhouette.
pub fn envelope_centre(
    points: &[Point3<f64>],
    axis: &Vector3<f64>,
    radius: f64,
    quantile: f64,
    min_points: usize,
) -> Option<SphereFit> {
    let axis = axis.normalize();
    let mut implied: Vec<(f64, usize)> = points
        .iter()
        .enumerate()
        .filter_map(|(i, p)| {
            let t = p.coords.dot(&axis);
            let rho2 = (p.coords - axis * t).norm_squared();
            (rho2 < radius * radius).then(|| (t + (radius * radius - rho2).sqrt(), i))
        })
        .collect();
    if implied.len() < min_points.max(3) {
        return None;
    }
    implied.sort_by(|a, b| a.0.total_cmp(&b.0));
    // A wrong match (or a pixel of something in front) implies a centre too near, and the quantile
    // would follow a handful of them: keep only depths with enough company within +-1 mm.
    let company = (implied.len() / 30).max(5);
    let dense: Vec<(f64, usize)> = (0..implied.len())
        .filter(|&i| {
            let d = implied[i].0;
            let lo = implied.partition_point(|x| x.0 < d - DENSITY_WINDOW_M);
            let hi = implied.partition_point(|x| x.0 <= d + DENSITY_WINDOW_M);
            hi - lo > company
        })
        .map(|i| implied[i])
        .collect();
    if dense.len() < min_points.max(3) {
        return None;
    }
    let implied = dense;
    let k = ((implied.len() as f64 * quantile) as usize).min(implied.len() - 1);
    let t = implied[k].0;
    // Spread of the implied depths around the estimate among the front points, as its uncertainty.
    let front = &implied[..=k];
    let var = front.iter().map(|(d, _)| (d - t).powi(2)).sum::<f64>() / front.len() as f64;
    Some(SphereFit {
        centre: Point3::from(axis * t),
        radius,
        rms: var.sqrt(),
        inliers: implied.iter().map(|&(_, i)| i).collect(),
        covariance: axis * axis.transpose() * var + Matrix3::identity() * (var * 0.1),
    })
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn the_front_of_a_gappy_envelope_gives_its_centre() {
        let c = Vector3::new(0.01, -0.02, 0.5);
        let axis = c.normalize();
        let r = 0.018;
        let mut pts = Vec::new();
        for i in 0..400 {
            let t = i as f64 * 2.399_963;
            let z = 1.0 - 0.8 * (i as f64 + 0.5) / 400.0;
            let s = (1.0 - z * z).sqrt();
            let dir = Vector3::new(s * t.cos(), s * t.sin(), -z);
            // Every third point is a berry seen through a gap, well inside the envelope.
            let depth = if i % 3 == 0 { 0.4 * r } else { r };
            pts.push(Point3::from(c + dir * depth));
        }
        // And a few wrong matches far in front.
        for i in 0..8 {
            pts.push(Point3::from(c - axis * (0.03 + 0.004 * i as f64)));
        }
        let fit = envelope_centre(&pts, &axis, r, 0.2, 20).unwrap();
        assert!((fit.centre.coords - c).norm() < 0.001, "{:?}", fit.centre);
    }
}
