//! Dataset-level evaluation: predictions of K samples per clip scored with one protocol's
//! formulas, reduced over samples, averaged over clips, overall and per verb.

use crate::aggregate::{finite_mean, SampleReduction, SampleStats};
use crate::displacement::{ek_errors, point_error};
use crate::error::EvalError;
use crate::heatmap::{compute_heatmap, PRED_SIGMA};
use crate::interaction::{affordance_centre, interaction_point};
use crate::report::{ClipMetrics, EvalReport, MetricSet};
use crate::saliency::{hotspot_scores, jitter_rng, HotspotScores, Jitter};
use madiff_data::{Canvas, Clip};
use serde::{Deserialize, Serialize};
use std::collections::BTreeMap;

/// A model's prediction for one clip: K sampled future trajectories, each with one waypoint per
/// future slot of the clip, in the clip's normalised canvas coordinates.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct Prediction {
    /// `K × n_future` waypoints.
    pub samples: Vec<Vec<[f32; 2]>>,
}

impl Prediction {
    /// A deterministic prediction (K = 1), e.g. a baseline's.
    pub fn single(trajectory: Vec<[f32; 2]>) -> Prediction {
        Prediction { samples: vec![trajectory] }
    }

    /// The waypoint-wise mean over samples (empty when there are no samples).
    pub fn mean(&self) -> Vec<[f32; 2]> {
        let Some(first) = self.samples.first() else {
            return vec![];
        };
        let k = self.samples.len() as f32;
        (0..first.len())
            .map(|t| {
                let sx: f32 = self.samples.iter().map(|s| s[t][0]).sum();
                let sy: f32 = self.samples.iter().map(|s| s[t][1]).sum();
                [sx / k, sy / k]
            })
            .collect()
    }
}

/// Which family's displacement formulas apply.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Serialize, Deserialize)]
#[serde(rename_all = "lowercase")]
pub enum Protocol {
    /// EK55 / EK100 / EGTEA: GT-based point validity, ADE over all future slots, FDE and WDE;
    /// dataset value = valid-hand mean (OCT, Diff-IP2D).
    Ek,
    /// EgoPAT3D-DT / H2O-PT / MADiff-code: per-clip ADE (mean over future frames) and FDE (last
    /// frame), mean over clips (USST, MADiff code).
    Usst,
}

impl Protocol {
    /// The protocol a clip's canvas implies: the last observed frame is the EK protocol, every
    /// other canvas the USST one.
    pub fn for_clip(clip: &Clip) -> Protocol {
        match clip.canvas {
            Canvas::Last => Protocol::Ek,
            Canvas::First | Canvas::Local => Protocol::Usst,
        }
    }
}

/// Reproductions of the peers' known bugs; all off by default.
#[derive(Debug, Clone, Copy, Default, PartialEq, Eq, Serialize, Deserialize)]
pub struct Compat {
    /// OCT `evaluate_traj_stochastic` fills "ADE" with the final-step error and "FDE" with the
    /// average error: report them swapped (EK protocol only).
    pub oct_swapped_ade_fde: bool,
    /// USST before commit beebdb9: errors of all clips concatenated, so ADE is a point-weighted
    /// mean and FDE the error of the single last point of the whole set (USST protocol only;
    /// applied per sample, then reduced over samples).
    pub usst_concatenated: bool,
}

/// Knobs of [`evaluate`]. The default is the peers' reported convention.
#[derive(Debug, Clone, Default, PartialEq)]
pub struct EvalOptions {
    /// Mean over samples (default) or best-of-K.
    pub reduction: SampleReduction,
    /// Diff-IP2D's aggregation: for each batch of this many consecutive clips and each sample,
    /// the valid-hand mean over the batch; the result is the plain mean of those means (a short
    /// last batch weighs as much as a full one). Requires the same K for every clip and the
    /// mean reduction.
    pub batch_mean: Option<usize>,
    /// Bug-compatibility flags.
    pub compat: Compat,
    /// Seed of the AUC-Judd U(0, 1e-7) tie-breaking jitter; `None` disables it (golden parity).
    pub auc_jitter_seed: Option<u64>,
    /// Keep one row per clip in the report.
    pub per_clip: bool,
}

