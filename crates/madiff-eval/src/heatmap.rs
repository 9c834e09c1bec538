//! 32×32 hotspot heatmaps exactly as OCT / Diff-IP2D build them
//! (`hoi-forecast/evaluation/affordance_eval.py::compute_heatmap`).
//!
//! Steps: count points into a zero `float32` array indexed `[col, row]` with `col = int(x·32)`,
//! `row = int(y·32)` (truncation toward zero; an index in `[-32, -1]` wraps to the opposite
//! border like numpy's negative indexing; only an index outside `[-32, 31]` makes both indices
//! clamp to `[0, 31]`), blur with OpenCV's `GaussianBlur` (11×11, border reflect-101), divide by
//! the maximum when it is positive, and transpose to `[row][col]`.

/// Side length of the hotspot grid.
pub const GRID: usize = 32;

/// A hotspot heatmap, indexed `[row][col]` (after the peers' transpose), max-normalised.
pub type Heatmap = [[f32; GRID]; GRID];

/// Gaussian kernel size: `int(sqrt(32·32)/3) = 10`, bumped to the next odd number.
pub const KERNEL_SIZE: usize = 11;

/// The σ OCT uses for predicted hotspots.
pub const PRED_SIGMA: f64 = 3.0;

/// OpenCV's σ when it is given σ ≤ 0 for a kernel of `ksize` taps:
/// `0.3·((ksize − 1)/2 − 1) + 0.8` (`cv::getGaussianKernel`), 2.0 for `ksize = 11`. The peers
/// pass σ = 0 for ground-truth heatmaps.
pub fn opencv_default_sigma(ksize: usize) -> f64 {
    0.3 * ((ksize as f64 - 1.0) * 0.5 - 1.0) + 0.8
}

/// The σ the peers' ground-truth heatmaps use (OpenCV default for the 11-tap kernel).
pub fn gt_sigma() -> f64 {
    opencv_default_sigma(KERNEL_SIZE)
}

/// Normalised 1-D Gaussian kernel of `ksize` taps as `cv::getGaussianKernel` computes it
/// (taps `exp(−(i − (ksize−1)/2)² / (2σ²))`, divided by their sum; σ ≤ 0 means
/// [`opencv_default_sigma`]). Valid for `ksize > 7` or σ > 0 (OpenCV uses fixed tables for
/// small kernels with σ ≤ 0).
pub fn gaussian_kernel(ksize: usize, sigma: f64) -> Vec<f64> {
    let sigma = if sigma > 0.0 { sigma } else { opencv_default_sigma(ksize) };
    let centre = (ksize as f64 - 1.0) * 0.5;
    let scale = -0.5 / (sigma * sigma);
    let taps: Vec<f64> = (0..ksize)
        .map(|i| {
            let x = i as f64 - centre;
            (scale * x * x).exp()
        })
        .collect();
    let sum: f64 = taps.iter().sum();
    taps.into_iter().map(|t| t / sum).collect()
}

/// OpenCV's default border `BORDER_REFLECT_101` (`gfedcb|abcdefgh|gfedcba`) for an index that
/// may lie up to `n − 1` outside `[0, n)`.
fn reflect101(i: isize, n: usize) -> usize {
    let n = n as isize;
    if n == 1 {
        return 0;
    }
    let mut i = i;
    while i < 0 || i >= n {
        i = if i < 0 { -i } else { 2 * (n - 1) - i };
    }
    i as usize
}

/// Separable blur of a square grid with `kernel` (f32 taps) on both axes, border reflect-101,
/// in f32 with the arithmetic of OpenCV's float path: the row pass (along the inner index) sums
/// the taps left to right with fused multiply-adds (`RowVec_32f`), the column pass starts from
/// the centre tap and adds each symmetric pair `k_d·(x_{−d} + x_{+d})` with fused
/// multiply-adds (`SymmColumnVec_32f`). This order reproduces the golden heatmaps bit for bit,
/// which matters because AUC-Judd is sensitive to ties.
fn blur(grid: &[[f32; GRID]; GRID], kernel: &[f32]) -> [[f32; GRID]; GRID] {
    let r = kernel.len() / 2;
    let at = |i: usize, d: isize| reflect101(i as isize + d, GRID);
    let mut rows = [[0.0f32; GRID]; GRID];
    for (i, line) in grid.iter().enumerate() {
        for j in 0..GRID {
            rows[i][j] = kernel
                .iter()
                .enumerate()
                .fold(0.0f32, |s, (k, &w)| w.mul_add(line[at(j, k as isize - r as isize)], s));
        }
    }
    let mut out = [[0.0f32; GRID]; GRID];
    for i in 0..GRID {
        for j in 0..GRID {
            let mut s = kernel[r] * rows[i][j];
            for d in 1..=r {
                let pair = rows[at(i, -(d as isize))][j] + rows[at(i, d as isize)][j];
                s = kernel[r + d].mul_add(pair, s);
            }
            out[i][j] = s;
        }
    }
    out
}

