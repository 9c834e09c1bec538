//! Composition of pair homographies into frame → canvas stacks, and re-anchoring of a stack at
//! a window start.
//!
//! Matrices are multiplied as the reference code does (plain products, no rescaling), so the
//! stored values match what the official loaders read.

use crate::error::{GeometryError, Result};
use crate::homography::{invert, mul, Homography, IDENTITY};
use serde::{Deserialize, Serialize};

/// Which frame is the canvas the stack maps into.
#[derive(Clone, Copy, Debug, PartialEq, Eq, Serialize, Deserialize)]
#[serde(rename_all = "snake_case")]
pub enum CanvasChoice {
    /// Frame 0 (EgoPAT3D-DT, H2O-PT, the MADiff release, Diff-IP2D's run-time homographies).
    First,
    /// The last frame (the EK55/EK100/EGTEA protocol's last observed frame).
    Last,
}

/// Chains pair homographies into one matrix per frame. `pairs[k - 1]` is H(k → k−1), mapping
/// frame k's pixels into frame k−1 (`F − 1` pairs for `F` frames). Returns `F` matrices, each
/// mapping its frame into the canvas:
/// * `First`: `M_0 = I`, `M_k = M_{k−1} · H(k → k−1)`;
/// * `Last`: `M_{F−1} = I`, `M_k = M_{k+1} · H(k+1 → k)^−1` (a singular pair, which
///   [`crate::estimate_pair`] never returns, is replaced by the identity).
pub fn chain_to_canvas(pairs: &[Homography], canvas: CanvasChoice) -> Vec<Homography> {
    let f = pairs.len() + 1;
    let mut out = vec![IDENTITY; f];
    match canvas {
        CanvasChoice::First => {
            for k in 1..f {
                out[k] = mul(&out[k - 1], &pairs[k - 1]);
            }
        }
        CanvasChoice::Last => {
            for k in (0..f - 1).rev() {
                let inv = invert(&pairs[k]).unwrap_or(IDENTITY);
                out[k] = mul(&out[k + 1], &inv);
            }
        }
    }
    out
}

/// Re-anchors a per-video stack (each matrix maps its frame into a common canvas) at window
/// start `start`: element `j` of the result is `inverse(H_start) · H_{start+j}`, mapping frame
/// `start + j` into frame `start` (as the MADiff H2O loader does). Covers
/// frames `start..stack.len()`; slice the result for a window.
pub fn reanchor(stack: &[Homography], start: usize) -> Result<Vec<Homography>> {
    let base = stack.get(start).ok_or_else(|| GeometryError::BadParam {
        name: "start",
        message: format!("window start {start} is past the stack's {} frames", stack.len()),
    })?;
    let inv = invert(base).ok_or_else(|| GeometryError::BadParam {
        name: "start",
        message: format!("the matrix of frame {start} is singular"),
    })?;
    Ok(stack[start..].iter().map(|h| mul(&inv, h)).collect())
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::homography::{apply, mean_corner_error};

    fn pairs() -> Vec<Homography> {
        vec![
            [[1.0, 0.01, 3.0], [-0.02, 1.0, 1.0], [1e-5, 0.0, 1.0]],
            [[0.98, 0.0, -2.0], [0.0, 1.01, 4.0], [0.0, 2e-5, 1.0]],
            [[1.02, -0.03, 0.5], [0.03, 1.0, -1.5], [-1e-5, 1e-5, 1.0]],
        ]
    }

    #[test]
    fn first_and_last_canvas() {
        let p = pairs();
        let first = chain_to_canvas(&p, CanvasChoice::First);
        assert_eq!(first.len(), 4);
        assert_eq!(first[0], IDENTITY);
        // A point of frame 3 mapped pair by pair equals the chained map.
        let pt = [100.0, 50.0];
        let step = apply(&p[0], apply(&p[1], apply(&p[2], pt).unwrap()).unwrap()).unwrap();
        let chained = apply(&first[3], pt).unwrap();
        assert!((step[0] - chained[0]).abs() < 1e-9 && (step[1] - chained[1]).abs() < 1e-9);
        let last = chain_to_canvas(&p, CanvasChoice::Last);
        assert_eq!(last[3], IDENTITY);
        // Last-canvas matrices are the first-canvas ones re-based at the last frame.
        let inv3 = invert(&first[3]).unwrap();
        for k in 0..4 {
            assert!(mean_corner_error(&last[k], &mul(&inv3, &first[k]), 456.0, 256.0) < 1e-9);
        }
        assert_eq!(chain_to_canvas(&[], CanvasChoice::Last), vec![IDENTITY]);
    }

    #[test]
    fn reanchor_errors() {
        let s = chain_to_canvas(&pairs(), CanvasChoice::First);
        assert!(reanchor(&s, 4).is_err());
        assert!(reanchor(&[[[0.0; 3]; 3]], 0).is_err());
        let r = reanchor(&s, 1).unwrap();
        assert_eq!(r.len(), 3);
    }
}
