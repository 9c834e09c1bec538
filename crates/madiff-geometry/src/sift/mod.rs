//! SIFT keypoints and 128-d descriptors (Lowe, IJCV 2004), following OpenCV's `SIFT` defaults so
//! that results are comparable with the reference pipelines.

mod descriptor;
mod extrema;
mod orientation;
mod scale_space;

pub use descriptor::DESCRIPTOR_LEN;
pub use orientation::fast_atan2_deg;

use crate::image::GreyImage;
use rayon::prelude::*;
use serde::{Deserialize, Serialize};

/// SIFT parameters; the defaults are OpenCV's `SIFT_create()` defaults.
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
pub struct SiftParams {
    /// Scales per octave (OpenCV `nOctaveLayers`, 3).
    pub n_octave_layers: usize,
    /// DoG contrast threshold in 0..1 intensity units, divided by the layer count (0.04).
    pub contrast_threshold: f64,
    /// Principal-curvature ratio limit of the edge test (10).
    pub edge_threshold: f64,
    /// Blur of the base layer (1.6).
    pub sigma: f64,
    /// Double the image first (OpenCV's `firstOctave = -1`); finds the small-scale keypoints.
    pub upsample: bool,
    /// Keep only the strongest `max_features` keypoints (0 = all, as OpenCV's `nfeatures`).
    pub max_features: usize,
}

impl Default for SiftParams {
    fn default() -> Self {
        Self {
            n_octave_layers: 3,
            contrast_threshold: 0.04,
            edge_threshold: 10.0,
            sigma: 1.6,
            upsample: true,
            max_features: 0,
        }
    }
}

/// An axis-aligned box `[x0, x1) x [y0, y1)` in image pixels; keypoints inside are dropped
/// (the OCT pipeline masks hand and moving-object boxes).
#[derive(Clone, Copy, Debug, PartialEq, Serialize, Deserialize)]
pub struct MaskBox {
    /// Left edge.
    pub x0: f32,
    /// Top edge.
    pub y0: f32,
    /// Right edge (exclusive).
    pub x1: f32,
    /// Bottom edge (exclusive).
    pub y1: f32,
}

impl MaskBox {
    /// True if `(x, y)` lies inside the box.
    pub fn contains(&self, x: f32, y: f32) -> bool {
        x >= self.x0 && x < self.x1 && y >= self.y0 && y < self.y1
    }
}

/// One keypoint in input-image pixels (pixel centres at integers), OpenCV conventions.
#[derive(Clone, Copy, Debug, PartialEq, Serialize, Deserialize)]
pub struct Keypoint {
    /// Column.
    pub x: f32,
    /// Row.
    pub y: f32,
    /// Diameter of the meaningful neighbourhood (`2 * scale`, OpenCV `KeyPoint::size`).
    pub size: f32,
    /// Orientation in degrees, [0, 360) (OpenCV `KeyPoint::angle`).
    pub angle: f32,
    /// |DoG| at the refined extremum (OpenCV `KeyPoint::response`).
    pub response: f32,
    /// Octave relative to the input image (-1 = the doubled image).
    pub octave: i32,
}

/// The keypoints of one image and their descriptors (row `i` of `descriptors` belongs to
/// keypoint `i`), plus the image size they came from.
#[derive(Clone, Debug, Default, PartialEq)]
pub struct Features {
    /// Keypoints.
    pub keypoints: Vec<Keypoint>,
    /// `keypoints.len() * DESCRIPTOR_LEN` bytes, row-major.
    pub descriptors: Vec<u8>,
    /// Width of the source image.
    pub width: usize,
    /// Height of the source image.
    pub height: usize,
}

impl Features {
    /// Number of keypoints.
    pub fn len(&self) -> usize {
        self.keypoints.len()
    }

    /// True if there are no keypoints.
    pub fn is_empty(&self) -> bool {
        self.keypoints.is_empty()
    }

    /// The descriptor of keypoint `i`.
    pub fn descriptor(&self, i: usize) -> &[u8] {
        &self.descriptors[i * DESCRIPTOR_LEN..(i + 1) * DESCRIPTOR_LEN]
    }
}

/// An oriented keypoint before its descriptor, in pyramid coordinates.
struct Oriented {
    ext: extrema::Extremum,
    angle: f32,
}

