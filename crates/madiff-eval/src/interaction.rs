//! Turning predicted trajectories into predicted contact ("interaction") points for the hotspot
//! metrics.

/// The centre of the ground-truth affordance: the mean of its contact points (`None` if empty).
pub fn affordance_centre(contacts: &[[f64; 2]]) -> Option<[f64; 2]> {
    if contacts.is_empty() {
        return None;
    }
    let n = contacts.len() as f64;
    let sx: f64 = contacts.iter().map(|p| p[0]).sum();
    let sy: f64 = contacts.iter().map(|p| p[1]).sum();
    Some([sx / n, sy / n])
}

/// MADiff's interaction point of one predicted trajectory: its waypoint closest (Euclidean) to
/// the affordance centre `O^f` (paper, "new metric" paragraph, Eq. for `H_n^ip`). The first of
/// equally close waypoints wins. `None` for an empty trajectory.
pub fn interaction_point(trajectory: &[[f64; 2]], centre: [f64; 2]) -> Option<[f64; 2]> {
    let d2 = |p: &[f64; 2]| (p[0] - centre[0]).powi(2) + (p[1] - centre[1]).powi(2);
    trajectory
        .iter()
        .fold(None::<(&[f64; 2], f64)>, |best, p| {
            let d = d2(p);
            match best {
                Some((_, bd)) if bd <= d => best,
                _ => Some((p, d)),
            }
        })
        .map(|(p, _)| *p)
}

/// The squared distance OCT assigns to a hand without a valid trajectory.
pub const OCT_INVALID_HAND_DISTANCE: f64 = 9.0;

/// OCT's hand choice for one sample: among the hands, the one whose predicted
/// future trajectory passes closest (minimum squared distance over its waypoints) to the
/// predicted contact point; a hand whose flag is `false` scores
/// [`OCT_INVALID_HAND_DISTANCE`]. Returns the index into `hands` (first on ties), `None` if
/// `hands` is empty.
pub fn oct_choose_hand(contact: [f64; 2], hands: &[(&[[f64; 2]], bool)]) -> Option<usize> {
    let score = |(traj, valid): &(&[[f64; 2]], bool)| {
        if !*valid {
            return OCT_INVALID_HAND_DISTANCE;
        }
        traj.iter()
            .map(|p| (p[0] - contact[0]).powi(2) + (p[1] - contact[1]).powi(2))
            .fold(f64::INFINITY, f64::min)
    };
    let mut best: Option<(usize, f64)> = None;
    for (i, h) in hands.iter().enumerate() {
        let s = score(h);
        if best.is_none_or(|(_, b)| s < b) {
            best = Some((i, s));
        }
    }
    best.map(|(i, _)| i)
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn closest_waypoint_is_chosen() {
        let traj = [[0.1, 0.1], [0.5, 0.45], [0.9, 0.9]];
        assert_eq!(interaction_point(&traj, [0.5, 0.5]), Some([0.5, 0.45]));
        assert_eq!(interaction_point(&[], [0.5, 0.5]), None);
    }

    #[test]
    fn centre_is_the_mean() {
        assert_eq!(affordance_centre(&[[0.0, 0.2], [1.0, 0.4]]), Some([0.5, 0.30000000000000004]));
    }

    #[test]
    fn oct_prefers_the_valid_closer_hand() {
        let right: &[[f64; 2]] = &[[0.1, 0.1]];
        let left: &[[f64; 2]] = &[[0.8, 0.8]];
        assert_eq!(oct_choose_hand([0.75, 0.8], &[(right, true), (left, true)]), Some(1));
        assert_eq!(oct_choose_hand([0.75, 0.8], &[(right, true), (left, false)]), Some(0));
    }
}