/// The per-sample errors of one clip.
struct ClipErrors {
    ade: Vec<f64>,
    fde: Vec<f64>,
    wde: Option<Vec<f64>>,
    /// USST only: the per-point errors of every sample (for the concatenated compat mode).
    points: Vec<Vec<f64>>,
    hotspot: Option<HotspotScores>,
}

fn to_f64(points: &[[f32; 2]]) -> Vec<[f64; 2]> {
    points.iter().map(|p| [p[0] as f64, p[1] as f64]).collect()
}

fn check_finite(clip: &Clip, field: &str, points: &[[f32; 2]]) -> Result<(), EvalError> {
    match points.iter().position(|p| !(p[0].is_finite() && p[1].is_finite())) {
        Some(index) => Err(EvalError::NonFinite { clip: clip.id.clone(), field: field.to_string(), index }),
        None => Ok(()),
    }
}

/// Checks that `clip` has one `point_valid` flag per point.
pub(crate) fn check_valid_flags(clip: &Clip) -> Result<(), EvalError> {
    if clip.point_valid.len() != clip.points.len() {
        return Err(EvalError::BadClip {
            clip: clip.id.clone(),
            reason: format!(
                "`point_valid` has {} entries for {} `points`",
                clip.point_valid.len(),
                clip.points.len()
            ),
        });
    }
    Ok(())
}

fn validate(clips: &[Clip], preds: &[Prediction], opts: &EvalOptions) -> Result<(), EvalError> {
    if clips.len() != preds.len() {
        return Err(EvalError::CountMismatch { clips: clips.len(), preds: preds.len() });
    }
    if let Some(b) = opts.batch_mean {
        if b == 0 {
            return Err(EvalError::BadOption {
                option: "batch_mean",
                reason: "batch size must be at least 1".into(),
            });
        }
        if opts.reduction != SampleReduction::Mean {
            return Err(EvalError::BadOption {
                option: "batch_mean",
                reason: "Diff-IP2D batch means average over samples; best-of-K does not apply".into(),
            });
        }
    }
    for (clip, pred) in clips.iter().zip(preds) {
        check_valid_flags(clip)?;
        if clip.n_obs >= clip.points.len() {
            return Err(EvalError::BadClip {
                clip: clip.id.clone(),
                reason: format!(
                    "`n_obs` = {} leaves no future point among {} `points`",
                    clip.n_obs,
                    clip.points.len()
                ),
            });
        }
        check_finite(clip, "points", &clip.points)?;
        check_finite(clip, "affordance", &clip.affordance)?;
        if pred.samples.is_empty() {
            return Err(EvalError::NoSamples { clip: clip.id.clone() });
        }
        let n_future = clip.points.len() - clip.n_obs;
        for (k, s) in pred.samples.iter().enumerate() {
            if s.len() != n_future {
                return Err(EvalError::WrongLength {
                    clip: clip.id.clone(),
                    sample: k,
                    expected: n_future,
                    got: s.len(),
                });
            }
            check_finite(clip, &format!("samples[{k}]"), s)?;
        }
    }
    let needs_equal_k = opts.batch_mean.is_some() || opts.compat.usst_concatenated;
    if needs_equal_k {
        if let Some(first) = preds.first() {
            if let Some(p) = preds.iter().position(|p| p.samples.len() != first.samples.len()) {
                return Err(EvalError::BadOption {
                    option: if opts.batch_mean.is_some() { "batch_mean" } else { "compat.usst_concatenated" },
                    reason: format!(
                        "needs the same number of samples for every clip; clip `{}` has {}, clip `{}` has {}",
                        clips[0].id,
                        first.samples.len(),
                        clips[p].id,
                        preds[p].samples.len()
                    ),
                });
            }
        }
    }
    Ok(())
}

