//! The demo's outputs: `report.json` (every score, the same bytes for the same seed on the same
//! machine), `timings.json` (wall-clock seconds and throughputs, which vary from run to run) and
//! `report.md` (both, as tables, with the figures).

use madiff_eval::{rank_with_ties, MetricSet, MetricSpread, Spread};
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

/// One method's scores over the seeds: every metric's mean ± std.
#[derive(Debug, Clone, Default, Serialize, Deserialize)]
pub struct MethodSpread {
    /// Seen-scene test metrics over the seeds.
    pub seen: MetricSpread,
    /// Unseen-scene test metrics over the seeds.
    pub unseen: MetricSpread,
}

/// `report.json`: what the run measured, and nothing that depends on the machine's load.
#[derive(Debug, Clone, Serialize, Deserialize)]
pub struct DemoReport {
    /// Every method's metrics, the mean over the seeds (MADiff as `madiff`, CVH as `cvh`).
    pub methods: BTreeMap<String, MethodResult>,
    /// Every method's mean ± std over the seeds.
    pub spread: BTreeMap<String, MethodSpread>,
    /// Every seed's own scores: seed → method → metrics.
    pub per_seed: BTreeMap<u64, BTreeMap<String, MethodResult>>,
    /// The training seeds.
    pub seeds: Vec<u64>,
    /// The synthetic world (`egocentric`, `classic`).
    pub world: String,
    /// Clip counts.
    pub clips: BTreeMap<String, usize>,
    /// Homography estimation on both worlds: median and 90th-percentile corner error (px)
    /// against the truth, pairs and failed pairs.
    pub homography: serde_json::Value,
    /// The goal detector's validation error and that of always answering the mean goal
    /// (frame units), when the methods use one.
    pub goal_detector: Option<serde_json::Value>,
    /// Seed of the training world and of the first training run.
    pub seed: u64,
}

/// The mean over seeds of each method's results (every metric, per verb too), and the spread.
pub fn over_seeds(
    per_seed: &BTreeMap<u64, BTreeMap<String, MethodResult>>,
) -> (BTreeMap<String, MethodResult>, BTreeMap<String, MethodSpread>) {
    let mut names: Vec<&String> = per_seed.values().flat_map(|m| m.keys()).collect();
    names.sort();
    names.dedup();
    let mut means = BTreeMap::new();
    let mut spreads = BTreeMap::new();
    for name in names {
        let runs: Vec<&MethodResult> = per_seed.values().filter_map(|m| m.get(name)).collect();
        let seen = MetricSpread::of(&runs.iter().map(|r| r.seen).collect::<Vec<_>>());
        let unseen = MetricSpread::of(&runs.iter().map(|r| r.unseen).collect::<Vec<_>>());
        let mut verbs: Vec<&String> = runs.iter().flat_map(|r| r.per_verb.keys()).collect();
        verbs.sort();
        verbs.dedup();
        let per_verb = verbs
            .into_iter()
            .map(|v| {
                let sets: Vec<MetricSet> = runs.iter().filter_map(|r| r.per_verb.get(v).copied()).collect();
                (v.clone(), MetricSpread::of(&sets).means())
            })
            .collect();
        means.insert(
            name.clone(),
            MethodResult {
                seen: seen.means(),
                unseen: unseen.means(),
                per_verb,
                params: runs.first().and_then(|r| r.params),
            },
        );
        spreads.insert(name.clone(), MethodSpread { seen, unseen });
    }
    (means, spreads)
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
    /// The CPU kind whose matrix kernels ran (`avx512`, `avx2`, or the architecture): kinds sum
    /// in different orders, so training ends at other weights.
    pub cpu: String,
}

fn fmt(v: Option<f64>) -> String {
    v.map_or("–".into(), |x| format!("{x:.4}"))
}

fn fmt_spread(v: Option<Spread>) -> String {
    v.map_or("–".into(), |s| s.display(4))
}

