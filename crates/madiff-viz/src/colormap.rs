//! A perceptual colour map (an approximation of Google's "turbo") for heatmaps.

/// Stops of the map: value, RGB.
const STOPS: [(f32, [f32; 3]); 6] = [
    (0.0, [48.0, 18.0, 59.0]),
    (0.2, [65.0, 125.0, 245.0]),
    (0.4, [30.0, 220.0, 190.0]),
    (0.6, [160.0, 250.0, 60.0]),
    (0.8, [250.0, 170.0, 40.0]),
    (1.0, [190.0, 20.0, 5.0]),
];

/// The colour of `v` (clamped to `[0, 1]`; NaN maps to 0).
pub fn turbo(v: f32) -> [u8; 3] {
    let v = if v.is_nan() { 0.0 } else { v.clamp(0.0, 1.0) };
    for w in STOPS.windows(2) {
        let (a, ca) = w[0];
        let (b, cb) = w[1];
        if v <= b {
            let t = (v - a) / (b - a);
            return [0, 1, 2].map(|i| (ca[i] + t * (cb[i] - ca[i])).round() as u8);
        }
    }
    STOPS[STOPS.len() - 1].1.map(|c| c as u8)
}

/// Bilinear sample of a 32×32 `[row][col]` map at normalised `(x, y)`, cell centres at
/// `(i + 0.5)/32`, clamped at the borders.
pub fn sample_grid(map: &[[f32; 32]; 32], x: f32, y: f32) -> f32 {
    let gx = (x * 32.0 - 0.5).clamp(0.0, 31.0);
    let gy = (y * 32.0 - 0.5).clamp(0.0, 31.0);
    let (c0, r0) = (gx.floor() as usize, gy.floor() as usize);
    let (c1, r1) = ((c0 + 1).min(31), (r0 + 1).min(31));
    let (tx, ty) = (gx - c0 as f32, gy - r0 as f32);
    let top = map[r0][c0] * (1.0 - tx) + map[r0][c1] * tx;
    let bottom = map[r1][c0] * (1.0 - tx) + map[r1][c1] * tx;
    top * (1.0 - ty) + bottom * ty
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn ends_of_the_map() {
        assert_eq!(turbo(0.0), [48, 18, 59]);
        assert_eq!(turbo(1.0), [190, 20, 5]);
        assert_eq!(turbo(f32::NAN), turbo(0.0));
    }

    #[test]
    fn grid_sample_hits_cell_centres() {
        let mut m = [[0.0f32; 32]; 32];
        m[4][7] = 1.0;
        assert!((sample_grid(&m, 7.5 / 32.0, 4.5 / 32.0) - 1.0).abs() < 1e-6);
        assert!(sample_grid(&m, 0.9, 0.9).abs() < 1e-6);
    }
}