fn clip_errors(clip: &Clip, pred: &Prediction, protocol: Protocol, jitter: Jitter<'_>) -> ClipErrors {
    let gt = to_f64(clip.future());
    let samples: Vec<Vec<[f64; 2]>> = pred.samples.iter().map(|s| to_f64(s)).collect();
    let mut out = ClipErrors { ade: vec![], fde: vec![], wde: None, points: vec![], hotspot: None };
    match protocol {
        Protocol::Ek => {
            let mut wde = vec![];
            for s in &samples {
                let e = ek_errors(s, &gt, Some(clip.future_valid()));
                out.ade.push(e.ade);
                out.fde.push(e.fde);
                wde.push(e.wde);
            }
            out.wde = Some(wde);
        }
        Protocol::Usst => {
            for s in &samples {
                let errors: Vec<f64> = s.iter().zip(&gt).map(|(p, g)| point_error(*p, *g)).collect();
                out.ade.push(errors.iter().sum::<f64>() / errors.len() as f64);
                out.fde.push(errors[errors.len() - 1]);
                out.points.push(errors);
            }
        }
    }
    let contacts = to_f64(&clip.affordance);
    if let Some(centre) = affordance_centre(&contacts) {
        let ips: Vec<[f64; 2]> = samples.iter().filter_map(|s| interaction_point(s, centre)).collect();
        let pred_map = compute_heatmap(&ips, PRED_SIGMA);
        let gt_map = compute_heatmap(&contacts, 0.0);
        out.hotspot = Some(hotspot_scores(&pred_map, &gt_map, jitter));
    }
    out
}

/// Which per-sample list of a clip a displacement metric reads.
#[derive(Clone, Copy)]
enum Disp {
    Ade,
    Fde,
    Wde,
}

fn per_sample(e: &ClipErrors, which: Disp) -> Option<&[f64]> {
    match which {
        Disp::Ade => Some(&e.ade),
        Disp::Fde => Some(&e.fde),
        Disp::Wde => e.wde.as_deref(),
    }
}

fn mean(values: &[f64]) -> Option<f64> {
    (!values.is_empty()).then(|| values.iter().sum::<f64>() / values.len() as f64)
}

/// The dataset value of one displacement metric over the clips `subset`.
fn aggregate_disp(errs: &[ClipErrors], subset: &[usize], which: Disp, opts: &EvalOptions) -> Option<f64> {
    if subset.is_empty() || per_sample(&errs[subset[0]], which).is_none() {
        return None;
    }
    if let Some(b) = opts.batch_mean {
        // Diff-IP2D: one valid-hand mean per (batch, sample), then their plain mean.
        let k = per_sample(&errs[subset[0]], which)?.len();
        let mut means = vec![];
        for batch in subset.chunks(b) {
            for s in 0..k {
                let v: Vec<f64> = batch.iter().map(|&i| per_sample(&errs[i], which).unwrap()[s]).collect();
                means.extend(mean(&v));
            }
        }
        return mean(&means);
    }
    let per_clip: Vec<f64> = subset
        .iter()
        .map(|&i| SampleStats::of(per_sample(&errs[i], which).unwrap()).reduced(opts.reduction))
        .collect();
    mean(&per_clip)
}

/// USST before beebdb9: per sample, ADE over the concatenated point errors of all clips and FDE
/// = the last point of the last clip; then reduced over samples.
fn aggregate_concatenated(
    errs: &[ClipErrors],
    subset: &[usize],
    opts: &EvalOptions,
) -> (Option<f64>, Option<f64>) {
    let Some(&last) = subset.last() else {
        return (None, None);
    };
    let k = errs[last].points.len();
    let mut ades = vec![];
    let mut fdes = vec![];
    for s in 0..k {
        let all: Vec<f64> = subset.iter().flat_map(|&i| errs[i].points[s].iter().copied()).collect();
        ades.extend(mean(&all));
        fdes.extend(errs[last].points[s].last().copied());
    }
    let reduce = |v: &[f64]| (!v.is_empty()).then(|| SampleStats::of(v).reduced(opts.reduction));
    (reduce(&ades), reduce(&fdes))
}

