//! 3x3 homographies: the normalised DLT (Hartley & Zisserman, *Multiple View Geometry*, 2nd ed.,
//! Alg. 4.2), degeneracy tests of minimal samples and the mean corner error. The type and its
//! basic maths (product, inverse, point mapping, normalisation) are `madiff_linalg::homography`'s,
//! re-exported here (`compose` as `mul`).

pub use madiff_linalg::homography::{
    apply, compose as mul, det, invert, scale_to_unit_corner, Homography, IDENTITY,
};

/// Mean distance between the images of the four corners of a `w x h` image under `a` and
/// `b` (the "mean corner error" of the accuracy targets); infinite if a corner maps to infinity.
pub fn mean_corner_error(a: &Homography, b: &Homography, w: f64, h: f64) -> f64 {
    let corners = [[0.0, 0.0], [w, 0.0], [w, h], [0.0, h]];
    let mut sum = 0.0;
    for c in corners {
        match (apply(a, c), apply(b, c)) {
            (Some(p), Some(q)) => sum += ((p[0] - q[0]).powi(2) + (p[1] - q[1]).powi(2)).sqrt(),
            _ => return f64::INFINITY,
        }
    }
    sum / 4.0
}

/// Similarity transform that moves the centroid of `pts` to the origin and makes the mean
/// distance from it sqrt(2) (H&Z §4.4.4).
pub fn normalizing_transform(pts: &[[f64; 2]]) -> Homography {
    let n = pts.len().max(1) as f64;
    let (cx, cy) = pts.iter().fold((0.0, 0.0), |(a, b), p| (a + p[0], b + p[1]));
    let (cx, cy) = (cx / n, cy / n);
    let mean_d = pts.iter().map(|p| ((p[0] - cx).powi(2) + (p[1] - cy).powi(2)).sqrt()).sum::<f64>() / n;
    let s = if mean_d > 1e-12 { std::f64::consts::SQRT_2 / mean_d } else { 1.0 };
    [[s, 0.0, -s * cx], [0.0, s, -s * cy], [0.0, 0.0, 1.0]]
}

/// Eigen-decomposition of a symmetric matrix by cyclic Jacobi rotations; returns the
/// eigenvector of the smallest eigenvalue.
fn smallest_eigenvector<const N: usize>(mut a: [[f64; N]; N]) -> [f64; N] {
    let mut v = [[0.0; N]; N];
    for (i, row) in v.iter_mut().enumerate() {
        row[i] = 1.0;
    }
    for _sweep in 0..60 {
        let off: f64 = (0..N)
            .flat_map(|i| (0..N).filter(move |&j| j != i).map(move |j| (i, j)))
            .map(|(i, j)| a[i][j] * a[i][j])
            .sum();
        let diag: f64 = (0..N).map(|i| a[i][i] * a[i][i]).sum();
        if off <= 1e-30 * diag.max(1e-300) {
            break;
        }
        for p in 0..N {
            for q in p + 1..N {
                if a[p][q].abs() < 1e-300 {
                    continue;
                }
                let theta = (a[q][q] - a[p][p]) / (2.0 * a[p][q]);
                let t = theta.signum() / (theta.abs() + (theta * theta + 1.0).sqrt());
                let t = if theta == 0.0 { 1.0 } else { t };
                let c = 1.0 / (t * t + 1.0).sqrt();
                let s = t * c;
                for k in 0..N {
                    let (akp, akq) = (a[k][p], a[k][q]);
                    a[k][p] = c * akp - s * akq;
                    a[k][q] = s * akp + c * akq;
                }
                for k in 0..N {
                    let (apk, aqk) = (a[p][k], a[q][k]);
                    a[p][k] = c * apk - s * aqk;
                    a[q][k] = s * apk + c * aqk;
                }
                for row in v.iter_mut() {
                    let (vkp, vkq) = (row[p], row[q]);
                    row[p] = c * vkp - s * vkq;
                    row[q] = s * vkp + c * vkq;
                }
            }
        }
    }
    let k = (0..N)
        .min_by(|&i, &j| a[i][i].partial_cmp(&a[j][j]).unwrap_or(std::cmp::Ordering::Equal))
        .unwrap_or(0);
    let mut e = [0.0; N];
    for (i, x) in e.iter_mut().enumerate() {
        *x = v[i][k];
    }
    e
}