/// The grid cell a normalised point is counted in, with the peers' indexing quirks: `int()`
/// truncation, numpy's negative-index wrap for indices in `[-32, -1]`, and a clamp of both
/// indices to `[0, 31]` only when one of them raises numpy's index error (≥ 32 or < −32).
/// Returns `(col, row)`.
pub fn grid_cell(point: [f64; 2]) -> (usize, usize) {
    let n = GRID as f64;
    // `as i64` truncates toward zero like Python's int(); saturates for huge values.
    let col = (point[0] * n) as i64;
    let row = (point[1] * n) as i64;
    let g = GRID as i64;
    let in_numpy_range = |i: i64| (-g..g).contains(&i);
    if in_numpy_range(col) && in_numpy_range(row) {
        (col.rem_euclid(g) as usize, row.rem_euclid(g) as usize)
    } else {
        (col.clamp(0, g - 1) as usize, row.clamp(0, g - 1) as usize)
    }
}

/// A hotspot heatmap of `points` (normalised `[x, y]`) blurred with σ (`compute_heatmap`):
/// use [`PRED_SIGMA`] for predictions and `0.0` (OpenCV default, [`gt_sigma`]) for ground truth.
/// Non-finite points are the caller's to reject; here they land in cell (0, 0) after the clamp.
pub fn compute_heatmap(points: &[[f64; 2]], sigma: f64) -> Heatmap {
    // counts[col][row], as the peers index their array.
    let mut counts = [[0.0f32; GRID]; GRID];
    for p in points {
        let (col, row) = grid_cell(*p);
        counts[col][row] += 1.0;
    }
    // OpenCV casts its double-precision taps to the float kernel of a float image.
    let kernel: Vec<f32> = gaussian_kernel(KERNEL_SIZE, sigma).iter().map(|&k| k as f32).collect();
    let blurred = blur(&counts, &kernel);
    let max = blurred.iter().flatten().copied().fold(0.0f32, f32::max);
    let mut out = [[0.0f32; GRID]; GRID];
    for (col, line) in blurred.iter().enumerate() {
        for (row, &v) in line.iter().enumerate() {
            out[row][col] = if max > 0.0 { v / max } else { v };
        }
    }
    out
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn default_sigma_for_eleven_taps_is_two() {
        assert!((gt_sigma() - 2.0).abs() < 1e-12);
    }

    #[test]
    fn kernel_is_normalised_and_symmetric() {
        let k = gaussian_kernel(11, 3.0);
        assert!((k.iter().sum::<f64>() - 1.0).abs() < 1e-12);
        for i in 0..11 {
            assert!((k[i] - k[10 - i]).abs() < 1e-15);
        }
    }

    #[test]
    fn reflect101_mirrors_without_repeating_the_edge() {
        assert_eq!(reflect101(-1, 32), 1);
        assert_eq!(reflect101(-5, 32), 5);
        assert_eq!(reflect101(32, 32), 30);
        assert_eq!(reflect101(36, 32), 26);
    }

    #[test]
    fn grid_cell_quirks() {
        // Truncation toward zero: -0.01·32 = -0.32 → 0, not -1.
        assert_eq!(grid_cell([-0.01, 0.5]), (0, 16));
        // Index -3 wraps to 29 (numpy negative indexing).
        assert_eq!(grid_cell([-0.1, 0.5]), (29, 16));
        // One index out of range: both clamp, so the wrapping column clamps to 0 too.
        assert_eq!(grid_cell([-0.1, 1.02]), (0, 31));
        assert_eq!(grid_cell([1.0, 0.0]), (31, 0));
        assert_eq!(grid_cell([-1.5, 0.2]), (0, 6));
    }

    #[test]
    fn single_point_heatmap_peaks_at_its_cell_transposed() {
        let h = compute_heatmap(&[[0.5, 0.8]], PRED_SIGMA);
        // x = 0.5 → col 16, y = 0.8 → row 25; indexed [row][col].
        assert_eq!(h[25][16], 1.0);
        assert!(h[16][25] < 1e-3);
    }

    #[test]
    fn reflect_border_folds_mass_back_inside() {
        // A point in col 3: col 0 sees it at offset +3 and, through reflect-101 (index -3 reads
        // col 3), at offset -3 as well, so the border cell outweighs the point's own cell.
        let h = compute_heatmap(&[[0.1, 0.5]], PRED_SIGMA);
        assert_eq!(h[16][0], 1.0);
        assert!(h[16][3] < 0.9);
    }

    #[test]
    fn empty_heatmap_is_zero() {
        let h = compute_heatmap(&[], 0.0);
        assert!(h.iter().flatten().all(|&v| v == 0.0));
    }
}