fn aggregate(
    errs: &[ClipErrors],
    subset: &[usize],
    protocol: Protocol,
    opts: &EvalOptions,
) -> (MetricSet, MetricSet) {
    let (mut ade, mut fde) = if opts.compat.usst_concatenated {
        aggregate_concatenated(errs, subset, opts)
    } else {
        (aggregate_disp(errs, subset, Disp::Ade, opts), aggregate_disp(errs, subset, Disp::Fde, opts))
    };
    let wde = aggregate_disp(errs, subset, Disp::Wde, opts);
    let std_of = |which: Disp| {
        let v: Vec<f64> = subset
            .iter()
            .filter_map(|&i| per_sample(&errs[i], which).map(|s| SampleStats::of(s).std))
            .collect();
        mean(&v)
    };
    let mut std = MetricSet {
        ade: std_of(Disp::Ade),
        fde: std_of(Disp::Fde),
        wde: std_of(Disp::Wde),
        ..MetricSet::default()
    };
    if opts.compat.oct_swapped_ade_fde && protocol == Protocol::Ek {
        std::mem::swap(&mut ade, &mut fde);
        std::mem::swap(&mut std.ade, &mut std.fde);
    }
    let hot = |f: fn(&HotspotScores) -> f64| {
        finite_mean(subset.iter().filter_map(|&i| errs[i].hotspot.as_ref().map(f)))
    };
    let set = MetricSet { ade, fde, wde, sim: hot(|h| h.sim), auc_j: hot(|h| h.auc_j), nss: hot(|h| h.nss) };
    (set, std)
}

fn finite(v: f64) -> Option<f64> {
    v.is_finite().then_some(v)
}

/// Scores `preds[i]` against `clips[i]` with `protocol`'s formulas.
///
/// Every clip counts as one valid hand (a clip exists only for a hand with a ground-truth track,
/// OCT's `future_valid = 1`). Under [`Protocol::Ek`] a future point counts when its ground truth
/// lies in `[0, 1)²` and the clip marks it valid. Hotspot metrics are computed for clips with
/// affordance labels: the interaction point of each sample (its waypoint closest to the mean of
/// the contact points) forms the predicted heatmap (σ = 3), the contacts the ground truth
/// (OpenCV default σ); the dataset value is the mean over clips of the finite scores.
pub fn evaluate(
    clips: &[Clip],
    preds: &[Prediction],
    protocol: Protocol,
    opts: &EvalOptions,
) -> Result<EvalReport, EvalError> {
    validate(clips, preds, opts)?;
    if opts.compat.oct_swapped_ade_fde && protocol != Protocol::Ek {
        return Err(EvalError::BadOption {
            option: "compat.oct_swapped_ade_fde",
            reason: "reproduces an EK-family (OCT) bug; the protocol is USST".into(),
        });
    }
    if opts.compat.usst_concatenated && protocol != Protocol::Usst {
        return Err(EvalError::BadOption {
            option: "compat.usst_concatenated",
            reason: "reproduces a USST-family bug; the protocol is EK".into(),
        });
    }
    let mut rng = opts.auc_jitter_seed.map(jitter_rng);
    let errs: Vec<ClipErrors> = clips
        .iter()
        .zip(preds)
        .map(|(c, p)| {
            let jitter = match rng.as_mut() {
                Some(r) => Jitter::From(r),
                None => Jitter::Off,
            };
            clip_errors(c, p, protocol, jitter)
        })
        .collect();
    let all: Vec<usize> = (0..clips.len()).collect();
    let (overall, sample_std) = aggregate(&errs, &all, protocol, opts);
    let mut by_verb: BTreeMap<String, Vec<usize>> = BTreeMap::new();
    for (i, c) in clips.iter().enumerate() {
        if let Some(v) = &c.verb {
            by_verb.entry(v.clone()).or_default().push(i);
        }
    }
    let per_verb =
        by_verb.into_iter().map(|(v, idx)| (v, aggregate(&errs, &idx, protocol, opts).0)).collect();
    let per_clip = if opts.per_clip {
        clips
            .iter()
            .zip(&errs)
            .map(|(c, e)| {
                let stats = |w: Disp| per_sample(e, w).map(SampleStats::of);
                let (a, f, w) = (stats(Disp::Ade), stats(Disp::Fde), stats(Disp::Wde));
                ClipMetrics {
                    id: c.id.clone(),
                    verb: c.verb.clone(),
                    metrics: MetricSet {
                        ade: a.map(|s| s.reduced(opts.reduction)),
                        fde: f.map(|s| s.reduced(opts.reduction)),
                        wde: w.map(|s| s.reduced(opts.reduction)),
                        sim: e.hotspot.and_then(|h| finite(h.sim)),
                        auc_j: e.hotspot.and_then(|h| finite(h.auc_j)),
                        nss: e.hotspot.and_then(|h| finite(h.nss)),
                    },
                    sample_std: MetricSet {
                        ade: a.map(|s| s.std),
                        fde: f.map(|s| s.std),
                        wde: w.map(|s| s.std),
                        ..MetricSet::default()
                    },
                }
            })
            .collect()
    } else {
        vec![]
    };
    Ok(EvalReport {
        protocol,
        reduction: opts.reduction,
        batch_mean: opts.batch_mean,
        compat: opts.compat,
        n_clips: clips.len(),
        n_samples: preds.iter().map(|p| p.samples.len()).max().unwrap_or(0),
        n_hotspot_clips: clips.iter().filter(|c| !c.affordance.is_empty()).count(),
        overall,
        sample_std,
        per_verb,
        per_clip,
    })
}

