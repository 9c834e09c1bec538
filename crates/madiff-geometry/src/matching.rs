//! Brute-force 2-nearest-neighbour matching of SIFT descriptors with Lowe's ratio test
//! (as the reference pipelines: BFMatcher L2, k = 2, ratio 0.7), optionally mutual.
//!
//! Distances are exact integer squared L2 over the byte descriptors. The inner loop is written
//! so that LLVM vectorises it (i16 differences, i32 multiply-add); on x86-64 a copy compiled for
//! AVX2 is chosen at run time.

use crate::sift::{Features, DESCRIPTOR_LEN};
use rayon::prelude::*;
use serde::{Deserialize, Serialize};

/// One correspondence: keypoint `query` of the query image, `train` of the train image.
#[derive(Clone, Copy, Debug, PartialEq, Serialize, Deserialize)]
pub struct Match {
    /// Index into the query features.
    pub query: usize,
    /// Index into the train features.
    pub train: usize,
    /// Euclidean descriptor distance.
    pub distance: f32,
}

/// Squared L2 distance of two descriptors widened to i16.
#[inline(always)]
fn dist2_generic(a: &[i16; DESCRIPTOR_LEN], b: &[i16; DESCRIPTOR_LEN]) -> i32 {
    let mut acc = 0i32;
    for k in 0..DESCRIPTOR_LEN {
        let d = (a[k] - b[k]) as i32;
        acc += d * d;
    }
    acc
}

/// For one query, the best and second-best (squared distance, train index) over `train`.
#[inline(always)]
fn best_two_generic(q: &[i16; DESCRIPTOR_LEN], train: &[[i16; DESCRIPTOR_LEN]]) -> (i32, usize, i32) {
    let (mut b1, mut i1, mut b2) = (i32::MAX, usize::MAX, i32::MAX);
    for (j, t) in train.iter().enumerate() {
        let d = dist2_generic(q, t);
        if d < b1 {
            b2 = b1;
            b1 = d;
            i1 = j;
        } else if d < b2 {
            b2 = d;
        }
    }
    (b1, i1, b2)
}

#[cfg(target_arch = "x86_64")]
#[target_feature(enable = "avx2")]
unsafe fn best_two_avx2(q: &[i16; DESCRIPTOR_LEN], train: &[[i16; DESCRIPTOR_LEN]]) -> (i32, usize, i32) {
    best_two_generic(q, train)
}

/// Best two neighbours, dispatching to the AVX2 build where the CPU has it.
fn best_two(q: &[i16; DESCRIPTOR_LEN], train: &[[i16; DESCRIPTOR_LEN]]) -> (i32, usize, i32) {
    #[cfg(target_arch = "x86_64")]
    {
        if std::is_x86_feature_detected!("avx2") {
            // SAFETY: the CPU supports AVX2 (checked just above).
            return unsafe { best_two_avx2(q, train) };
        }
    }
    best_two_generic(q, train)
}

/// Widens byte descriptors for the distance loop.
fn widen(f: &Features) -> Vec<[i16; DESCRIPTOR_LEN]> {
    f.descriptors
        .chunks_exact(DESCRIPTOR_LEN)
        .map(|d| {
            let mut o = [0i16; DESCRIPTOR_LEN];
            for (x, &y) in o.iter_mut().zip(d) {
                *x = y as i16;
            }
            o
        })
        .collect()
}

/// Nearest neighbour in `train` of every query, with Lowe's ratio test: kept if
/// `d1 < ratio * d2` (a query with a single train descriptor is kept, as OpenCV's knnMatch
/// returns one neighbour and the reference scripts then skip the pair; we keep it only if
/// `ratio >= 1`).
fn ratio_matches(
    query: &[[i16; DESCRIPTOR_LEN]],
    train: &[[i16; DESCRIPTOR_LEN]],
    ratio: f32,
) -> Vec<Option<(usize, f32)>> {
    query
        .par_iter()
        .with_min_len(16)
        .map(|q| {
            let (b1, i1, b2) = best_two(q, train);
            if i1 == usize::MAX {
                return None;
            }
            let (d1, d2) = ((b1 as f32).sqrt(), (b2 as f32).sqrt());
            if b2 == i32::MAX {
                return (ratio >= 1.0).then_some((i1, d1));
            }
            (d1 < ratio * d2).then_some((i1, d1))
        })
        .collect()
}