/// The report as markdown: the metric tables (mean ± std over the seeds, ranked by ADE with
/// ties), the figures, the timings.
pub fn markdown(r: &DemoReport, t: &Timings, images: &[String]) -> String {
    let mut s = format!("# madiff demo\n\nSynthetic {} reaching clips (`madiff synth`), homographies estimated with madiff's SIFT + RANSAC, every method trained on the same clips with {} seed(s) ({:?}) and evaluated on held-out clips of another world seed (USST/MADiff protocol: per-clip ADE/FDE in normalised [0,1] coordinates, mean over the samples; hotspots: SIM/AUC-J/NSS on 32×32 maps, interaction point = the predicted waypoint closest to the contact points' centre). Values are mean ± sample std over the seeds; methods whose mean ADE differ by less than the larger std share a rank.\n\n", r.world, r.seeds.len(), r.seeds);
    for (title, pick) in [("Seen scenes (test)", 0), ("Unseen scenes (test_unseen)", 1)] {
        let rows: Vec<(&String, &MetricSpread)> =
            r.spread.iter().map(|(n, m)| (n, if pick == 0 { &m.seen } else { &m.unseen })).collect();
        let ranks = rank_with_ties(&rows.iter().map(|(_, m)| m.ade).collect::<Vec<_>>(), true);
        s.push_str(&format!("## {title}\n\n| rank | method | ADE | FDE | SIM | AUC-J | NSS | train clips/s |\n|---|---|---|---|---|---|---|---|\n"));
        for (i, rank) in ranks {
            let (name, ms) = rows[i];
            s.push_str(&format!(
                "| {} | {name} | {} | {} | {} | {} | {} | {} |\n",
                rank.map_or("–".into(), |k| k.to_string()),
                fmt_spread(ms.ade),
                fmt_spread(ms.fde),
                fmt_spread(ms.sim),
                fmt_spread(ms.auc_j),
                fmt_spread(ms.nss),
                t.train_clips_per_second.get(name).map_or("–".into(), |v| format!("{v:.0}"))
            ));
        }
        s.push('\n');
    }
    s.push_str("## Every seed (seen scenes, ADE / FDE)\n\n| method |");
    for seed in r.per_seed.keys() {
        s.push_str(&format!(" seed {seed} |"));
    }
    s.push_str(&format!("\n|---|{}\n", "---|".repeat(r.per_seed.len())));
    for name in r.methods.keys() {
        s.push_str(&format!("| {name} |"));
        for m in r.per_seed.values() {
            let ms = m.get(name).map(|m| m.seen).unwrap_or_default();
            s.push_str(&format!(" {} / {} |", fmt(ms.ade), fmt(ms.fde)));
        }
        s.push('\n');
    }
    s.push('\n');
    let mut order: Vec<(&String, &MethodResult)> = r.methods.iter().collect();
    order.sort_by(|a, b| a.1.seen.ade.unwrap_or(f64::MAX).total_cmp(&b.1.seen.ade.unwrap_or(f64::MAX)));
    s.push_str("## Per verb (seen scenes, ADE / FDE, mean over the seeds)\n\n| method |");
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
    s.push_str(&format!("Seconds: {:?}\n\n## Mean ± std over the seeds\n\n![error bars](error_bars.png)\n\n## Loss curves (first seed)\n\n![loss curves](loss_curves.png)\n\n## Predictions (MADiff, first seed; red past, white samples and their mean, blue truth)\n\n", t.seconds));
    for img in images {
        s.push_str(&format!("![{img}]({img})\n"));
    }
    s
}

/// The CPU kind of this machine for [`Timings::cpu`].
pub fn cpu_kind() -> String {
    #[cfg(target_arch = "x86_64")]
    {
        if std::arch::is_x86_feature_detected!("avx512f") {
            return "avx512".into();
        }
        if std::arch::is_x86_feature_detected!("avx2") {
            return "avx2".into();
        }
    }
    std::env::consts::ARCH.to_string()
}

#[cfg(test)]
mod tests {
    use super::*;

    fn result(ade: f64) -> MethodResult {
        let m = MetricSet { ade: Some(ade), fde: Some(2.0 * ade), ..Default::default() };
        MethodResult {
            seen: m,
            unseen: m,
            per_verb: BTreeMap::from([("pick".to_string(), m)]),
            params: Some(7),
        }
    }

    #[test]
    fn over_seeds_gives_each_methods_mean_and_spread() {
        let per_seed = BTreeMap::from([
            (1, BTreeMap::from([("a".to_string(), result(0.1)), ("b".to_string(), result(0.2))])),
            (2, BTreeMap::from([("a".to_string(), result(0.3)), ("b".to_string(), result(0.2))])),
        ]);
        let (means, spread) = over_seeds(&per_seed);
        assert!((means["a"].seen.ade.unwrap() - 0.2).abs() < 1e-12);
        assert!((means["a"].per_verb["pick"].fde.unwrap() - 0.4).abs() < 1e-12);
        assert_eq!(means["a"].params, Some(7));
        let a = spread["a"].seen.ade.unwrap();
        assert_eq!(a.n, 2);
        assert!((a.std - (0.02f64).sqrt()).abs() < 1e-12);
        assert_eq!(spread["b"].seen.ade.unwrap().std, 0.0);
    }
}
