//! Per-trajectory displacement errors of the two evaluation families.
//!
//! All coordinates are normalised `[0, 1]` canvas coordinates; errors are Euclidean distances in
//! those units (x and y scaled by different pixel counts, as the peers do).

/// Euclidean distance between two normalised points.
pub fn point_error(pred: [f64; 2], gt: [f64; 2]) -> f64 {
    let dx = pred[0] - gt[0];
    let dy = pred[1] - gt[1];
    (dx * dx + dy * dy).sqrt()
}

/// EK-family point validity, decided on the ground truth (OCT's `traj_eval.py`): `0 ≤ x < 1` and
/// `0 ≤ y < 1`.
pub fn ek_point_valid(gt: [f64; 2]) -> bool {
    (0.0..1.0).contains(&gt[0]) && (0.0..1.0).contains(&gt[1])
}

/// The EK-family errors of one hand trajectory (one sample).
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct EkErrors {
    /// `(1/T_f)·Σ_t m_t·e_t`: invalid points contribute 0 but still count in the average.
    pub ade: f64,
    /// `m_T·e_T`: the last future point's error, 0 when that point is invalid.
    pub fde: f64,
    /// Diff-IP2D's weighted displacement error `Σ_t (t/T_f)·m_t·e_t`, summed, not averaged
    /// (weights 0.25, 0.5, 0.75, 1.0 for `T_f = 4`).
    pub wde: f64,
}

/// EK-family ADE, FDE and WDE of one predicted future trajectory against its ground truth
/// (`hoi-forecast/evaluation/traj_eval.py`, Diff-IP2D `compute_wde`).
///
/// `extra_valid[t]` is ANDed with the ground-truth rule (pass `None` for the peers' rule alone).
/// `pred` and `gt` must have the same, non-zero length (checked by the caller).
pub fn ek_errors(pred: &[[f64; 2]], gt: &[[f64; 2]], extra_valid: Option<&[bool]>) -> EkErrors {
    debug_assert_eq!(pred.len(), gt.len());
    let n = gt.len();
    let mut sum = 0.0;
    let mut wde = 0.0;
    let mut last = 0.0;
    for t in 0..n {
        let valid = ek_point_valid(gt[t]) && extra_valid.is_none_or(|v| v[t]);
        let e = if valid { point_error(pred[t], gt[t]) } else { 0.0 };
        sum += e;
        wde += (t + 1) as f64 / n as f64 * e;
        last = e;
    }
    EkErrors { ade: sum / n as f64, fde: last, wde }
}

/// The USST / MADiff-code errors of one clip (one sample): ADE = mean over the clip's future
/// frames, FDE = error at the last frame (USST's `compute_displacement_errors` after its commit
/// beebdb9, and the MADiff evaluation). `pred` and `gt` must have the same, non-zero length.
pub fn usst_errors(pred: &[[f64; 2]], gt: &[[f64; 2]]) -> (f64, f64) {
    debug_assert_eq!(pred.len(), gt.len());
    let errors: Vec<f64> = pred.iter().zip(gt).map(|(p, g)| point_error(*p, *g)).collect();
    let ade = errors.iter().sum::<f64>() / errors.len() as f64;
    (ade, *errors.last().unwrap_or(&0.0))
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn ek_invalid_points_count_in_the_average_with_error_zero() {
        let gt = [[0.1, 0.1], [1.2, 0.5], [0.5, 0.5], [0.9, 0.9]];
        let pred = [[0.2, 0.1], [0.0, 0.0], [0.5, 0.5], [0.9, 0.6]];
        let e = ek_errors(&pred, &gt, None);
        assert!((e.ade - (0.1 + 0.0 + 0.0 + 0.3) / 4.0).abs() < 1e-12);
        assert!((e.fde - 0.3).abs() < 1e-12);
        assert!((e.wde - (0.25 * 0.1 + 1.0 * 0.3)).abs() < 1e-12);
    }

    #[test]
    fn ek_validity_is_half_open() {
        assert!(ek_point_valid([0.0, 0.0]));
        assert!(!ek_point_valid([1.0, 0.5]));
        assert!(!ek_point_valid([0.5, -1e-9]));
    }

    #[test]
    fn extra_validity_masks_points() {
        let gt = [[0.1, 0.1], [0.2, 0.2]];
        let pred = [[0.2, 0.1], [0.2, 0.4]];
        let e = ek_errors(&pred, &gt, Some(&[true, false]));
        assert_eq!(e.fde, 0.0);
        assert!((e.ade - 0.05).abs() < 1e-12);
    }

    #[test]
    fn usst_fde_is_the_last_frame() {
        let gt = [[0.0, 0.0], [0.0, 0.0], [0.0, 0.0]];
        let pred = [[0.3, 0.4], [0.0, 0.0], [0.0, 0.1]];
        let (ade, fde) = usst_errors(&pred, &gt);
        assert!((ade - 0.6 / 3.0).abs() < 1e-12);
        assert!((fde - 0.1).abs() < 1e-12);
    }
}
