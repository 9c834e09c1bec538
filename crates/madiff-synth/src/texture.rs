//! Table-top textures on the workspace plane: procedural (wood, cloth, tiles, marble) or a real
//! photo, stored as a mip pyramid and sampled bilinearly, at the level matching each pixel's
//! footprint, by plane coordinates (metres).

use crate::noise;
use image::RgbImage;
use serde::{Deserialize, Serialize};

/// What a table top looks like.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Serialize, Deserialize)]
#[serde(rename_all = "snake_case")]
pub enum TableKind {
    /// Wood grain (seen scenes).
    Wood,
    /// Mottled cloth / laminate from value noise (seen scenes).
    Cloth,
    /// Ceramic tiles with grout (unseen scenes).
    Tiles,
    /// Veined stone (unseen scenes).
    Marble,
    /// A real photo tiled across the table (index into the sorted photo list).
    Photo(usize),
    /// A plain table: one colour with faint, smooth shading (the low-texture world).
    Plain,
}

/// Plane region covered by the base level (metres): wide enough for every head pose drawn by
/// [`crate::head::HeadMotion`]; beyond it the texture repeats mirrored.
pub const EXTENT: ([f64; 2], [f64; 2]) = ([-1.2, -0.3], [1.2, 1.9]);

/// One mip level: `w × h` RGB texels.
#[derive(Debug, Clone)]
struct Level {
    w: usize,
    h: usize,
    data: Vec<[u8; 3]>,
}

/// A mip-mapped plane texture.
#[derive(Debug, Clone)]
pub struct PlaneTexture {
    levels: Vec<Level>,
    origin: [f64; 2],
    texel: f64,
    inv_texel: f64,
}

fn mirror(i: i64, n: usize) -> usize {
    let n = n as i64;
    let period = 2 * n;
    let m = i.rem_euclid(period);
    (if m < n { m } else { period - 1 - m }) as usize
}

impl Level {
    #[inline]
    fn texel(&self, x: i64, y: i64) -> [f32; 3] {
        let t = self.data[mirror(y, self.h) * self.w + mirror(x, self.w)];
        [t[0] as f32, t[1] as f32, t[2] as f32]
    }

    #[inline]
    fn bilinear(&self, u: f32, v: f32) -> [f32; 3] {
        let (fu, fv) = (floor(u - 0.5), floor(v - 0.5));
        let (ax, ay) = (u - 0.5 - fu as f32, v - 0.5 - fv as f32);
        let (a, b, c, d) = if fu >= 0 && fv >= 0 && (fu as usize) + 1 < self.w && (fv as usize) + 1 < self.h {
            // Inside: direct addressing (the common case).
            let i = fv as usize * self.w + fu as usize;
            let t = |j: usize| {
                let p = self.data[j];
                [p[0] as f32, p[1] as f32, p[2] as f32]
            };
            (t(i), t(i + 1), t(i + self.w), t(i + self.w + 1))
        } else {
            (self.texel(fu, fv), self.texel(fu + 1, fv), self.texel(fu, fv + 1), self.texel(fu + 1, fv + 1))
        };
        let mut out = [0.0; 3];
        for i in 0..3 {
            let top = a[i] + (b[i] - a[i]) * ax;
            let bot = c[i] + (d[i] - c[i]) * ax;
            out[i] = top + (bot - top) * ay;
        }
        out
    }

    fn downsample(&self) -> Level {
        let (w, h) = ((self.w / 2).max(1), (self.h / 2).max(1));
        let mut data = Vec::with_capacity(w * h);
        for y in 0..h {
            for x in 0..w {
                let mut s = [0u32; 3];
                for (dx, dy) in [(0, 0), (1, 0), (0, 1), (1, 1)] {
                    let t = self.data[(2 * y + dy).min(self.h - 1) * self.w + (2 * x + dx).min(self.w - 1)];
                    for i in 0..3 {
                        s[i] += t[i] as u32;
                    }
                }
                data.push([((s[0] + 2) / 4) as u8, ((s[1] + 2) / 4) as u8, ((s[2] + 2) / 4) as u8]);
            }
        }
        Level { w, h, data }
    }
}

