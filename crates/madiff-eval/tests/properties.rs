//! Properties of the metrics that must hold for any input.

use madiff_data::{Canvas, Clip};
use madiff_eval::displacement::{ek_errors, usst_errors};
use madiff_eval::heatmap::{compute_heatmap, PRED_SIGMA};
use madiff_eval::saliency::{hotspot_scores, jitter_rng, sim, Jitter};
use madiff_eval::{cvh, evaluate, EvalOptions, Prediction, Protocol, SampleReduction};
use proptest::prelude::*;

fn pt() -> impl Strategy<Value = [f64; 2]> {
    [-0.3f64..1.3, -0.3f64..1.3]
}

fn pts(n: std::ops::Range<usize>) -> impl Strategy<Value = Vec<[f64; 2]>> {
    prop::collection::vec(pt(), n)
}

fn clip_of(past: &[[f32; 2]], future: &[[f32; 2]], affordance: Vec<[f32; 2]>, canvas: Canvas) -> Clip {
    let points: Vec<[f32; 2]> = past.iter().chain(future).copied().collect();
    let n = points.len();
    Clip {
        id: "p".into(),
        hand: None,
        frame_size: (456, 256),
        point_valid: vec![true; n],
        n_obs: past.len(),
        frame_ids: (0..n as u32).collect(),
        points,
        canvas,
        homographies: None,
        features: None,
        frames: None,
        affordance,
        verb: None,
    }
}

fn f32s(v: &[[f64; 2]]) -> Vec<[f32; 2]> {
    v.iter().map(|p| [p[0] as f32, p[1] as f32]).collect()
}

proptest! {
    #![proptest_config(ProptestConfig::with_cases(64))]

    #[test]
    fn displacement_is_nonnegative_and_zero_when_perfect(gt in pts(1..8), pred in pts(8..9)) {
        let pred = &pred[..gt.len()];
        let e = ek_errors(pred, &gt, None);
        prop_assert!(e.ade >= 0.0 && e.fde >= 0.0 && e.wde >= 0.0);
        // WDE weights sum to (T+1)/2, so WDE ≤ that times the largest error.
        let (ade, fde) = usst_errors(pred, &gt);
        prop_assert!(ade >= 0.0 && fde >= 0.0);
        let z = ek_errors(&gt, &gt, None);
        prop_assert_eq!((z.ade, z.fde, z.wde), (0.0, 0.0, 0.0));
        prop_assert_eq!(usst_errors(&gt, &gt), (0.0, 0.0));
    }

    #[test]
    fn sim_is_in_unit_interval_and_one_on_itself(a in pts(0..12), b in pts(0..12)) {
        let pa = compute_heatmap(&a, PRED_SIGMA);
        let pb = compute_heatmap(&b, 0.0);
        let s = hotspot_scores(&pa, &pb, Jitter::Off);
        prop_assert!((0.0..=1.0 + 1e-6).contains(&s.sim), "SIM {}", s.sim);
        // Without jitter, fixations on tied (e.g. exactly zero) saliency make the peers' formula,
        // reproduced exactly, leave [0, 1] slightly (docs/metrics.md); the jitter the peers use
        // by default breaks those ties.
        let mut rng = jitter_rng(11);
        let j = hotspot_scores(&pa, &pb, Jitter::From(&mut rng));
        if !j.auc_j.is_nan() {
            prop_assert!((0.0..=1.0).contains(&j.auc_j), "AUC {}", j.auc_j);
        }
        if !a.is_empty() {
            let flat: Vec<f32> = pa.iter().flatten().copied().collect();
            prop_assert!((sim(&flat, &flat) - 1.0).abs() < 1e-5);
        }
        // Heatmaps are max-normalised into [0, 1].
        prop_assert!(pa.iter().flatten().all(|&v| (0.0..=1.0).contains(&v)));
    }

    #[test]
    fn evaluation_is_invariant_to_sample_order(
        gt in pts(4..5), samples in prop::collection::vec(pts(4..5), 1..6),
        contacts in pts(1..4), rot in 0usize..6,
    ) {
        let past = [[0.5f32, 0.5], [0.52, 0.5]];
        let c = clip_of(&past, &f32s(&gt), f32s(&contacts), Canvas::Last);
        let s: Vec<Vec<[f32; 2]>> = samples.iter().map(|s| f32s(s)).collect();
        let mut r = s.clone();
        r.rotate_left(rot % s.len());
        r.reverse();
        for reduction in [SampleReduction::Mean, SampleReduction::BestOfK] {
            let o = EvalOptions { reduction, ..Default::default() };
            let a = evaluate(std::slice::from_ref(&c), &[Prediction { samples: s.clone() }], Protocol::Ek, &o).unwrap();
            let b = evaluate(std::slice::from_ref(&c), &[Prediction { samples: r.clone() }], Protocol::Ek, &o).unwrap();
            for (x, y) in [(a.overall.ade, b.overall.ade), (a.overall.fde, b.overall.fde), (a.overall.wde, b.overall.wde),
                           (a.overall.sim, b.overall.sim), (a.overall.auc_j, b.overall.auc_j), (a.overall.nss, b.overall.nss)] {
                match (x, y) {
                    (Some(x), Some(y)) => prop_assert!((x - y).abs() < 1e-9, "{x} vs {y}"),
                    (x, y) => prop_assert_eq!(x, y),
                }
            }
        }
    }

    #[test]
    fn best_of_k_never_exceeds_the_mean(gt in pts(3..4), samples in prop::collection::vec(pts(3..4), 1..6)) {
        let past = [[0.5f32, 0.5]];
        let c = clip_of(&past, &f32s(&gt), vec![], Canvas::First);
        let p = [Prediction { samples: samples.iter().map(|s| f32s(s)).collect() }];
        let mean = evaluate(std::slice::from_ref(&c), &p, Protocol::Usst, &EvalOptions::default()).unwrap();
        let best = evaluate(&[c], &p, Protocol::Usst, &EvalOptions { reduction: SampleReduction::BestOfK, ..Default::default() }).unwrap();
        prop_assert!(best.overall.ade.unwrap() <= mean.overall.ade.unwrap() + 1e-12);
        prop_assert!(best.overall.fde.unwrap() <= mean.overall.fde.unwrap() + 1e-12);
    }

    #[test]
    fn cvh_is_exact_on_constant_velocity(p0 in [0.2f32..0.8, 0.2f32..0.8], v in [-0.02f32..0.02, -0.02f32..0.02], n_obs in 2usize..10, n_fut in 1usize..8) {
        let track: Vec<[f32; 2]> = (0..n_obs + n_fut).map(|i| [p0[0] + i as f32 * v[0], p0[1] + i as f32 * v[1]]).collect();
        let c = clip_of(&track[..n_obs], &track[n_obs..], vec![], Canvas::First);
        let f = cvh(&c).unwrap();
        prop_assert_eq!(f.len(), n_fut);
        let r = evaluate(&[c], &[Prediction::single(f)], Protocol::Usst, &EvalOptions::default()).unwrap();
        prop_assert!(r.overall.ade.unwrap() < 1e-5);
    }
}
