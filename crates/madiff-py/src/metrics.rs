//! `madiff.metrics`: the metrics of `madiff eval` on arrays. Displacement metrics build one clip
//! per trajectory and score them with `madiff_eval::evaluate`, the function `madiff eval`
//! scores with, so reductions, protocols and compat flags behave exactly as there; hotspot
//! metrics use madiff-eval's heatmaps and scores.

use crate::arrays::{expect, finite_f32, points};
use crate::error::{BindError, Result};
use madiff_data::{Canvas, Clip};
use madiff_eval::heatmap::{compute_heatmap, PRED_SIGMA};
use madiff_eval::saliency::{hotspot_scores, jitter_rng, HotspotScores, Jitter};
use madiff_eval::{Compat, EvalOptions, Heatmap, Prediction, Protocol, SampleReduction};

/// ADE, FDE and (EK protocol) WDE over a set of clips, as `madiff eval` reports them.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct Displacement {
    /// Average displacement error.
    pub ade: f64,
    /// Final displacement error.
    pub fde: f64,
    /// Diff-IP2D's weighted displacement error (EK protocol only).
    pub wde: Option<f64>,
}

/// How displacement is scored.
#[derive(Debug, Clone, Default)]
pub struct DisplacementOptions {
    /// `usst` (EgoPAT3D-DT / H2O-PT / MADiff) or `ek` (EK55 / EK100 / EGTEA, GT-based validity).
    pub protocol: String,
    /// `mean` (over samples, the peers' convention) or `best_of_k`.
    pub reduction: String,
    /// Peers' bugs to reproduce: `oct-swap`, `usst-concat` (the names of `madiff eval --compat`).
    pub compat: Vec<String>,
}

/// Parses `madiff eval`'s options into madiff-eval's.
pub fn eval_options(reduction: &str, compat: &[String]) -> Result<EvalOptions> {
    let mut o = EvalOptions::default();
    o.reduction = match reduction {
        "mean" => SampleReduction::Mean,
        "best_of_k" | "best-of-k" => SampleReduction::BestOfK,
        other => {
            return Err(BindError::input(
                "reduction",
                format!("{other:?}: expected \"mean\" or \"best_of_k\""),
            ))
        }
    };
    o.compat = parse_compat(compat)?;
    Ok(o)
}

/// `--compat` names (as `madiff eval` takes them) as madiff-eval's flags.
pub fn parse_compat(names: &[String]) -> Result<Compat> {
    let mut c = Compat::default();
    for name in names {
        match name.as_str() {
            "oct-swap" => c.oct_swapped_ade_fde = true,
            "usst-concat" => c.usst_concatenated = true,
            other => {
                return Err(BindError::input("compat", format!("{other}: expected oct-swap or usst-concat")))
            }
        }
    }
    Ok(c)
}

fn protocol(name: &str) -> Result<Protocol> {
    match name {
        "usst" | "" => Ok(Protocol::Usst),
        "ek" => Ok(Protocol::Ek),
        other => Err(BindError::input("protocol", format!("{other:?}: expected \"usst\" or \"ek\""))),
    }
}