impl PlaneTexture {
    /// Render `kind` over [`EXTENT`] at `texel` metres per texel, then build the mip pyramid.
    pub fn build(kind: TableKind, seed: u64, texel: f64, photo: Option<&RgbImage>) -> Self {
        let (lo, hi) = EXTENT;
        let w = ((hi[0] - lo[0]) / texel).ceil() as usize;
        let h = ((hi[1] - lo[1]) / texel).ceil() as usize;
        let palette = Palette::draw(kind, seed);
        let mut data = vec![[0u8; 3]; w * h];
        use rayon::prelude::*;
        data.par_chunks_mut(w).enumerate().for_each(|(y, row)| {
            for (x, out) in row.iter_mut().enumerate() {
                let px = (lo[0] + (x as f64 + 0.5) * texel) as f32;
                let py = (lo[1] + (y as f64 + 0.5) * texel) as f32;
                let c = match (kind, photo) {
                    (TableKind::Photo(_), Some(img)) => photo_texel(img, px, py, &palette),
                    (TableKind::Wood, _) => wood(px, py, seed, &palette),
                    (TableKind::Tiles, _) => tiles(px, py, seed, &palette),
                    (TableKind::Marble, _) => marble(px, py, seed, &palette),
                    (TableKind::Plain, _) => plain(px, py, seed, &palette),
                    _ => cloth(px, py, seed, &palette),
                };
                *out = [
                    c[0].clamp(0.0, 255.0) as u8,
                    c[1].clamp(0.0, 255.0) as u8,
                    c[2].clamp(0.0, 255.0) as u8,
                ];
            }
        });
        let mut levels = vec![Level { w, h, data }];
        while levels.last().is_some_and(|l| l.w > 8 && l.h > 8) {
            let next = levels.last().map(Level::downsample).expect("non-empty");
            levels.push(next);
        }
        Self { levels, origin: lo, texel, inv_texel: 1.0 / texel }
    }

    /// Metres per base-level texel.
    pub fn texel_size(&self) -> f64 {
        self.texel
    }

    /// Colour (0–255 floats) at plane point `(x, y)` for a pixel covering `footprint` metres:
    /// bilinear in the mip level nearest to that footprint.
    #[inline]
    pub fn sample(&self, x: f64, y: f64, footprint: f64) -> [f32; 3] {
        let lod = fast_log2((footprint * self.inv_texel) as f32) + 0.5;
        let level = if lod <= 0.0 { 0 } else { (lod as usize).min(self.levels.len() - 1) };
        let s = 1.0 / (1u32 << level) as f32;
        let u = ((x - self.origin[0]) * self.inv_texel) as f32;
        let v = ((y - self.origin[1]) * self.inv_texel) as f32;
        self.levels[level].bilinear(u * s, v * s)
    }
}

/// `⌊x⌋` as an integer without a libm call (values far beyond `i64` saturate).
#[inline]
fn floor(x: f32) -> i64 {
    let t = x as i64;
    if (t as f32) > x {
        t - 1
    } else {
        t
    }
}

/// Approximate `log2(x)` for `x > 0` (exponent plus linear mantissa, error < 0.09): enough to
/// pick a mip level.
#[inline]
fn fast_log2(x: f32) -> f32 {
    if x <= 0.0 || !x.is_finite() {
        return 0.0;
    }
    let bits = x.to_bits();
    let exponent = ((bits >> 23) & 0xff) as f32 - 127.0;
    let mantissa = f32::from_bits((bits & 0x007f_ffff) | 0x3f80_0000);
    exponent + (mantissa - 1.0)
}

/// Colours and scales of one table.
#[derive(Debug, Clone)]
struct Palette {
    a: [f32; 3],
    b: [f32; 3],
    scale: f32,
    angle: f32,
}

fn hue(seed: u64, k: i64) -> f32 {
    noise::lattice(k, 17, seed)
}

impl Palette {
    fn draw(kind: TableKind, seed: u64) -> Self {
        let r = |k: i64| hue(seed, k);
        let mix = |c: [f32; 3], d: [f32; 3], t: f32| {
            [c[0] + (d[0] - c[0]) * t, c[1] + (d[1] - c[1]) * t, c[2] + (d[2] - c[2]) * t]
        };
        let (a, b) = match kind {
            TableKind::Wood => {
                let light = mix([196.0, 150.0, 100.0], [222.0, 186.0, 140.0], r(1));
                let dark = mix([120.0, 72.0, 40.0], [150.0, 100.0, 62.0], r(2));
                (light, dark)
            }
            TableKind::Cloth => {
                let base = [90.0 + 120.0 * r(1), 90.0 + 120.0 * r(2), 90.0 + 120.0 * r(3)];
                (base, mix(base, [40.0, 40.0, 40.0], 0.35))
            }
            TableKind::Tiles => {
                let base = [170.0 + 70.0 * r(1), 170.0 + 70.0 * r(2), 170.0 + 70.0 * r(3)];
                (base, [70.0 + 40.0 * r(4), 70.0 + 40.0 * r(4), 75.0 + 40.0 * r(4)])
            }
            TableKind::Marble => {
                let base = [200.0 + 40.0 * r(1), 200.0 + 40.0 * r(2), 195.0 + 40.0 * r(3)];
                (base, [60.0 + 50.0 * r(4), 60.0 + 50.0 * r(5), 70.0 + 50.0 * r(6)])
            }
            TableKind::Plain => {
                let base = [110.0 + 100.0 * r(1), 110.0 + 100.0 * r(2), 105.0 + 100.0 * r(3)];
                (base, mix(base, [60.0, 60.0, 60.0], 0.06))
            }
            TableKind::Photo(_) => {
                let tint = [0.75 + 0.35 * r(1), 0.75 + 0.35 * r(2), 0.75 + 0.35 * r(3)];
                (tint, tint)
            }
        };
        Self { a, b, scale: 0.8 + 0.6 * r(7), angle: std::f32::consts::PI * r(8) }
    }
}

