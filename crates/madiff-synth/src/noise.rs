//! Deterministic lattice value noise and fractal sums of it (procedural texture building block).

/// A 64-bit mix of three integers (SplitMix64 finaliser), the lattice hash.
pub fn hash3(a: i64, b: i64, seed: u64) -> u64 {
    let mut z = seed
        ^ (a as u64).wrapping_mul(0x9E37_79B9_7F4A_7C15)
        ^ (b as u64).wrapping_mul(0xC2B2_AE3D_27D4_EB4F);
    z = (z ^ (z >> 30)).wrapping_mul(0xBF58_476D_1CE4_E5B9);
    z = (z ^ (z >> 27)).wrapping_mul(0x94D0_49BB_1331_11EB);
    z ^ (z >> 31)
}

/// Uniform value in `[0, 1)` at lattice point `(a, b)`.
pub fn lattice(a: i64, b: i64, seed: u64) -> f32 {
    (hash3(a, b, seed) >> 40) as f32 / (1u64 << 24) as f32
}

fn quintic(t: f32) -> f32 {
    t * t * t * (t * (t * 6.0 - 15.0) + 10.0)
}

/// Smooth value noise in `[0, 1)` at `(x, y)` (lattice spacing 1).
pub fn value(x: f32, y: f32, seed: u64) -> f32 {
    let (fx, fy) = (x.floor(), y.floor());
    let (ix, iy) = (fx as i64, fy as i64);
    let (tx, ty) = (quintic(x - fx), quintic(y - fy));
    let v00 = lattice(ix, iy, seed);
    let v10 = lattice(ix + 1, iy, seed);
    let v01 = lattice(ix, iy + 1, seed);
    let v11 = lattice(ix + 1, iy + 1, seed);
    let a = v00 + (v10 - v00) * tx;
    let b = v01 + (v11 - v01) * tx;
    a + (b - a) * ty
}

/// Fractal Brownian motion: `octaves` octaves of value noise, each twice the frequency and
/// half the amplitude of the previous, normalised to `[0, 1)`.
pub fn fbm(x: f32, y: f32, octaves: u32, seed: u64) -> f32 {
    let (mut sum, mut amp, mut total, mut f) = (0.0, 1.0, 0.0, 1.0);
    for o in 0..octaves {
        sum += amp * value(x * f, y * f, seed.wrapping_add(o as u64 * 0x51_7CC1));
        total += amp;
        amp *= 0.5;
        f *= 2.03;
    }
    sum / total
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn noise_is_bounded_continuous_and_seeded() {
        let mut prev = value(0.0, 0.3, 7);
        for i in 1..2000 {
            let v = value(i as f32 * 0.01, 0.3, 7);
            assert!((0.0..1.0).contains(&v));
            assert!((v - prev).abs() < 0.05, "jump at {i}");
            prev = v;
        }
        assert_ne!(value(3.3, 1.7, 1), value(3.3, 1.7, 2));
        assert_eq!(fbm(3.3, 1.7, 4, 9), fbm(3.3, 1.7, 4, 9));
    }
}
