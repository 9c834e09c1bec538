//! The demo's outputs: `report.json` (every score, the same bytes for the same seed on the same
//! machine), `timings.json` (wall-clock seconds and throughputs, which vary from run to run) and
//! `report.md` (both, as tables, with the figures).

use madiff_eval::MetricSet;
use serde::{Deserialize, Serialize};
use std::collections::BTreeMap;

/// One method's row of the report.
#[derive(Debug, Clone, Serialize, Deserialize)]
pub struct MethodResult {
    /// Seen-scene test metrics (`ADE`, `FDE`, `WDE`, `SIM`, `AUC_J`, `NSS`).
    #[serde(flatten)]
    pub seen: MetricSet,
    /// Unseen-scene test metrics.
    pub unseen: MetricSet,
    /// Seen-scene test metrics per verb.
    pub per_verb: BTreeMap<String, MetricSet>,
    /// Parameters, when learned.
    pub params: Option<usize>,
}

/// `report.json`: what the run measured, and nothing that depends on the machine's load.
#[derive(Debug, Clone, Serialize, Deserialize)]
pub struct DemoReport {
    /// Every method's metrics (MADiff as `madiff`, CVH as `cvh`).
    pub methods: BTreeMap<String, MethodResult>,
    /// Clip counts.
    pub clips: BTreeMap<String, usize>,
    /// Homography estimation on both worlds: median and 90th-percentile corner error (px)
    /// against the truth, pairs and failed pairs.
    pub homography: serde_json::Value,
    /// The goal detector's validation error and that of always answering the mean goal
    /// (frame units), when the methods use one.
    pub goal_detector: Option<serde_json::Value>,
    /// Seed.
    pub seed: u64,
}

/// `timings.json`: wall-clock seconds per stage and training throughput per method.
#[derive(Debug, Clone, Default, Serialize, Deserialize)]
pub struct Timings {
    /// Seconds per stage (`synthesise`, `homographies`, `goal_detector`, `train_and_evaluate`,
    /// `total`).
    pub seconds: BTreeMap<String, f64>,
    /// Training clips per second, per method (each on one core while others train beside it).
    pub train_clips_per_second: BTreeMap<String, f64>,
    /// Worker threads the methods trained on.
    pub workers: usize,
}

fn fmt(v: Option<f64>) -> String {
    v.map_or("–".into(), |x| format!("{x:.4}"))
}

/// The report as markdown: the metric tables, the figures, the timings.
pub fn markdown(r: &DemoReport, t: &Timings, images: &[String]) -> String {
    let mut s = String::from("# madiff demo\n\nSynthetic egocentric reaching clips (`madiff synth`), homographies estimated with madiff's SIFT + RANSAC, every method trained on the same clips and evaluated on held-out clips of another seed (USST/MADiff protocol: per-clip ADE/FDE in normalised [0,1] coordinates, mean over the samples; hotspots: SIM/AUC-J/NSS on 32×32 maps, interaction point = the predicted waypoint closest to the contact points' centre).\n\n");
    let mut order: Vec<(&String, &MethodResult)> = r.methods.iter().collect();
    order.sort_by(|a, b| a.1.seen.ade.unwrap_or(f64::MAX).total_cmp(&b.1.seen.ade.unwrap_or(f64::MAX)));
    for (title, pick) in [("Seen scenes (test)", 0), ("Unseen scenes (test_unseen)", 1)] {
        s.push_str(&format!("## {title}\n\n| method | ADE | FDE | SIM | AUC-J | NSS | train clips/s |\n|---|---|---|---|---|---|---|\n"));
        for (name, m) in &order {
            let ms = if pick == 0 { &m.seen } else { &m.unseen };
            s.push_str(&format!(
                "| {name} | {} | {} | {} | {} | {} | {} |\n",
                fmt(ms.ade),
                fmt(ms.fde),
                fmt(ms.sim),
                fmt(ms.auc_j),
                fmt(ms.nss),
                t.train_clips_per_second.get(*name).map_or("–".into(), |v| format!("{v:.0}"))
            ));
        }
        s.push('\n');
    }
    s.push_str("## Per verb (seen scenes, ADE / FDE)\n\n| method |");
    let verbs: Vec<&String> =
        r.methods.get("madiff").map(|m| m.per_verb.keys().collect()).unwrap_or_default();
    for v in &verbs {
        s.push_str(&format!(" {v} |"));
    }
    s.push_str(&format!("\n|---|{}\n", "---|".repeat(verbs.len())));
    for (name, m) in &order {
        s.push_str(&format!("| {name} |"));
        for v in &verbs {
            let ms = m.per_verb.get(*v).copied().unwrap_or_default();
            s.push_str(&format!(" {} / {} |", fmt(ms.ade), fmt(ms.fde)));
        }
        s.push('\n');
    }
    s.push('\n');
    s.push_str(&format!("Clips: {:?}\n\nHomographies: {}\n\n", r.clips, r.homography));
    if let Some(g) = &r.goal_detector {
        s.push_str(&format!("Goal detector: {g}\n\n"));
    }
    s.push_str(&format!("Seconds: {:?}\n\n## Loss curves\n\n![loss curves](loss_curves.png)\n\n## Predictions (MADiff; red past, white samples and their mean, blue truth)\n\n", t.seconds));
    for img in images {
        s.push_str(&format!("![{img}]({img})\n"));
    }
    s
}
