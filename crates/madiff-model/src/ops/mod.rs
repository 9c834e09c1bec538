//! Fused CPU kernels with their own backward, wrapped as candle custom ops.
//!
//! candle's fast norms have no backward and a Mamba step built from small tensor ops is slow, so
//! the hot path of the denoiser is written here: the selective scan (no B×L×D×N tensor is ever
//! materialised), the causal depthwise convolution with SiLU, the SiLU gate, RMSNorm,
//! LayerNorm, the linear layer as a single graph node (reading a kept weight transpose at inference, [`Transposed`]), RMSNorm → linear with a fixed input half (inference), bf16 products on AMX tiles and the scan in fused arithmetic, gated as it writes (inference, opt-in), and the 3×3 im2col and ReLU of a small CNN. [`reference`](mod@reference) keeps plain tensor-op versions as the test oracle.

mod amx;
mod block;
mod conv;
#[cfg(feature = "cuda")]
mod cuda;
#[cfg(feature = "cuda")]
pub(crate) use cuda::adamw as cuda_adamw;
// The CUDA kernels' arithmetic against the CPU ops, emulated on the host (needs g++ only, so it
// is built with or without the `cuda` feature).
#[cfg(test)]
#[path = "cuda/emulated_tests.rs"]
mod cuda_emulated_tests;
mod gate;
mod im2col;
mod kernel;
mod linear;
mod norm;
mod norm_proj;
mod prefix_runs;
pub mod reference;
mod relu;
mod scan;

pub use amx::{bf16_available, linear_bf16, PackedBf16};
pub use block::{concat_block, BlockWeights};
pub use conv::{causal_conv1d_silu, causal_conv1d_silu_after, causal_conv1d_silu_prefix_rows};
pub use gate::silu_gate;
pub use im2col::im2col3;
pub(crate) use kernel::with_data;
pub use linear::{linear, linear_with, Transposed};
pub use norm::{layer_norm, rms_norm};
pub use norm_proj::{fixed_half_proj, norm_proj_with_fixed, FixedHalf, Proj};
pub use prefix_runs::PrefixRuns;
pub use relu::relu;
pub use scan::{selective_scan, selective_scan_carry, selective_scan_prefix_gated, ScanArith};
