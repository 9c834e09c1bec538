//! Property tests: homographies recovered from exactly mapped points, chaining and
//! re-anchoring identities.

use madiff_geometry::homography::{apply, dlt, invert, mean_corner_error, mul, Homography};
use madiff_geometry::{chain_to_canvas, find_homography, reanchor, CanvasChoice, RansacParams};
use proptest::prelude::*;

/// A random plausible inter-frame homography: rotation, scale, shear, perspective, shift.
fn homography() -> impl Strategy<Value = Homography> {
    (-0.3f64..0.3, 0.7f64..1.4, -0.1f64..0.1, -2e-4f64..2e-4, -2e-4f64..2e-4, -60.0f64..60.0, -60.0f64..60.0)
        .prop_map(|(a, s, sh, px, py, tx, ty)| {
            [[s * a.cos(), -s * a.sin() + sh, tx], [s * a.sin(), s * a.cos(), ty], [px, py, 1.0]]
        })
}

fn points(n: usize) -> impl Strategy<Value = Vec<[f64; 2]>> {
    prop::collection::vec((0.0f64..640.0, 0.0f64..480.0).prop_map(|(x, y)| [x, y]), n)
}

proptest! {
    #![proptest_config(ProptestConfig::with_cases(64))]

    #[test]
    fn dlt_recovers_h_from_mapped_points(h in homography(), src in points(20)) {
        let dst: Vec<[f64; 2]> = src.iter().map(|&p| apply(&h, p).unwrap()).collect();
        let est = dlt(&src, &dst).unwrap();
        prop_assert!(mean_corner_error(&est, &h, 640.0, 480.0) < 1e-6);
    }

    #[test]
    fn ransac_recovers_h_despite_outliers(h in homography(), src in points(60), seed in 0u64..1000) {
        let mut dst: Vec<[f64; 2]> = src.iter().map(|&p| apply(&h, p).unwrap()).collect();
        // A quarter of the correspondences are gross outliers: moved 250-450 px away from
        // where H maps them (a fixed scatter could land one within the inlier threshold by
        // chance, and then the exact-recovery check below would test luck, not RANSAC).
        for (i, d) in dst.iter_mut().enumerate().filter(|(i, _)| i % 4 == 0) {
            *d = [d[0] + 200.0 + (i * 97 % 150) as f64, d[1] + 200.0 + (i * 61 % 150) as f64];
        }
        let p = RansacParams { seed, ..RansacParams::default() };
        let fit = find_homography(&src, &dst, &p).unwrap();
        prop_assert!(mean_corner_error(&fit.h, &h, 640.0, 480.0) < 1e-3, "{:?}", fit.h);
        prop_assert!(fit.n_inliers >= 45);
    }

    #[test]
    fn chaining_and_reanchoring_identities(pairs in prop::collection::vec(homography(), 1..8), start_frac in 0.0f64..1.0) {
        let f = pairs.len() + 1;
        let first = chain_to_canvas(&pairs, CanvasChoice::First);
        let last = chain_to_canvas(&pairs, CanvasChoice::Last);
        // M_k = M_{k-1} * H(k -> k-1), and the last canvas is the first re-anchored at F-1.
        for k in 1..f {
            prop_assert!(mean_corner_error(&first[k], &mul(&first[k - 1], &pairs[k - 1]), 640.0, 480.0) < 1e-6);
        }
        let re_last = reanchor(&first, f - 1).unwrap();
        prop_assert!(mean_corner_error(&re_last[0], &madiff_geometry::IDENTITY, 640.0, 480.0) < 1e-9);
        for k in 0..f {
            let expect = mul(&invert(&first[f - 1]).unwrap(), &first[k]);
            prop_assert!(mean_corner_error(&last[k], &expect, 640.0, 480.0) < 1e-5);
        }
        // Re-anchoring at s equals chaining the pairs after s from scratch.
        let s = ((f - 1) as f64 * start_frac) as usize;
        let re = reanchor(&first, s).unwrap();
        let direct = chain_to_canvas(&pairs[s..], CanvasChoice::First);
        prop_assert_eq!(re.len(), direct.len());
        for (a, b) in re.iter().zip(&direct) {
            prop_assert!(mean_corner_error(a, b, 640.0, 480.0) < 1e-5);
        }
    }
}
