//! The serialisable results of an evaluation: metric sets, per-verb tables, per-clip rows.

use crate::aggregate::SampleReduction;
use crate::evaluate::{Compat, Protocol};
use serde::{Deserialize, Serialize};
use std::collections::BTreeMap;

/// One row of metrics; `None` where a metric does not apply (WDE under the USST protocol,
/// hotspot metrics without affordance labels) or no clip produced a finite value.
/// Serialised with the names of the benchmark tables (`ADE`, `FDE`, `WDE`, `SIM`, `AUC_J`, `NSS`).
#[derive(Debug, Clone, Copy, Default, PartialEq, Serialize, Deserialize)]
pub struct MetricSet {
    /// Average displacement error.
    #[serde(rename = "ADE")]
    pub ade: Option<f64>,
    /// Final displacement error.
    #[serde(rename = "FDE")]
    pub fde: Option<f64>,
    /// Weighted displacement error (EK family only).
    #[serde(rename = "WDE")]
    pub wde: Option<f64>,
    /// Hotspot similarity.
    #[serde(rename = "SIM")]
    pub sim: Option<f64>,
    /// Hotspot AUC-Judd.
    #[serde(rename = "AUC_J")]
    pub auc_j: Option<f64>,
    /// Hotspot normalised scanpath saliency.
    #[serde(rename = "NSS")]
    pub nss: Option<f64>,
}

/// The metrics of one clip (displacement already reduced over its samples).
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct ClipMetrics {
    /// The clip's id.
    pub id: String,
    /// The clip's verb, when known.
    pub verb: Option<String>,
    /// Metrics of this clip; hotspot fields may be NaN-free `None`.
    pub metrics: MetricSet,
    /// Population std over samples of ADE, FDE, WDE (hotspot fields `None`).
    pub sample_std: MetricSet,
}

/// Result of evaluating a set of predictions on a set of clips.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct EvalReport {
    /// Which family's formulas were applied.
    pub protocol: Protocol,
    /// How samples were reduced per clip.
    pub reduction: SampleReduction,
    /// Diff-IP2D batch-mean aggregation batch size, when used.
    pub batch_mean: Option<usize>,
    /// The compatibility flags in force.
    pub compat: Compat,
    /// Number of clips evaluated (each counts as one valid hand).
    pub n_clips: usize,
    /// Largest number of samples in a prediction.
    pub n_samples: usize,
    /// Number of clips with affordance labels (hotspot metrics).
    pub n_hotspot_clips: usize,
    /// The dataset-level metrics.
    pub overall: MetricSet,
    /// Valid-hand mean of the per-clip std over samples (OCT's "± std"), displacement only.
    pub sample_std: MetricSet,
    /// The same metrics over the clips of each verb (clips without a verb are only in `overall`).
    pub per_verb: BTreeMap<String, MetricSet>,
    /// Per-clip rows, when requested in the options.
    #[serde(default, skip_serializing_if = "Vec::is_empty")]
    pub per_clip: Vec<ClipMetrics>,
}
