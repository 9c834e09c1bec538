//! The FLOP model of the denoiser: what one call computes, counted per Mamba block and frame.

use crate::ModelConfig;

/// FLOPs per frame of one Mamba block whose in_proj reads `in_width` input channels and whose
/// out_proj computes `out_rows` output channels (the official block: d_model and d_model).
pub fn block_flops_per_frame(cfg: &ModelConfig, in_width: usize, out_rows: usize) -> f64 {
    let (di, r, n, k) = (cfg.d_inner(), cfg.dt_rank(), cfg.d_state, cfg.d_conv);
    let branches = if cfg.scan == crate::ScanDirection::Bidirectional { 2 } else { 1 };
    let per_branch = 2.0 * (di * (r + 2 * n)) as f64
        + 2.0 * (r * di) as f64
        + 2.0 * (di * k) as f64
        + 6.0 * (di * n) as f64;
    2.0 * (in_width * 2 * di) as f64 + 2.0 * (di * out_rows) as f64 + branches as f64 * per_branch
}

/// FLOPs of one denoiser call on one clip of `len` frames. `executed`: what this implementation
/// computes (with concatenated motion only the latent half of out_proj, since the motion half
/// is discarded); otherwise the official computation's count (≈ 3.2 GFLOP, official preset).
pub fn denoiser_flops(cfg: &ModelConfig, len: usize, executed: bool) -> f64 {
    let concat = cfg.motion_fusion == crate::MotionFusion::Concat;
    let out_rows = if executed && concat { cfg.hidden } else { cfg.d_model() };
    let h = cfg.hidden as f64;
    cfg.n_layers as f64 * len as f64 * block_flops_per_frame(cfg, cfg.d_model(), out_rows)
        + 2.0 * (h * 2.0 * h * 2.0)
}

/// FLOPs of the blocks of a denoiser call inside sampling on `rows` frames (the shared
/// prefix counted once): the latent half of in_proj and out_proj only.
pub fn shared_call_flops(cfg: &ModelConfig, rows: usize) -> f64 {
    cfg.n_layers as f64 * rows as f64 * block_flops_per_frame(cfg, cfg.hidden, cfg.hidden)
}

/// FLOPs of the motion half of in_proj for `frames` frames, computed once per sampling run.
pub fn motion_half_flops(cfg: &ModelConfig, frames: usize) -> f64 {
    cfg.n_layers as f64 * frames as f64 * 2.0 * (cfg.hidden * 2 * cfg.d_inner()) as f64
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn the_official_call_counts_about_3_2_gflop_and_the_executed_one_less() {
        let cfg = ModelConfig::official();
        let official = denoiser_flops(&cfg, 40, false);
        let executed = denoiser_flops(&cfg, 40, true);
        assert!((3.0e9..3.4e9).contains(&official), "{official}");
        assert!(executed < official, "{executed} against {official}");
        // The call inside sampling reads and writes only the latent half.
        assert!(shared_call_flops(&cfg, 40) < executed);
        assert!(motion_half_flops(&cfg, 40) > 0.0);
    }
}
