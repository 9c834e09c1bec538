//! Trajectory and hotspot metrics exactly as the peers compute them, and the CVH baseline.
//!
//! What it is for: scoring predicted hand trajectories on the two benchmark families —
//! the EK family (EK55/EK100/EGTEA: ADE, FDE, Diff-IP2D's WDE, with
//! ground-truth point validity) and the USST/MADiff family (EgoPAT3D-DT/H2O-PT: per-clip ADE and
//! FDE in normalised coordinates) — and the interaction-hotspot metrics SIM, AUC-Judd and NSS on
//! OCT's 32×32 heatmaps, with the paper's interaction point of each sample. K stochastic samples
//! are reduced by their mean (the peers' convention) or best-of-K; the peers' known bugs are
//! reproducible behind [`Compat`] flags that are off by default. `docs/metrics.md` defines every
//! metric.
//!
//! What it is not: no model, no I/O beyond serde of the report, no plotting (`madiff-viz`).
//!
//! Entry points: [`evaluate()`] (dataset level, [`EvalReport`]), [`cvh()`] (the baseline), and the
//! low-level metric functions in [`displacement`], [`heatmap`], [`saliency`], [`interaction`];
//! [`spread`] summarises scores over seeds (mean ± std, ranks with ties).

#![warn(missing_docs)]

pub mod aggregate;
pub mod cvh;
pub mod displacement;
pub mod error;
pub mod evaluate;
pub mod heatmap;
pub mod interaction;
pub mod report;
pub mod saliency;
pub mod spread;

pub use aggregate::{SampleReduction, SampleStats};
pub use cvh::{cvh, cvh_predictions};
pub use error::EvalError;
pub use evaluate::{evaluate, evaluate_splits, Compat, EvalOptions, Prediction, Protocol};
pub use heatmap::{compute_heatmap, Heatmap};
pub use report::{ClipMetrics, EvalReport, MetricSet};
pub use saliency::{hotspot_scores, HotspotScores, Jitter};
pub use spread::{rank_with_ties, MetricSpread, Spread};