fn lerp3(a: [f32; 3], b: [f32; 3], t: f32) -> [f32; 3] {
    [a[0] + (b[0] - a[0]) * t, a[1] + (b[1] - a[1]) * t, a[2] + (b[2] - a[2]) * t]
}

fn rotate(x: f32, y: f32, a: f32) -> (f32, f32) {
    let (s, c) = a.sin_cos();
    (c * x - s * y, s * x + c * y)
}

fn wood(x: f32, y: f32, seed: u64, p: &Palette) -> [f32; 3] {
    let (u, v) = rotate(x, y, p.angle);
    // Grain runs along u: rings are iso-lines of v perturbed by low-frequency noise.
    let warp = noise::fbm(u * 2.0 * p.scale, v * 6.0 * p.scale, 3, seed) * 0.06;
    let ring = ((v + warp) * 90.0 * p.scale).sin() * 0.5 + 0.5;
    let fine = noise::fbm(u * 40.0, v * 400.0, 2, seed ^ 0xA5);
    let t = (ring.powf(2.5) * 0.75 + fine * 0.35).clamp(0.0, 1.0);
    let plank = noise::lattice((v * 5.0 * p.scale).floor() as i64, 3, seed);
    // Dark knots and pores: blob-like detail across the grain.
    let knots = smooth(0.78, 0.84, noise::value(u * 12.0, v * 30.0, seed ^ 0x4B));
    let pores = smooth(0.72, 0.78, noise::value(u * 60.0, v * 160.0, seed ^ 0x90));
    let t = (t + 0.7 * knots + 0.35 * pores).min(1.0);
    let c = lerp3(p.a, p.b, t);
    let seam = ((v * 5.0 * p.scale).fract() - 0.5).abs() > 0.49;
    let k = (0.88 + 0.22 * plank) * if seam { 0.55 } else { 1.0 };
    [c[0] * k, c[1] * k, c[2] * k]
}

fn smooth(e0: f32, e1: f32, x: f32) -> f32 {
    let t = ((x - e0) / (e1 - e0)).clamp(0.0, 1.0);
    t * t * (3.0 - 2.0 * t)
}

fn cloth(x: f32, y: f32, seed: u64, p: &Palette) -> [f32; 3] {
    // Speckled laminate: soft blotches, then sharp-edged dark spots and light flecks of
    // 5–20 mm (the blob- and corner-like detail a feature matcher needs), and fine grain.
    let n = noise::fbm(x * 18.0 * p.scale, y * 18.0 * p.scale, 3, seed);
    let grain = noise::value(x * 160.0, y * 160.0, seed ^ 0x5C);
    let spots = smooth(0.76, 0.81, noise::value(x * 55.0 * p.scale, y * 55.0 * p.scale, seed ^ 0x33));
    let flecks = smooth(0.80, 0.84, noise::value(x * 95.0 + 3.1, y * 95.0 - 1.7, seed ^ 0x71));
    let t = (n * 1.1 - 0.1 + 0.3 * (grain - 0.5)).clamp(0.0, 1.0);
    let base = lerp3(p.a, p.b, t);
    let dark = lerp3(base, [p.b[0] * 0.45, p.b[1] * 0.45, p.b[2] * 0.45], spots);
    lerp3(dark, [235.0, 232.0, 225.0], flecks * 0.8)
}

fn plain(x: f32, y: f32, seed: u64, p: &Palette) -> [f32; 3] {
    // Broad, low-contrast shading only (a few grey levels over tens of centimetres): no spot,
    // edge or grain a detector could lock onto.
    lerp3(p.a, p.b, noise::fbm(x * 2.5, y * 2.5, 2, seed ^ 0x91))
}

