//! MADiff's loss terms, each per sample (shape (B,)), as the official code computes them
//! plus the paper's length loss, which the release lacks.

use candle_core::{Result, Tensor, D};

/// Weights of the per-sample total loss.
#[derive(Debug, Clone, Copy, PartialEq, serde::Serialize, serde::Deserialize)]
#[serde(deny_unknown_fields)]
pub struct LossWeights {
    /// Latent MSE (L_VLB's reconstruction part), official 1.
    pub latent: f64,
    /// Diffusion-LM prior term ᾱ_T·x̃0², official 1.
    pub prior: f64,
    /// Decoded-trajectory squared error L_dis, official 1.
    pub decoded: f64,
    /// "Vanilla" decoded clean-latent error L_reg, official 0.2.
    pub reg: f64,
    /// Angle loss 1 − cos of successive displacements, official 0.01 (EgoPAT3D only).
    pub angle: f64,
    /// Paper's length loss |‖ΔĤ‖ − ‖ΔH‖|; absent from the release. We use 0.01 in the `paper`
    /// preset, the same weight as the angle term, since the paper gives none in the main text.
    pub length: f64,
}

impl LossWeights {
    /// The release's EgoPAT3D-DT weights (no length loss).
    pub fn official() -> Self {
        Self { latent: 1.0, prior: 1.0, decoded: 1.0, reg: 0.2, angle: 0.01, length: 0.0 }
    }
    /// The paper's losses: the official ones plus the length loss.
    pub fn paper() -> Self {
        Self { length: 0.01, ..Self::official() }
    }
}

/// Σ_{l,c} valid\[l\]·(target − pred)² / (L·H): the latent MSE, normalised by the padded size.
pub fn latent_mse(target: &Tensor, pred: &Tensor, valid: &Tensor) -> Result<Tensor> {
    let (_, l, h) = pred.dims3()?;
    let sq = (target - pred)?.sqr()?.sum(D::Minus1)?; // (B, L)
    (sq * valid)?.sum(1)? / (l * h) as f64
}

/// mean over all slots of (sqrt(ᾱ_T)·x̃0)²: the prior term (negligible for the sqrt schedule).
pub fn prior_term(x_tilde: &Tensor, alpha_bar_last: f64) -> Result<Tensor> {
    let (_, l, h) = x_tilde.dims3()?;
    x_tilde.sqr()?.sum(D::Minus1)?.sum(1)? * (alpha_bar_last / (l * h) as f64)
}

/// Σ_l mask\[l\]·‖pred_l − gt_l‖²: a sum over frames and both coordinates, as the release.
pub fn trajectory_sq_error(pred: &Tensor, gt: &Tensor, mask: &Tensor) -> Result<Tensor> {
    ((pred - gt)?.sqr()?.sum(D::Minus1)? * mask)?.sum(1)
}

/// Successive displacements X_{l+1} − X_l for l < L−1, and a zero vector at l = L−1.
fn displacements(x: &Tensor) -> Result<Tensor> {
    let l = x.dim(1)?;
    let d = (x.narrow(1, 1, l - 1)? - x.narrow(1, 0, l - 1)?)?;
    d.pad_with_zeros(1, 0, 1)
}

/// Σ_l mask\[l\]·(1 − cos(ΔP̂_l, ΔG_l)) with PyTorch's eps 1e-8 per-norm clamp; the term at
/// l = L−1 is 0. As in the release, ΔG at the last valid frame of a padded clip uses the zero
/// padding (ΔG = −G_{n−1}).
pub fn angle_loss(pred: &Tensor, gt: &Tensor, mask: &Tensor) -> Result<Tensor> {
    let l = pred.dim(1)?;
    let (dp, dg) = (displacements(pred)?, displacements(gt)?);
    let np = dp.sqr()?.sum(D::Minus1)?.sqrt()?.maximum(1e-8)?;
    let ng = dg.sqr()?.sum(D::Minus1)?.sqrt()?.maximum(1e-8)?;
    let cos = ((dp * dg)?.sum(D::Minus1)? / (np * ng)?)?;
    let last = Tensor::from_vec(
        (0..l).map(|i| if i + 1 < l { 1f32 } else { 0.0 }).collect(),
        (1, l),
        pred.device(),
    )?;
    ((1.0 - cos)? * mask)?.broadcast_mul(&last)?.sum(1)
}

