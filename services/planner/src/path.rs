//! Straight joint-space transitions, sampled finely enough that no step moves any point of the
//! object more than a given distance, and their cost by paper eq. 12.

use sandcell_cell::Joints;

/// The most a point at distance ≤ `reach_m` from the head origin moves for a joint step `dq`:
/// the translations plus the arc of each rotation, m.
pub fn max_point_motion(dq: &Joints, reach_m: f64) -> f64 {
    dq[0].abs() + dq[1].abs() + reach_m * (dq[2].abs() + dq[3].abs())
}

/// The samples of the straight line from `q0` to `q1` (both ends included), spaced so that no
/// point within `reach_m` of the head origin moves more than `max_step_m` between two samples.
pub fn straight_line(q0: &Joints, q1: &Joints, reach_m: f64, max_step_m: f64) -> Vec<Joints> {
    let dq = [q1[0] - q0[0], q1[1] - q0[1], q1[2] - q0[2], q1[3] - q0[3]];
    let steps = (max_point_motion(&dq, reach_m) / max_step_m).ceil().max(1.0) as usize;
    (0..=steps)
        .map(|s| {
            let f = s as f64 / steps as f64;
            [q0[0] + f * dq[0], q0[1] + f * dq[1], q0[2] + f * dq[2], q0[3] + f * dq[3]]
        })
        .collect()
}

/// Paper eq. 12 for one path: `Σ_s ‖w ⊙ (c(s+1) − c(s))‖²`.
pub fn path_cost(path: &[Joints], w: &Joints) -> f64 {
    path.windows(2).map(|p| (0..4).map(|j| (w[j] * (p[1][j] - p[0][j])).powi(2)).sum::<f64>()).sum()
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn samples_keep_every_step_below_the_limit_and_hit_both_ends() {
        let (a, b) = ([0.1, 0.0, 0.0, -1.0], [0.4, 0.1, 1.2, 2.0]);
        let path = straight_line(&a, &b, 0.15, 1e-3);
        assert_eq!(path.first(), Some(&a));
        assert_eq!(*path.last().unwrap(), b);
        for step in path.windows(2) {
            let dq = [0, 1, 2, 3].map(|j| step[1][j] - step[0][j]);
            assert!(max_point_motion(&dq, 0.15) <= 1e-3 + 1e-12);
        }
    }
}
