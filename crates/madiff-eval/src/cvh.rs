//! The constant-velocity-hand (CVH) baseline.
//!
//! Definition used here (no reference code exists): in the evaluation's
//! coordinates, i.e. the clip's normalised canvas coordinates, at the clip's frame rate, with
//! `p_last` and `p_{last−1}` the last two *valid* observed waypoints,
//! `v = p_last − p_{last−1}` and `p̂_{last+k} = p_last + k·v` for `k = 1…T_f`, where `k` counts
//! clip frames after the last observed frame. With fewer than two valid observed waypoints the
//! last valid one is repeated (zero velocity); with none, the last observed slot is repeated.
//! EK clips are already in the last observed frame's canvas, so the past track needs no further
//! mapping.

use crate::error::EvalError;
use crate::evaluate::{check_valid_flags, Prediction};
use madiff_data::Clip;

/// CVH's predicted future waypoints for `clip` (one per future slot, normalised canvas
/// coordinates). Errors on a clip without observed points, without future, or with
/// inconsistent lengths.
pub fn cvh(clip: &Clip) -> Result<Vec<[f32; 2]>, EvalError> {
    let bad = |reason: String| EvalError::BadClip { clip: clip.id.clone(), reason };
    check_valid_flags(clip)?;
    if clip.n_obs == 0 || clip.n_obs > clip.points.len() {
        return Err(bad(format!(
            "`n_obs` = {} with {} points: CVH needs at least one observed point",
            clip.n_obs,
            clip.points.len()
        )));
    }
    let past = clip.past();
    let valid: Vec<[f32; 2]> =
        past.iter().zip(&clip.point_valid[..clip.n_obs]).filter(|(_, &v)| v).map(|(p, _)| *p).collect();
    let (last, velocity) = match valid.as_slice() {
        [.., a, b] => (*b, [b[0] - a[0], b[1] - a[1]]),
        [b] => (*b, [0.0, 0.0]),
        [] => (past[past.len() - 1], [0.0, 0.0]),
    };
    if !(last[0].is_finite() && last[1].is_finite() && velocity.iter().all(|v| v.is_finite())) {
        return Err(bad("observed points are not finite".into()));
    }
    let n_future = clip.points.len() - clip.n_obs;
    Ok((1..=n_future)
        .map(|k| {
            let k = k as f32;
            [last[0] + k * velocity[0], last[1] + k * velocity[1]]
        })
        .collect())
}

/// CVH predictions (K = 1) for every clip, in order, ready for [`crate::evaluate()`].
pub fn cvh_predictions(clips: &[Clip]) -> Result<Vec<Prediction>, EvalError> {
    clips.iter().map(|c| cvh(c).map(Prediction::single)).collect()
}

#[cfg(test)]
pub(crate) mod tests {
    use super::*;
    use madiff_data::Canvas;

    pub(crate) fn clip(points: Vec<[f32; 2]>, valid: Vec<bool>, n_obs: usize) -> Clip {
        let n = points.len();
        Clip {
            id: "c".into(),
            hand: None,
            frame_size: (456, 256),
            points,
            point_valid: valid,
            n_obs,
            frame_ids: (0..n as u32).collect(),
            canvas: Canvas::Last,
            homographies: None,
            features: None,
            frames: None,
            affordance: vec![],
            verb: None,
        }
    }

    #[test]
    fn extrapolates_the_last_velocity() {
        let c = clip(vec![[0.1, 0.1], [0.2, 0.15], [0.0, 0.0], [0.0, 0.0]], vec![true; 4], 2);
        let f = cvh(&c).unwrap();
        assert!((f[0][0] - 0.3).abs() < 1e-6 && (f[0][1] - 0.2).abs() < 1e-6);
        assert!((f[1][0] - 0.4).abs() < 1e-6 && (f[1][1] - 0.25).abs() < 1e-6);
    }

    #[test]
    fn skips_invalid_past_points() {
        let c = clip(vec![[0.1, 0.1], [0.2, 0.1], [0.9, 0.9], [0.0, 0.0]], vec![true, true, false, true], 3);
        assert_eq!(cvh(&c).unwrap().len(), 1);
        assert!((cvh(&c).unwrap()[0][0] - 0.3).abs() < 1e-6);
    }

    #[test]
    fn repeats_a_single_valid_point() {
        let c = clip(vec![[0.4, 0.6], [0.0, 0.0], [0.0, 0.0]], vec![true; 3], 1);
        assert_eq!(cvh(&c).unwrap(), vec![[0.4, 0.6], [0.4, 0.6]]);
    }

    #[test]
    fn no_past_is_an_error() {
        let c = clip(vec![[0.4, 0.6]], vec![true], 0);
        assert!(matches!(cvh(&c), Err(EvalError::BadClip { .. })));
    }
}