/// Σ_l mask\[l\]·|‖ΔP̂_l‖ − ‖ΔG_l‖| (the paper's length loss; l = L−1 contributes 0). The predicted
/// norm is sqrt(‖·‖² + 1e-12) so that its gradient stays finite at a zero step.
pub fn length_loss(pred: &Tensor, gt: &Tensor, mask: &Tensor) -> Result<Tensor> {
    let l = pred.dim(1)?;
    let np = (displacements(pred)?.sqr()?.sum(D::Minus1)? + 1e-12)?.sqrt()?;
    let ng = displacements(gt)?.sqr()?.sum(D::Minus1)?.sqrt()?;
    let last = Tensor::from_vec(
        (0..l).map(|i| if i + 1 < l { 1f32 } else { 0.0 }).collect(),
        (1, l),
        pred.device(),
    )?;
    ((np - ng)?.abs()? * mask)?.broadcast_mul(&last)?.sum(1)
}

#[cfg(test)]
mod tests {
    use super::*;
    use candle_core::Device;

    fn t(v: &[f32], shape: &[usize]) -> Tensor {
        Tensor::from_vec(v.to_vec(), shape, &Device::Cpu).unwrap()
    }

    #[test]
    fn angle_and_length_by_hand() {
        // One clip, L = 4: pred moves +x, +x, +y; gt moves +x, +y, +y.
        let pred = t(&[0., 0., 1., 0., 2., 0., 2., 1.], &[1, 4, 2]);
        let gt = t(&[0., 0., 1., 0., 1., 2., 1., 3.], &[1, 4, 2]);
        let mask = t(&[0., 1., 1., 1.], &[1, 4]);
        // l=1: cos(+x, +2y) = 0 → 1; l=2: cos(+y, +y) = 1 → 0; l=3: last → 0.
        let a = angle_loss(&pred, &gt, &mask).unwrap().to_vec1::<f32>().unwrap();
        assert!((a[0] - 1.0).abs() < 1e-6, "{a:?}");
        // l=1: |1 − 2| = 1; l=2: |1 − 1| = 0.
        let len = length_loss(&pred, &gt, &mask).unwrap().to_vec1::<f32>().unwrap();
        assert!((len[0] - 1.0).abs() < 1e-5, "{len:?}");
    }

    #[test]
    fn zero_step_counts_as_distance_one() {
        let pred = t(&[0., 0., 0., 0., 0., 0.], &[1, 3, 2]);
        let gt = t(&[0., 0., 1., 0., 2., 0.], &[1, 3, 2]);
        let mask = t(&[1., 1., 1.], &[1, 3]);
        let a = angle_loss(&pred, &gt, &mask).unwrap().to_vec1::<f32>().unwrap();
        assert!((a[0] - 2.0).abs() < 1e-6);
    }

    #[test]
    fn squared_error_and_mse_by_hand() {
        let pred = t(&[1., 2., 3., 4.], &[1, 2, 2]);
        let gt = t(&[0., 0., 3., 2.], &[1, 2, 2]);
        let mask = t(&[1., 0.], &[1, 2]);
        assert_eq!(trajectory_sq_error(&pred, &gt, &mask).unwrap().to_vec1::<f32>().unwrap(), vec![5.0]);
        assert_eq!(latent_mse(&gt, &pred, &mask).unwrap().to_vec1::<f32>().unwrap(), vec![5.0 / 4.0]);
        let p = prior_term(&pred, 0.5).unwrap().to_vec1::<f32>().unwrap();
        assert!((p[0] - 0.5 * 30.0 / 4.0).abs() < 1e-6);
    }
}