/// Scores `pred` `(N, K, F, 2)` against `truth` `(N, F, 2)` (normalised coordinates), with
/// `valid` `(N, F)` marking the future points that carry ground truth (all, when `None`).
pub fn displacement(
    pred: &[f32],
    pred_shape: &[usize],
    truth: &[f32],
    truth_shape: &[usize],
    valid: Option<&[bool]>,
    o: &DisplacementOptions,
) -> Result<Displacement> {
    expect("pred", pred_shape, &[None, None, None, Some(2)], "(N, K, F, 2)")?;
    let (n, k, f) = (pred_shape[0], pred_shape[1], pred_shape[2]);
    expect("truth", truth_shape, &[Some(n), Some(f), Some(2)], &format!("({n}, {f}, 2) to match pred"))?;
    if n == 0 || k == 0 || f == 0 {
        return Err(BindError::input("pred", format!("shape {pred_shape:?} has no trajectory")));
    }
    if let Some(v) = valid {
        expect("valid", &[v.len()], &[Some(n * f)], &format!("({n}, {f})"))?;
    }
    finite_f32("pred", pred)?;
    finite_f32("truth", truth)?;
    let protocol = protocol(&o.protocol)?;
    let opts = eval_options(&o.reduction, &o.compat)?;
    let clips: Vec<Clip> = (0..n)
        .map(|i| Clip {
            id: format!("clip{i}"),
            hand: None,
            frame_size: (1, 1),
            points: points(&truth[i * f * 2..(i + 1) * f * 2]),
            point_valid: valid.map_or(vec![true; f], |v| v[i * f..(i + 1) * f].to_vec()),
            n_obs: 0,
            frame_ids: (0..f as u32).collect(),
            canvas: match protocol {
                Protocol::Ek => Canvas::Last,
                Protocol::Usst => Canvas::First,
            },
            homographies: None,
            features: None,
            frames: None,
            affordance: Vec::new(),
            verb: None,
        })
        .collect();
    let preds: Vec<Prediction> = (0..n)
        .map(|i| Prediction {
            samples: (0..k)
                .map(|s| points(&pred[((i * k + s) * f) * 2..((i * k + s + 1) * f) * 2]))
                .collect(),
        })
        .collect();
    let report = madiff_eval::evaluate(&clips, &preds, protocol, &opts)?;
    let m = report.overall;
    let missing = |name: &str| BindError::input("pred", format!("no {name}: no future point counts"));
    Ok(Displacement {
        ade: m.ade.ok_or_else(|| missing("ADE"))?,
        fde: m.fde.ok_or_else(|| missing("FDE"))?,
        wde: m.wde,
    })
}

/// A heatmap argument: a 32×32 map, or points (normalised) that make one.
#[derive(Debug, Clone)]
pub enum HeatInput {
    /// A 32×32 map, row-major.
    Map(Vec<f32>),
    /// `(M, 2)` points.
    Points(Vec<[f32; 2]>),
}

impl HeatInput {
    /// From an array: `(32, 32)` is a map, `(M, 2)` points.
    pub fn from_array(field: &str, values: &[f32], shape: &[usize]) -> Result<Self> {
        finite_f32(field, values)?;
        match shape {
            [32, 32] => Ok(Self::Map(values.to_vec())),
            [_, 2] => Ok(Self::Points(points(values))),
            _ => Err(BindError::input(
                field,
                format!("shape {shape:?}, expected a (32, 32) map or (M, 2) points"),
            )),
        }
    }

    /// The heatmap: points are splatted with σ (the prediction's 3, or the ground truth's
    /// OpenCV default for `sigma` = 0).
    pub fn heatmap(&self, sigma: f64) -> Heatmap {
        match self {
            Self::Map(v) => {
                let mut h = [[0f32; 32]; 32];
                for (r, row) in h.iter_mut().enumerate() {
                    row.copy_from_slice(&v[r * 32..(r + 1) * 32]);
                }
                h
            }
            Self::Points(p) => {
                let pts: Vec<[f64; 2]> = p.iter().map(|q| [q[0] as f64, q[1] as f64]).collect();
                compute_heatmap(&pts, sigma)
            }
        }
    }
}

/// SIM, AUC-Judd and NSS of a predicted hotspot against the ground truth, as `madiff eval`
/// scores one clip: predicted points (the samples' interaction points) splatted with σ = 3,
/// contact points with OpenCV's default σ; AUC-Judd's U(0, 1e-7) tie-breaking jitter from
/// `jitter_seed`, or none.
pub fn hotspot(pred: &HeatInput, truth: &HeatInput, jitter_seed: Option<u64>) -> HotspotScores {
    let p = pred.heatmap(PRED_SIGMA);
    let g = truth.heatmap(0.0);
    match jitter_seed {
        Some(seed) => hotspot_scores(&p, &g, Jitter::From(&mut jitter_rng(seed))),
        None => hotspot_scores(&p, &g, Jitter::Off),
    }
}