/// Normalised DLT: the homography `H` with `dst ~ H src` minimising the algebraic error over
/// all correspondences (>= 4); `None` for fewer points, non-finite input or a singular result.
/// The result is scaled so that `H[2][2] == 1` where possible.
pub fn dlt(src: &[[f64; 2]], dst: &[[f64; 2]]) -> Option<Homography> {
    if src.len() < 4
        || src.len() != dst.len()
        || src.iter().chain(dst).any(|p| !p[0].is_finite() || !p[1].is_finite())
    {
        return None;
    }
    let (ts, td) = (normalizing_transform(src), normalizing_transform(dst));
    // Accumulate A^T A directly (9x9), two rows of A per correspondence.
    let mut ata = [[0.0f64; 9]; 9];
    for (s, d) in src.iter().zip(dst) {
        let (x, y) = (ts[0][0] * s[0] + ts[0][2], ts[1][1] * s[1] + ts[1][2]);
        let (u, v) = (td[0][0] * d[0] + td[0][2], td[1][1] * d[1] + td[1][2]);
        let r1 = [x, y, 1.0, 0.0, 0.0, 0.0, -u * x, -u * y, -u];
        let r2 = [0.0, 0.0, 0.0, x, y, 1.0, -v * x, -v * y, -v];
        for i in 0..9 {
            for j in i..9 {
                ata[i][j] += r1[i] * r1[j] + r2[i] * r2[j];
            }
        }
    }
    for i in 0..9 {
        for j in 0..i {
            ata[i][j] = ata[j][i];
        }
    }
    let h = smallest_eigenvector(ata);
    let hn = [[h[0], h[1], h[2]], [h[3], h[4], h[5]], [h[6], h[7], h[8]]];
    // Denormalise: H = Td^-1 Hn Ts.
    let h = mul(&invert(&td)?, &mul(&hn, &ts));
    invert(&h)?;
    Some(scale_to_unit_corner(&h))
}

/// Signed doubled area of the triangle `a, b, c`.
fn cross(a: [f64; 2], b: [f64; 2], c: [f64; 2]) -> f64 {
    (b[0] - a[0]) * (c[1] - a[1]) - (b[1] - a[1]) * (c[0] - a[0])
}

/// True if any three of the four points are (nearly) collinear: the doubled triangle area is
/// below `eps` times the squared longest side.
pub fn has_collinear_triple(p: &[[f64; 2]; 4]) -> bool {
    const EPS: f64 = 1e-4;
    for (i, j, k) in [(0, 1, 2), (0, 1, 3), (0, 2, 3), (1, 2, 3)] {
        let (a, b, c) = (p[i], p[j], p[k]);
        let side = |u: [f64; 2], v: [f64; 2]| (u[0] - v[0]).powi(2) + (u[1] - v[1]).powi(2);
        let longest = side(a, b).max(side(b, c)).max(side(a, c));
        if cross(a, b, c).abs() <= EPS * longest.max(1e-12) {
            return true;
        }
    }
    false
}

/// True if the two quadruples have a consistent orientation for every triple (a homography of
/// a plane seen from the front cannot flip a triangle's orientation only for some triples;
/// OpenCV's `HomographyEstimatorCallback::checkSubset` rejects such samples).
pub fn orientation_consistent(s: &[[f64; 2]; 4], d: &[[f64; 2]; 4]) -> bool {
    let triples = [(0, 1, 2), (0, 1, 3), (0, 2, 3), (1, 2, 3)];
    let signs: Vec<bool> = triples
        .iter()
        .map(|&(i, j, k)| (cross(s[i], s[j], s[k]) > 0.0) == (cross(d[i], d[j], d[k]) > 0.0))
        .collect();
    signs.iter().all(|&b| b) || signs.iter().all(|&b| !b)
}

#[cfg(test)]
mod tests {
    use super::*;

    const H: Homography = [[0.9, -0.2, 30.0], [0.15, 1.1, -12.0], [2e-4, -1e-4, 1.0]];

    #[test]
    fn inverse_and_product() {
        let i = invert(&H).unwrap();
        let p = mul(&H, &i);
        for (r, row) in p.iter().enumerate() {
            for (c, v) in row.iter().enumerate() {
                assert!((v - if r == c { 1.0 } else { 0.0 }).abs() < 1e-12);
            }
        }
        assert!(invert(&[[1.0, 2.0, 3.0], [2.0, 4.0, 6.0], [0.0, 0.0, 1.0]]).is_none());
    }

    #[test]
    fn dlt_recovers_exact_homography() {
        let src: Vec<[f64; 2]> = (0..12).map(|i| [(i * 37 % 300) as f64, (i * 91 % 200) as f64]).collect();
        let dst: Vec<[f64; 2]> = src.iter().map(|&p| apply(&H, p).unwrap()).collect();
        let h = dlt(&src, &dst).unwrap();
        assert!(mean_corner_error(&h, &H, 300.0, 200.0) < 1e-8);
        let quad = [[10.0, 20.0], [290.0, 15.0], [280.0, 190.0], [5.0, 170.0]];
        let qd: Vec<[f64; 2]> = quad.iter().map(|&p| apply(&H, p).unwrap()).collect();
        let h4 = dlt(&quad, &qd).unwrap();
        assert!(mean_corner_error(&h4, &H, 300.0, 200.0) < 1e-6);
        assert!(dlt(&src[..3], &dst[..3]).is_none());
    }

    #[test]
    fn degeneracy_checks() {
        assert!(has_collinear_triple(&[[0.0, 0.0], [1.0, 1.0], [2.0, 2.0], [0.0, 5.0]]));
        let sq = [[0.0, 0.0], [10.0, 0.0], [10.0, 10.0], [0.0, 10.0]];
        assert!(!has_collinear_triple(&sq));
        assert!(orientation_consistent(&sq, &sq));
        let mirrored = [[0.0, 0.0], [10.0, 0.0], [0.0, 10.0], [10.0, 10.0]];
        assert!(!orientation_consistent(&sq, &mirrored));
    }
}