/// Detects SIFT keypoints and computes their descriptors.
pub fn detect(img: &GreyImage, params: &SiftParams) -> Features {
    detect_masked(img, params, &[])
}

/// As [`detect`], dropping keypoints that fall inside any of `masks`.
pub fn detect_masked(img: &GreyImage, params: &SiftParams, masks: &[MaskBox]) -> Features {
    let mut out = Features { width: img.width(), height: img.height(), ..Features::default() };
    if img.width() == 0 || img.height() == 0 {
        return out;
    }
    let t0 = std::time::Instant::now();
    let mut found = Vec::new();
    let ss = scale_space::ScaleSpace::build_with(
        img,
        params,
        |o, oct| found.extend(extrema::find_extrema(oct, o, params)),
        true,
    );
    let t1 = std::time::Instant::now();
    // Input pixel x maps to base pixel 2x + 0.5 when upsampled (pixel-centre aligned doubling).
    let (base_scale, base_off) = if ss.first_octave < 0 { (2.0f32, 0.5f32) } else { (1.0, 0.0) };
    let to_input = |o: usize, x: f32| ((x * (1u32 << o) as f32) - base_off) / base_scale;
    let extrema: Vec<extrema::Extremum> = found
        .into_iter()
        .filter(|e| {
            let (x, y) = (to_input(e.octave, e.x), to_input(e.octave, e.y));
            !masks.iter().any(|m| m.contains(x, y))
        })
        .collect();
    let t2 = std::time::Instant::now();
    let mut oriented: Vec<Oriented> = extrema
        .par_iter()
        .flat_map_iter(|e| {
            let img = &ss.octaves[e.octave].gauss[e.layer];
            orientation::orientations(img, e.c, e.r, e.scale)
                .into_iter()
                .map(move |angle| Oriented { ext: *e, angle })
        })
        .collect();
    // Remove exact duplicates (OpenCV `KeyPointsFilter::removeDuplicatedSorted`), then keep the
    // strongest if asked; the order is deterministic (position, size, angle).
    let key = |k: &Oriented| {
        let s = (1u32 << k.ext.octave) as f32;
        (k.ext.x * s, k.ext.y * s, k.ext.scale * s, k.angle)
    };
    oriented.sort_by(|a, b| key(a).partial_cmp(&key(b)).unwrap_or(std::cmp::Ordering::Equal));
    oriented.dedup_by(|a, b| key(a) == key(b));
    if params.max_features > 0 && oriented.len() > params.max_features {
        oriented
            .sort_by(|a, b| b.ext.response.partial_cmp(&a.ext.response).unwrap_or(std::cmp::Ordering::Equal));
        oriented.truncate(params.max_features);
        oriented.sort_by(|a, b| key(a).partial_cmp(&key(b)).unwrap_or(std::cmp::Ordering::Equal));
    }
    let t3 = std::time::Instant::now();
    // Descriptors are computed in pyramid order (octave, layer, row) so that consecutive
    // windows share cached image rows, then stored in keypoint order.
    let mut order: Vec<usize> = (0..oriented.len()).collect();
    order.sort_by_key(|&i| {
        let e = &oriented[i].ext;
        (e.octave, e.layer, e.r, e.c)
    });
    let described: Vec<(usize, [u8; DESCRIPTOR_LEN])> = order
        .par_iter()
        .map(|&i| {
            let (e, angle) = (&oriented[i].ext, oriented[i].angle);
            let img = &ss.octaves[e.octave].gauss[e.layer];
            (i, descriptor::descriptor(img, e.x, e.y, angle, e.scale))
        })
        .collect();
    let keypoints: Vec<Keypoint> = oriented
        .iter()
        .map(|k| {
            let e = &k.ext;
            Keypoint {
                x: to_input(e.octave, e.x),
                y: to_input(e.octave, e.y),
                size: e.scale * 2.0 * (1u32 << e.octave) as f32 / base_scale,
                angle: k.angle,
                response: e.response,
                octave: e.octave as i32 + ss.first_octave,
            }
        })
        .collect();
    let t4 = std::time::Instant::now();
    tracing::debug!(
        keypoints = oriented.len(),
        pyramid_and_extrema_ms = (t1 - t0).as_secs_f64() * 1e3,
        mask_ms = (t2 - t1).as_secs_f64() * 1e3,
        orientation_ms = (t3 - t2).as_secs_f64() * 1e3,
        descriptor_ms = (t4 - t3).as_secs_f64() * 1e3,
        "sift"
    );
    out.descriptors = vec![0u8; keypoints.len() * DESCRIPTOR_LEN];
    for (i, d) in described {
        out.descriptors[i * DESCRIPTOR_LEN..(i + 1) * DESCRIPTOR_LEN].copy_from_slice(&d);
    }
    out.keypoints = keypoints;
    out
}