/// The 32×32 heatmap of `points` with σ (0: OpenCV's default, the ground truth's).
pub fn heatmap(points: &[[f32; 2]], sigma: f64) -> Vec<f32> {
    let pts: Vec<[f64; 2]> = points.iter().map(|q| [q[0] as f64, q[1] as f64]).collect();
    compute_heatmap(&pts, sigma).iter().flatten().copied().collect()
}

#[cfg(test)]
mod tests {
    use super::*;

    fn opts(protocol: &str, reduction: &str, compat: &[&str]) -> DisplacementOptions {
        DisplacementOptions {
            protocol: protocol.into(),
            reduction: reduction.into(),
            compat: compat.iter().map(|s| s.to_string()).collect(),
        }
    }

    #[test]
    fn mean_best_of_k_and_swap() {
        // One clip, two samples of two points; truth at the origin.
        let pred = [0.3, 0.4, 0.6, 0.8, 0.0, 0.1, 0.0, 0.2];
        let truth = [0.0; 4];
        let m =
            displacement(&pred, &[1, 2, 2, 2], &truth, &[1, 2, 2], None, &opts("usst", "mean", &[])).unwrap();
        // Sample errors: (0.5, 1.0) → ADE 0.75, FDE 1.0; (0.1, 0.2) → ADE 0.15, FDE 0.2.
        assert!((m.ade - 0.45).abs() < 1e-6 && (m.fde - 0.6).abs() < 1e-6, "{m:?}");
        assert!(m.wde.is_none());
        let b = displacement(&pred, &[1, 2, 2, 2], &truth, &[1, 2, 2], None, &opts("usst", "best_of_k", &[]))
            .unwrap();
        assert!((b.ade - 0.15).abs() < 1e-6 && (b.fde - 0.2).abs() < 1e-6, "{b:?}");
        let truth_ek = [0.1; 4];
        let e = displacement(&pred, &[1, 2, 2, 2], &truth_ek, &[1, 2, 2], None, &opts("ek", "mean", &[]))
            .unwrap();
        let s = displacement(
            &pred,
            &[1, 2, 2, 2],
            &truth_ek,
            &[1, 2, 2],
            None,
            &opts("ek", "mean", &["oct-swap"]),
        )
        .unwrap();
        assert!(e.wde.is_some());
        assert_eq!((e.ade, e.fde), (s.fde, s.ade));
    }

    #[test]
    fn bad_arguments_are_named() {
        let o = opts("usst", "mean", &[]);
        let e = displacement(&[0.0; 6], &[1, 1, 3, 2], &[0.0; 4], &[1, 2, 2], None, &o).unwrap_err();
        assert!(e.message.starts_with("truth:"), "{}", e.message);
        let e = displacement(&[0.0; 4], &[1, 1, 2, 2], &[0.0; 4], &[1, 2, 2], None, &opts("x", "mean", &[]))
            .unwrap_err();
        assert!(e.message.contains("protocol"), "{}", e.message);
        let e =
            displacement(&[0.0; 4], &[1, 1, 2, 2], &[0.0; 4], &[1, 2, 2], None, &opts("usst", "median", &[]))
                .unwrap_err();
        assert!(e.message.contains("reduction"), "{}", e.message);
        let e = displacement(
            &[0.0; 4],
            &[1, 1, 2, 2],
            &[0.0; 4],
            &[1, 2, 2],
            None,
            &opts("usst", "mean", &["x"]),
        )
        .unwrap_err();
        assert_eq!(e.message, "compat: x: expected oct-swap or usst-concat");
        assert!(HeatInput::from_array("pred", &[0.0; 6], &[2, 3]).is_err());
    }
}
