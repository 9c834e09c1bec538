//! Plane homographies: the one [`Homography`] type of the workspace and its maths.
//!
//! A homography is a row-major 3×3 matrix `H` mapping a pixel `(x, y)` to
//! `(H·[x, y, 1]ᵀ)` divided by its third coordinate. `compose(a, b)` is the matrix product
//! `a·b`: it applies `b` first, then `a`. A stack of frame → canvas homographies (the motion
//! files of the benchmarks) holds one such matrix per frame, usually normalised to `H[2][2] = 1`.
//!
//! Every function here is the reference: the geometry crate's estimator, the synthetic world and
//! the dataset adapters all call these, so one singularity rule ([`invert`]) and one rule for
//! points at infinity ([`apply`]) hold across the workspace.

/// A 3×3 matrix, row-major; as a homography it maps `[x, y, 1]ᵀ` and divides by the third
/// coordinate.
pub type Homography = [[f64; 3]; 3];

/// The identity homography.
pub const IDENTITY: Homography = [[1.0, 0.0, 0.0], [0.0, 1.0, 0.0], [0.0, 0.0, 1.0]];

/// Relative threshold of [`invert`]: a matrix is singular when `|det| ≤ SINGULAR_REL · s³`, with
/// `s` its largest absolute entry (so the test does not depend on the matrix's scale, which a
/// homography does not have).
pub const SINGULAR_REL: f64 = 1e-12;

/// Smallest `|w|` (third homogeneous coordinate) that [`apply`] still divides by.
pub const MIN_W: f64 = 1e-12;

/// The product `a·b`: the homography that applies `b`, then `a`.
pub fn compose(a: &Homography, b: &Homography) -> Homography {
    let mut m = [[0.0; 3]; 3];
    for (i, row) in m.iter_mut().enumerate() {
        for (j, v) in row.iter_mut().enumerate() {
            *v = (0..3).map(|k| a[i][k] * b[k][j]).sum();
        }
    }
    m
}

/// The determinant.
pub fn det(m: &Homography) -> f64 {
    m[0][0] * (m[1][1] * m[2][2] - m[1][2] * m[2][1]) - m[0][1] * (m[1][0] * m[2][2] - m[1][2] * m[2][0])
        + m[0][2] * (m[1][0] * m[2][1] - m[1][1] * m[2][0])
}

/// The inverse, by the adjugate over the determinant; `None` when `m` is singular relative to
/// its scale (`|det| ≤ SINGULAR_REL · max|mᵢⱼ|³`), all zero, or not finite.
///
/// The result is not normalised: `compose(m, invert(m))` is the identity up to rounding. Apply
/// [`scale_to_unit_corner`] for `H[2][2] = 1`.
pub fn invert(m: &Homography) -> Option<Homography> {
    let d = det(m);
    let scale = m.iter().flatten().fold(0.0f64, |a, v| a.max(v.abs()));
    if !d.is_finite() || scale == 0.0 || d.abs() <= SINGULAR_REL * scale.powi(3) {
        return None;
    }
    // Cofactor (i, j) in cyclic form, which carries the sign.
    let c = |i: usize, j: usize| {
        let (r0, r1) = ((i + 1) % 3, (i + 2) % 3);
        let (c0, c1) = ((j + 1) % 3, (j + 2) % 3);
        m[r0][c0] * m[r1][c1] - m[r0][c1] * m[r1][c0]
    };
    let mut inv = [[0.0; 3]; 3];
    for (i, row) in inv.iter_mut().enumerate() {
        for (j, v) in row.iter_mut().enumerate() {
            *v = c(j, i) / d; // adjugate = transposed cofactors
        }
    }
    Some(inv)
}

/// `m` scaled so that `m[2][2] == 1` (OpenCV's convention for `findHomography` results and the
/// convention of the benchmarks' motion files); returned unchanged when `|m[2][2]| < 1e-15`.
pub fn scale_to_unit_corner(m: &Homography) -> Homography {
    let s = m[2][2];
    if s.abs() < 1e-15 {
        return *m;
    }
    let mut o = *m;
    o.iter_mut().flatten().for_each(|v| *v /= s);
    o
}

/// Maps the point `p = (x, y)`; `None` when its third homogeneous coordinate `w` is not finite
/// or `|w| < MIN_W` (the point maps to infinity). `w` may be negative (a point behind the camera
/// of a plane-to-image map); callers that care test it themselves.
pub fn apply(h: &Homography, p: [f64; 2]) -> Option<[f64; 2]> {
    let w = h[2][0] * p[0] + h[2][1] * p[1] + h[2][2];
    if w.abs() < MIN_W || !w.is_finite() {
        return None;
    }
    Some([(h[0][0] * p[0] + h[0][1] * p[1] + h[0][2]) / w, (h[1][0] * p[0] + h[1][1] * p[1] + h[1][2]) / w])
}

#[cfg(test)]
mod tests {
    use super::*;
    use proptest::prelude::*;

    const H: Homography = [[0.9, -0.2, 30.0], [0.15, 1.1, -12.0], [2e-4, -1e-4, 1.0]];

    fn near_identity(m: &Homography, tol: f64) -> bool {
        m.iter()
            .enumerate()
            .all(|(i, r)| r.iter().enumerate().all(|(j, v)| (v - (i == j) as u8 as f64).abs() < tol))
    }