/// [`evaluate`] on several named splits (e.g. `seen`, `unseen`), each reported separately.
pub fn evaluate_splits(
    splits: &[(&str, &[Clip], &[Prediction])],
    protocol: Protocol,
    opts: &EvalOptions,
) -> Result<BTreeMap<String, EvalReport>, EvalError> {
    splits
        .iter()
        .map(|(name, clips, preds)| Ok((name.to_string(), evaluate(clips, preds, protocol, opts)?)))
        .collect()
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::cvh::tests::clip;

    fn ek_clip(id: &str, future: [[f32; 2]; 4], verb: Option<&str>) -> Clip {
        let mut pts = vec![[0.5, 0.5], [0.5, 0.5]];
        pts.extend(future);
        let mut c = clip(pts, vec![true; 6], 2);
        c.id = id.into();
        c.verb = verb.map(String::from);
        c
    }

    fn shifted(f: &[[f32; 2]], dx: f32) -> Vec<[f32; 2]> {
        f.iter().map(|p| [p[0] + dx, p[1]]).collect()
    }

    const FUT: [[f32; 2]; 4] = [[0.1, 0.2], [0.2, 0.3], [0.3, 0.4], [0.4, 0.5]];

    #[test]
    fn perfect_predictions_score_zero() {
        let c = ek_clip("a", FUT, None);
        let r = evaluate(&[c], &[Prediction::single(FUT.to_vec())], Protocol::Ek, &EvalOptions::default())
            .unwrap();
        assert_eq!(r.overall.ade, Some(0.0));
        assert_eq!(r.overall.fde, Some(0.0));
        assert_eq!(r.overall.wde, Some(0.0));
        assert_eq!(r.overall.sim, None);
    }

    #[test]
    fn mean_and_best_of_k() {
        let c = ek_clip("a", FUT, None);
        let p = Prediction { samples: vec![shifted(&FUT, 0.1), shifted(&FUT, 0.3)] };
        let mean = evaluate(
            std::slice::from_ref(&c),
            std::slice::from_ref(&p),
            Protocol::Ek,
            &EvalOptions::default(),
        )
        .unwrap();
        assert!((mean.overall.ade.unwrap() - 0.2).abs() < 1e-6);
        assert!((mean.sample_std.ade.unwrap() - 0.1).abs() < 1e-6);
        assert!((mean.overall.wde.unwrap() - 0.2 * 2.5).abs() < 1e-6);
        let opts = EvalOptions { reduction: SampleReduction::BestOfK, ..Default::default() };
        let best = evaluate(&[c], &[p], Protocol::Ek, &opts).unwrap();
        assert!((best.overall.fde.unwrap() - 0.1).abs() < 1e-6);
    }

    #[test]
    fn oct_swap_exchanges_ade_and_fde() {
        let c = ek_clip("a", FUT, None);
        let mut pred = FUT.to_vec();
        pred[3][0] += 0.4;
        let p = [Prediction::single(pred)];
        let plain = evaluate(std::slice::from_ref(&c), &p, Protocol::Ek, &EvalOptions::default()).unwrap();
        let mut opts = EvalOptions::default();
        opts.compat.oct_swapped_ade_fde = true;
        let swapped = evaluate(&[c], &p, Protocol::Ek, &opts).unwrap();
        assert_eq!(plain.overall.ade, swapped.overall.fde);
        assert_eq!(plain.overall.fde, swapped.overall.ade);
        assert_ne!(plain.overall.ade, plain.overall.fde);
    }

    #[test]
    fn batch_mean_weighs_batches_equally() {
        let clips: Vec<Clip> = (0..3).map(|i| ek_clip(&i.to_string(), FUT, None)).collect();
        let preds: Vec<Prediction> =
            [0.1f32, 0.1, 0.4].iter().map(|&d| Prediction::single(shifted(&FUT, d))).collect();
        let per_clip = evaluate(&clips, &preds, Protocol::Ek, &EvalOptions::default()).unwrap();
        assert!((per_clip.overall.fde.unwrap() - 0.2).abs() < 1e-6);
        let opts = EvalOptions { batch_mean: Some(2), ..Default::default() };
        let batched = evaluate(&clips, &preds, Protocol::Ek, &opts).unwrap();
        // Batches {0.1, 0.1} and {0.4}: (0.1 + 0.4)/2.
        assert!((batched.overall.fde.unwrap() - 0.25).abs() < 1e-6);
    }

    #[test]
    fn usst_concatenated_fde_is_the_last_point_of_the_set() {
        let mk = |n_future: usize| {
            let pts = vec![[0.5f32, 0.5]; 2 + n_future];
            let mut c = clip(pts, vec![true; 2 + n_future], 2);
            c.canvas = Canvas::First;
            c
        };
        let clips = vec![mk(2), mk(1)];
        let preds =
            vec![Prediction::single(vec![[0.6, 0.5], [0.6, 0.5]]), Prediction::single(vec![[0.9, 0.5]])];
        assert_eq!(Protocol::for_clip(&clips[0]), Protocol::Usst);
        let fixed = evaluate(&clips, &preds, Protocol::Usst, &EvalOptions::default()).unwrap();
        assert!((fixed.overall.ade.unwrap() - (0.1 + 0.4) / 2.0).abs() < 1e-6);
        assert!((fixed.overall.fde.unwrap() - (0.1 + 0.4) / 2.0).abs() < 1e-6);
        assert_eq!(fixed.overall.wde, None);
        let mut opts = EvalOptions::default();
        opts.compat.usst_concatenated = true;
        let old = evaluate(&clips, &preds, Protocol::Usst, &opts).unwrap();
        assert!((old.overall.ade.unwrap() - 0.6 / 3.0).abs() < 1e-6);
        assert!((old.overall.fde.unwrap() - 0.4).abs() < 1e-6);
        // The EK bug flag does not apply to the USST protocol.
        opts.compat = Compat { oct_swapped_ade_fde: true, usst_concatenated: false };
        assert!(matches!(evaluate(&clips, &preds, Protocol::Usst, &opts), Err(EvalError::BadOption { .. })));
    }

    #[test]
    fn per_verb_tables() {
        let clips =
            vec![ek_clip("a", FUT, Some("take")), ek_clip("b", FUT, Some("put")), ek_clip("c", FUT, None)];
        let preds = vec![
            Prediction::single(shifted(&FUT, 0.1)),
            Prediction::single(shifted(&FUT, 0.3)),
            Prediction::single(FUT.to_vec()),
        ];
        let opts = EvalOptions { per_clip: true, ..Default::default() };
        let r = evaluate(&clips, &preds, Protocol::Ek, &opts).unwrap();
        assert_eq!(r.per_verb.len(), 2);
        assert!((r.per_verb["take"].ade.unwrap() - 0.1).abs() < 1e-6);
        assert!((r.per_verb["put"].ade.unwrap() - 0.3).abs() < 1e-6);
        assert!((r.overall.ade.unwrap() - 0.4 / 3.0).abs() < 1e-6);
        assert_eq!(r.per_clip.len(), 3);
        let json = serde_json::to_value(&r).unwrap();
        assert!(json["overall"]["ADE"].is_number());
        assert!(json["overall"]["AUC_J"].is_null());
    }

    #[test]
    fn hotspots_reward_samples_through_the_contacts() {
        let mut c = ek_clip("a", FUT, None);
        c.affordance = vec![[0.4, 0.5]];
        let near = Prediction { samples: vec![FUT.to_vec(); 3] };
        let far = Prediction { samples: vec![vec![[0.9, 0.1]; 4]; 3] };
        let opts = EvalOptions::default();
        let good = evaluate(std::slice::from_ref(&c), &[near], Protocol::Ek, &opts).unwrap();
        let bad = evaluate(&[c], &[far], Protocol::Ek, &opts).unwrap();
        assert_eq!(good.n_hotspot_clips, 1);
        assert!(good.overall.sim.unwrap() > 0.5);
        assert!(good.overall.sim.unwrap() > bad.overall.sim.unwrap());
        assert!(good.overall.nss.unwrap() > bad.overall.nss.unwrap());
        assert!(good.overall.auc_j.unwrap() > bad.overall.auc_j.unwrap());
    }

    #[test]
    fn bad_inputs_are_errors_naming_the_clip() {
        let c = ek_clip("clip-7", FUT, None);
        let o = EvalOptions::default();
        assert!(matches!(
            evaluate(std::slice::from_ref(&c), &[], Protocol::Ek, &o),
            Err(EvalError::CountMismatch { .. })
        ));
        let short = Prediction::single(FUT[..3].to_vec());
        let e = evaluate(std::slice::from_ref(&c), &[short], Protocol::Ek, &o).unwrap_err();
        assert!(e.to_string().contains("clip-7"), "{e}");
        let mut nan = FUT.to_vec();
        nan[1][0] = f32::NAN;
        let e = evaluate(std::slice::from_ref(&c), &[Prediction::single(nan)], Protocol::Ek, &o).unwrap_err();
        assert!(e.to_string().contains("samples[0]"), "{e}");
        let e = evaluate(&[c], &[Prediction { samples: vec![] }], Protocol::Ek, &o).unwrap_err();
        assert!(matches!(e, EvalError::NoSamples { .. }));
    }

    #[test]
    fn splits_are_reported_separately() {
        let seen = vec![ek_clip("s", FUT, None)];
        let unseen = vec![ek_clip("u", FUT, None)];
        let ps = vec![Prediction::single(shifted(&FUT, 0.1))];
        let pu = vec![Prediction::single(shifted(&FUT, 0.2))];
        let r = evaluate_splits(
            &[("seen", &seen, &ps), ("unseen", &unseen, &pu)],
            Protocol::Ek,
            &EvalOptions::default(),
        )
        .unwrap();
        assert!((r["seen"].overall.ade.unwrap() - 0.1).abs() < 1e-6);
        assert!((r["unseen"].overall.ade.unwrap() - 0.2).abs() < 1e-6);
    }

    #[test]
    fn jitter_is_seeded() {
        let mut c = ek_clip("a", FUT, None);
        c.affordance = vec![[0.4, 0.5], [0.2, 0.3]];
        let p = [Prediction { samples: vec![FUT.to_vec(), shifted(&FUT, 0.05)] }];
        let o = EvalOptions { auc_jitter_seed: Some(3), ..Default::default() };
        let a = evaluate(std::slice::from_ref(&c), &p, Protocol::Ek, &o).unwrap();
        let b = evaluate(&[c], &p, Protocol::Ek, &o).unwrap();
        assert_eq!(a, b);
    }
}