/// The left, right, upper and lower neighbours of a run of samples of an image.
pub(crate) type Neighbours<'a> = (&'a [f32], &'a [f32], &'a [f32], &'a [f32]);

/// The neighbours of the `n` samples starting at index `k0` of a `w`-wide image (for central
/// differences), and their count rounded up to whole 8-sample blocks where the data allow. The
/// extra samples past `n` are computed but overwritten by the next row, or ignored.
pub(crate) fn neighbour_rows(data: &[f32], k0: usize, w: usize, n: usize) -> (usize, Neighbours<'_>) {
    let n_pad = if k0 + w + n.next_multiple_of(8) <= data.len() { n.next_multiple_of(8) } else { n };
    let nb = (
        &data[k0 - 1..k0 - 1 + n_pad],
        &data[k0 + 1..k0 + 1 + n_pad],
        &data[k0 - w..k0 - w + n_pad],
        &data[k0 + w..k0 + w + n_pad],
    );
    (n_pad, nb)
}

#[cfg(test)]
pub(crate) mod tests {
    use super::*;

    /// A deterministic textured test image (sum of blobs).
    pub(crate) fn blobs(w: usize, h: usize, seed: u64) -> GreyImage {
        let scene = crate::synthetic::BlobScene {
            blobs: 60,
            r_min: 2.0,
            r_span: 8.0,
            amplitude: 100.0,
            base: 128.0,
            ramp: 0.0,
            seed,
        };
        scene.render(w, h)
    }

    #[test]
    fn finds_blobs_and_is_deterministic() {
        let img = blobs(160, 120, 3);
        let p = SiftParams::default();
        let a = detect(&img, &p);
        assert!(a.len() > 20, "only {} keypoints", a.len());
        assert_eq!(a.descriptors.len(), a.len() * DESCRIPTOR_LEN);
        let b = detect(&img, &p);
        assert_eq!(a, b);
        for k in &a.keypoints {
            assert!(k.x >= 0.0 && k.x < 160.0 && k.y >= 0.0 && k.y < 120.0 && k.size > 0.0);
            assert!((0.0..360.0).contains(&k.angle));
        }
    }

    #[test]
    fn blank_tiny_and_masked_images() {
        let p = SiftParams::default();
        assert!(detect(&GreyImage::filled(200, 100, 77.0), &p).is_empty());
        assert!(detect(&GreyImage::filled(5, 7, 0.0), &p).is_empty());
        assert!(detect(&GreyImage::filled(0, 0, 0.0), &p).is_empty());
        let img = blobs(160, 120, 5);
        let mask = MaskBox { x0: 0.0, y0: 0.0, x1: 80.0, y1: 120.0 };
        let f = detect_masked(&img, &p, &[mask]);
        assert!(!f.is_empty());
        assert!(f.keypoints.iter().all(|k| k.x >= 80.0 - 1.0));
    }

    #[test]
    fn shifted_image_shifts_keypoints() {
        // Integer translation by (8, 4): the same keypoints, moved (checks the coordinate maps).
        let big = blobs(200, 150, 9);
        let crop = |dx: usize, dy: usize| {
            let d: Vec<f32> = (0..160 * 120).map(|i| big.at(i % 160 + dx, i / 160 + dy)).collect();
            GreyImage::new(160, 120, d).unwrap()
        };
        let (a, b) =
            (detect(&crop(0, 0), &SiftParams::default()), detect(&crop(8, 4), &SiftParams::default()));
        let mut hits = 0;
        for k in &b.keypoints {
            if a.keypoints
                .iter()
                .any(|q| (q.x - (k.x + 8.0)).abs() < 0.05 && (q.y - (k.y + 4.0)).abs() < 0.05)
            {
                hits += 1;
            }
        }
        assert!(hits * 2 > b.len(), "{hits} of {}", b.len());
    }
}