/// Matches `query` against `train`: 2-NN brute force, ratio test, and (if `mutual`) only pairs
/// that are also each other's nearest neighbour in the reverse direction.
pub fn match_features(query: &Features, train: &Features, ratio: f32, mutual: bool) -> Vec<Match> {
    if query.is_empty() || train.is_empty() {
        return Vec::new();
    }
    let (q, t) = (widen(query), widen(train));
    let fwd = ratio_matches(&q, &t, ratio);
    let back: Option<Vec<usize>> = mutual.then(|| t.par_iter().map(|d| best_two(d, &q).1).collect());
    fwd.iter()
        .enumerate()
        .filter_map(|(qi, m)| {
            let (ti, d) = (*m)?;
            if let Some(back) = &back {
                if back[ti] != qi {
                    return None;
                }
            }
            Some(Match { query: qi, train: ti, distance: d })
        })
        .collect()
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::sift::Keypoint;

    fn feats(descs: &[[u8; DESCRIPTOR_LEN]]) -> Features {
        let kp = Keypoint { x: 0.0, y: 0.0, size: 1.0, angle: 0.0, response: 1.0, octave: 0 };
        Features {
            keypoints: vec![kp; descs.len()],
            descriptors: descs.iter().flatten().copied().collect(),
            width: 10,
            height: 10,
        }
    }

    fn desc(seed: u8) -> [u8; DESCRIPTOR_LEN] {
        let mut d = [0u8; DESCRIPTOR_LEN];
        for (i, v) in d.iter_mut().enumerate() {
            *v = ((i as u32 * 37 + seed as u32 * 101) % 256) as u8;
        }
        d
    }

    #[test]
    fn distance_is_exact() {
        let a = [255i16; DESCRIPTOR_LEN];
        let b = [0i16; DESCRIPTOR_LEN];
        assert_eq!(best_two(&a, &[b]).0, 255 * 255 * 128);
        assert_eq!(best_two_generic(&a, &[b, a]), best_two(&a, &[b, a]));
    }

    #[test]
    fn ratio_and_mutual() {
        let train = feats(&[desc(1), desc(2), desc(3)]);
        let mut near1 = desc(1);
        near1[0] = near1[0].wrapping_add(3);
        let query = feats(&[near1, desc(2)]);
        let m = match_features(&query, &train, 0.7, false);
        assert_eq!(m.iter().map(|m| (m.query, m.train)).collect::<Vec<_>>(), vec![(0, 0), (1, 1)]);
        assert!((m[0].distance - 3.0).abs() < 1e-6);
        // Ambiguous query (two identical train descriptors) fails the ratio test.
        let amb = feats(&[desc(4), desc(4)]);
        assert!(match_features(&feats(&[desc(4)]), &amb, 0.7, false).is_empty());
        // Mutual: two queries near the same train point; only the closer survives.
        let mut near1b = desc(1);
        near1b[5] = near1b[5].wrapping_add(9);
        let q2 = feats(&[near1, near1b]);
        let t2 = feats(&[desc(1), desc(9)]);
        assert_eq!(match_features(&q2, &t2, 0.7, false).len(), 2);
        let mm = match_features(&q2, &t2, 0.7, true);
        assert_eq!(mm.len(), 1);
        assert_eq!(mm[0].query, 0);
        assert!(match_features(&Features::default(), &t2, 0.7, true).is_empty());
    }
}
