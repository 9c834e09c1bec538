//! Golden parity: every case of the repository's `golden/metrics_small.json` (OCT / Diff-IP2D semantics,
//! AUC-Judd jitter off) within 1e-6 for displacement and 1e-5 for heatmaps and hotspot scores.

use madiff_eval::displacement::ek_errors;
use madiff_eval::heatmap::{compute_heatmap, PRED_SIGMA};
use madiff_eval::saliency::{hotspot_scores, Jitter};
use madiff_eval::Heatmap;
use serde_json::Value;
use std::path::PathBuf;

/// `golden/metrics_small.json` at the repository root.
fn golden() -> Value {
    let path = PathBuf::from(concat!(env!("CARGO_MANIFEST_DIR"), "/../../golden/metrics_small.json"));
    let text = std::fs::read_to_string(&path)
        .unwrap_or_else(|e| panic!("golden file {} is unreadable: {e}", path.display()));
    serde_json::from_str(&text).unwrap_or_else(|e| panic!("{}: not JSON: {e}", path.display()))
}

fn points(v: &Value, field: &str) -> Vec<[f64; 2]> {
    v[field]
        .as_array()
        .unwrap_or_else(|| panic!("field `{field}` is not an array"))
        .iter()
        .map(|p| [p[0].as_f64().unwrap(), p[1].as_f64().unwrap()])
        .collect()
}

fn map(v: &Value, field: &str) -> Heatmap {
    let mut h = [[0.0f32; 32]; 32];
    let rows = v[field].as_array().unwrap_or_else(|| panic!("field `{field}` missing"));
    assert_eq!(rows.len(), 32, "field `{field}`: 32 rows expected");
    for (r, row) in rows.iter().enumerate() {
        for (c, x) in row.as_array().unwrap().iter().enumerate() {
            h[r][c] = x.as_f64().unwrap() as f32;
        }
    }
    h
}

fn num(v: &Value, field: &str) -> f64 {
    v[field].as_f64().unwrap_or_else(|| panic!("field `{field}` is not a number"))
}

#[test]
fn displacement_cases_match() {
    let g = golden();
    let cases = g["displacement"].as_array().expect("`displacement` array");
    assert!(!cases.is_empty());
    for (i, c) in cases.iter().enumerate() {
        let e = ek_errors(&points(c, "pred"), &points(c, "gt"), None);
        for (name, got) in [("ADE", e.ade), ("FDE", e.fde), ("WDE", e.wde)] {
            let want = num(c, name);
            assert!((got - want).abs() <= 1e-6, "displacement case {i} {name}: {got} vs {want}");
        }
    }
}

#[test]
fn heatmaps_match() {
    let g = golden();
    let cases = g["hotspot"].as_array().expect("`hotspot` array");
    for (i, c) in cases.iter().enumerate() {
        for (field, pts, sigma) in
            [("pred_heatmap", "pred_points", PRED_SIGMA), ("gt_heatmap", "gt_points", 0.0)]
        {
            let mine = compute_heatmap(&points(c, pts), sigma);
            let want = map(c, field);
            let worst = (0..32)
                .flat_map(|r| (0..32).map(move |k| (r, k)))
                .map(|(r, k)| (mine[r][k] - want[r][k]).abs())
                .fold(0.0f32, f32::max);
            assert!(worst <= 1e-5, "hotspot case {i} {field}: max |Δ| = {worst}");
            assert_eq!(worst, 0.0, "hotspot case {i} {field}: expected bit-exact parity with OpenCV");
        }
    }
}

#[test]
fn hotspot_scores_match_from_points_and_from_golden_maps() {
    let g = golden();
    let cases = g["hotspot"].as_array().expect("`hotspot` array");
    assert_eq!(cases.len(), 12);
    for (i, c) in cases.iter().enumerate() {
        let from_points = hotspot_scores(
            &compute_heatmap(&points(c, "pred_points"), PRED_SIGMA),
            &compute_heatmap(&points(c, "gt_points"), 0.0),
            Jitter::Off,
        );
        let from_maps = hotspot_scores(&map(c, "pred_heatmap"), &map(c, "gt_heatmap"), Jitter::Off);
        for (how, s) in [("points", from_points), ("maps", from_maps)] {
            for (name, got) in [("SIM", s.sim), ("AUC_J", s.auc_j), ("NSS", s.nss)] {
                let want = num(c, name);
                assert!((got - want).abs() <= 1e-5, "hotspot case {i} {name} from {how}: {got} vs {want}");
            }
        }
    }
}
