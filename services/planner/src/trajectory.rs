//! Time scaling of a polyline of via poses: one synchronised LSPB per straight leg (rest at
//! every via pose, so the motion never leaves the checked legs), sampled at a fixed period.

use sandcell_cell::{JOINTS, Joints};

use crate::lspb::{LimitError, Profile, synchronised};

/// One time-stamped sample of a joint trajectory.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct TimedPose {
    /// Time from the start of the segment, s.
    pub t_s: f64,
    /// Positions [m, m, rad, rad].
    pub q: Joints,
    /// Velocities.
    pub qd: Joints,
    /// Accelerations.
    pub qdd: Joints,
}

/// The samples, every `period_s`, of the motion through `vias` within the velocity and
/// acceleration limits; the last sample is the last via pose at rest.
pub fn time_scale(
    vias: &[Joints],
    velocity: &Joints,
    acceleration: &Joints,
    period_s: f64,
) -> Result<Vec<TimedPose>, LimitError> {
    let mut legs: Vec<(f64, Vec<Profile>)> = Vec::with_capacity(vias.len());
    let mut start = 0.0;
    for leg in vias.windows(2) {
        let profiles = synchronised(&leg[0], &leg[1], velocity, acceleration)?;
        let duration = profiles[0].duration_s;
        legs.push((start, profiles));
        start += duration;
    }
    let total = start;
    let sample = |t: f64| -> TimedPose {
        let leg = legs.iter().rposition(|(t0, _)| *t0 <= t).unwrap_or(0);
        let mut out = TimedPose { t_s: t, q: vias[0], qd: [0.0; JOINTS], qdd: [0.0; JOINTS] };
        if let Some((t0, profiles)) = legs.get(leg) {
            for (j, profile) in profiles.iter().enumerate() {
                (out.q[j], out.qd[j], out.qdd[j]) = profile.sample(t - t0);
            }
        }
        out
    };
    let steps = (total / period_s).floor() as usize;
    let mut out: Vec<TimedPose> = (0..=steps).map(|k| sample(k as f64 * period_s)).collect();
    let last = vias.last().copied().unwrap_or([0.0; JOINTS]);
    let end = TimedPose { t_s: total, q: last, qd: [0.0; JOINTS], qdd: [0.0; JOINTS] };
    if out.last().is_some_and(|s| s.t_s < total) {
        out.push(end);
    } else if let Some(s) = out.last_mut() {
        *s = end;
    }
    Ok(out)
}

#[cfg(test)]
mod tests {
    use super::*;

    const V: Joints = [0.25, 0.25, 1.5, 3.0];
    const A: Joints = [1.0, 1.0, 6.0, 12.0];

    #[test]
    fn a_polyline_rests_at_every_via_and_ends_exactly_at_the_goal() {
        let vias = [[0.5, 0.0, 0.0, 0.0], [0.3, 0.0, 0.0, 0.0], [0.3, 0.1, 1.0, 2.0]];
        let samples = time_scale(&vias, &V, &A, 1e-3).unwrap();
        let last = samples.last().unwrap();
        assert_eq!(last.q, vias[2]);
        assert_eq!(last.qd, [0.0; 4]);
        assert_eq!(samples[0].q, vias[0]);
        // The first leg (0.2 m in x at 0.25 m/s, 1 m/s²) lasts 0.8 + 0.25 s and ends at rest
        // at the middle via pose.
        let at = samples.iter().find(|s| (s.t_s - 1.05).abs() < 5e-4).unwrap();
        assert!((at.q[0] - 0.3).abs() < 1e-6 && at.qd[0].abs() < 1e-3, "{at:?}");
        for pair in samples.windows(2) {
            assert!(pair[1].t_s > pair[0].t_s && pair[1].t_s - pair[0].t_s <= 1e-3 + 1e-12);
            for j in 0..4 {
                assert!(pair[1].qd[j].abs() <= V[j] + 1e-9 && pair[1].qdd[j].abs() <= A[j] + 1e-9);
            }
        }
    }
}