fn tiles(x: f32, y: f32, seed: u64, p: &Palette) -> [f32; 3] {
    let size = 0.09 * p.scale;
    let (u, v) = rotate(x, y, p.angle * 0.25);
    let (tu, tv) = ((u / size).floor(), (v / size).floor());
    let (fu, fv) = (u / size - tu, v / size - tv);
    let grout = 0.05;
    if fu < grout || fv < grout {
        let g = 0.85 + 0.3 * noise::value(x * 300.0, y * 300.0, seed);
        return [p.b[0] * g, p.b[1] * g, p.b[2] * g];
    }
    let tile = noise::lattice(tu as i64, tv as i64, seed);
    let glaze = noise::fbm(x * 30.0, y * 30.0, 3, seed ^ 0x77);
    let k = 0.82 + 0.18 * tile + 0.12 * (glaze - 0.5);
    [p.a[0] * k, p.a[1] * k * (0.95 + 0.1 * tile), p.a[2] * k]
}

fn marble(x: f32, y: f32, seed: u64, p: &Palette) -> [f32; 3] {
    let (u, v) = rotate(x, y, p.angle);
    let turb = noise::fbm(u * 5.0 * p.scale, v * 5.0 * p.scale, 5, seed);
    let vein = ((u * 12.0 * p.scale + turb * 9.0).sin()).abs().powf(0.3);
    let fine = noise::value(x * 200.0, y * 200.0, seed ^ 0x91);
    lerp3(p.b, p.a, (vein * 0.9 + 0.1 * fine).clamp(0.0, 1.0))
}

fn photo_texel(img: &RgbImage, x: f32, y: f32, p: &Palette) -> [f32; 3] {
    // One photo pixel covers 1.5–2.6 mm of table; the photo repeats mirrored.
    let mpp = 0.0015 + 0.0011 * (p.scale - 0.8) / 0.6;
    let (u, v) = rotate(x, y, p.angle * 0.1);
    let (w, h) = (img.width() as usize, img.height() as usize);
    let fu = u / mpp;
    let fv = v / mpp;
    let (ix, iy) = (fu.floor() as i64, fv.floor() as i64);
    let (ax, ay) = (fu - fu.floor(), fv - fv.floor());
    let get = |a: i64, b: i64| {
        let px = img.get_pixel(mirror(a, w) as u32, mirror(b, h) as u32).0;
        [px[0] as f32, px[1] as f32, px[2] as f32]
    };
    let top = lerp3(get(ix, iy), get(ix + 1, iy), ax);
    let bot = lerp3(get(ix, iy + 1), get(ix + 1, iy + 1), ax);
    let c = lerp3(top, bot, ay);
    [c[0] * p.a[0], c[1] * p.a[1], c[2] * p.a[2]]
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn fast_helpers_match_libm() {
        for x in [-3.5f32, -1.0, -0.2, 0.0, 0.7, 1.0, 5.99, 1e6] {
            assert_eq!(floor(x), x.floor() as i64, "{x}");
        }
        for x in [0.01f32, 0.5, 1.0, 1.7, 3.0, 100.0, 5000.0] {
            assert!((fast_log2(x) - x.log2()).abs() < 0.09, "{x}");
        }
    }

    #[test]
    fn mirror_addressing_stays_in_range() {
        for i in -50..50 {
            assert!(mirror(i, 7) < 7);
        }
        assert_eq!(mirror(-1, 7), 0);
        assert_eq!(mirror(7, 7), 6);
    }

    #[test]
    fn textures_are_deterministic_and_not_flat() {
        for kind in [TableKind::Wood, TableKind::Cloth, TableKind::Tiles, TableKind::Marble] {
            let a = PlaneTexture::build(kind, 5, 0.01, None);
            let b = PlaneTexture::build(kind, 5, 0.01, None);
            let pts: Vec<[f32; 3]> = (0..50).map(|i| a.sample(-0.5 + i as f64 * 0.02, 0.4, 0.002)).collect();
            let again: Vec<[f32; 3]> =
                (0..50).map(|i| b.sample(-0.5 + i as f64 * 0.02, 0.4, 0.002)).collect();
            assert_eq!(pts, again);
            let mean = pts.iter().map(|c| c[0]).sum::<f32>() / 50.0;
            let var = pts.iter().map(|c| (c[0] - mean).powi(2)).sum::<f32>() / 50.0;
            assert!(var > 4.0, "{kind:?} is flat (var {var})");
        }
    }

    #[test]
    fn coarse_footprint_averages() {
        let t = PlaneTexture::build(TableKind::Tiles, 1, 0.005, None);
        let fine: Vec<f32> = (0..200).map(|i| t.sample(i as f64 * 0.0031, 0.5, 0.005)[0]).collect();
        let coarse: Vec<f32> = (0..200).map(|i| t.sample(i as f64 * 0.0031, 0.5, 0.16)[0]).collect();
        let spread = |v: &[f32]| {
            v.iter().cloned().fold(f32::MIN, f32::max) - v.iter().cloned().fold(f32::MAX, f32::min)
        };
        assert!(spread(&coarse) < spread(&fine));
    }
}