    #[test]
    fn inverse_product_and_identity() {
        assert!(near_identity(&compose(&H, &invert(&H).unwrap()), 1e-12));
        assert!(near_identity(&compose(&invert(&H).unwrap(), &H), 1e-12));
        assert_eq!(invert(&IDENTITY), Some(IDENTITY));
        assert_eq!(compose(&IDENTITY, &H), H);
        assert_eq!(compose(&H, &IDENTITY), H);
    }

    #[test]
    fn singular_zero_and_non_finite_matrices_have_no_inverse() {
        assert!(invert(&[[1.0, 2.0, 3.0], [2.0, 4.0, 6.0], [0.0, 0.0, 1.0]]).is_none());
        assert!(invert(&[[0.0; 3]; 3]).is_none());
        let mut nan = H;
        nan[1][2] = f64::NAN;
        assert!(invert(&nan).is_none());
        let mut inf = H;
        inf[0][0] = f64::INFINITY;
        assert!(invert(&inf).is_none());
    }

    #[test]
    fn the_singularity_test_ignores_scale() {
        let tiny = H.map(|r| r.map(|v| v * 1e-30));
        let huge = H.map(|r| r.map(|v| v * 1e30));
        assert!(invert(&tiny).is_some() && invert(&huge).is_some());
        assert!(near_identity(&compose(&tiny, &invert(&tiny).unwrap()), 1e-12));
    }

    #[test]
    fn apply_divides_by_w_and_refuses_infinity() {
        let s = [[2.0, 0.0, 1.0], [0.0, 2.0, -1.0], [0.0, 0.0, 2.0]];
        assert_eq!(apply(&s, [3.0, 4.0]), Some([3.5, 3.5]));
        let horizon = [[1.0, 0.0, 0.0], [0.0, 1.0, 0.0], [1.0, 0.0, 0.0]];
        assert_eq!(apply(&horizon, [0.0, 5.0]), None);
        assert_eq!(apply(&H, [f64::NAN, 0.0]), None);
        assert_eq!(apply(&IDENTITY, [7.0, -2.0]), Some([7.0, -2.0]));
    }

    #[test]
    fn scaling_sets_the_corner_to_one_and_keeps_the_map() {
        let m = H.map(|r| r.map(|v| v * -3.5));
        let n = scale_to_unit_corner(&m);
        assert_eq!(n[2][2], 1.0);
        let (a, b) = (apply(&m, [10.0, 20.0]).unwrap(), apply(&n, [10.0, 20.0]).unwrap());
        assert!((a[0] - b[0]).abs() < 1e-12 && (a[1] - b[1]).abs() < 1e-12);
        let affine_at_infinity = [[1.0, 0.0, 0.0], [0.0, 1.0, 0.0], [0.0, 1.0, 0.0]];
        assert_eq!(scale_to_unit_corner(&affine_at_infinity), affine_at_infinity);
    }

    /// A well-conditioned homography: a perturbed similarity with a mild perspective part.
    fn homography() -> impl Strategy<Value = Homography> {
        (0.5f64..2.0, -1.0f64..1.0, -50.0f64..50.0, -50.0f64..50.0, proptest::array::uniform4(-0.1f64..0.1))
            .prop_map(|(s, a, tx, ty, e)| {
                let (sn, cs) = a.sin_cos();
                [[s * cs + e[0], -s * sn, tx], [s * sn, s * cs + e[1], ty], [e[2] * 1e-3, e[3] * 1e-3, 1.0]]
            })
    }

    proptest! {
        #[test]
        fn inverting_undoes_apply(h in homography(), x in -200.0f64..200.0, y in -200.0f64..200.0) {
            let q = apply(&h, [x, y]).unwrap();
            let back = apply(&invert(&h).unwrap(), q).unwrap();
            prop_assert!((back[0] - x).abs() < 1e-8 && (back[1] - y).abs() < 1e-8, "{back:?} vs {x} {y}");
        }

        #[test]
        fn compose_is_apply_after_apply(a in homography(), b in homography(), x in -100.0f64..100.0, y in -100.0f64..100.0) {
            let once = apply(&compose(&a, &b), [x, y]).unwrap();
            let twice = apply(&a, apply(&b, [x, y]).unwrap()).unwrap();
            prop_assert!((once[0] - twice[0]).abs() < 1e-8 && (once[1] - twice[1]).abs() < 1e-8);
        }

        #[test]
        fn inverse_of_a_composition(a in homography(), b in homography()) {
            let lhs = scale_to_unit_corner(&invert(&compose(&a, &b)).unwrap());
            let rhs = scale_to_unit_corner(&compose(&invert(&b).unwrap(), &invert(&a).unwrap()));
            for (u, v) in lhs.iter().flatten().zip(rhs.iter().flatten()) {
                prop_assert!((u - v).abs() < 1e-9 * (1.0 + u.abs()));
            }
        }

        #[test]
        fn scaling_to_the_unit_corner_is_idempotent_and_scale_free(h in homography(), k in 0.01f64..100.0) {
            let n = scale_to_unit_corner(&h);
            prop_assert_eq!(scale_to_unit_corner(&n), n);
            let scaled = scale_to_unit_corner(&h.map(|r| r.map(|v| v * k)));
            for (u, v) in scaled.iter().flatten().zip(n.iter().flatten()) {
                prop_assert!((u - v).abs() < 1e-12 * (1.0 + u.abs()));
            }
        }
    }
}
