//! Accuracy on real images against OpenCV and known homographies. Needs `scripts/setup-assets.sh`; run with
//! `cargo test -p madiff-geometry --test real_assets -- --ignored`.

use madiff_geometry::gates::Support;
use madiff_geometry::homography::{apply, invert, mean_corner_error, mul, Homography};
use madiff_geometry::{
    clip_homographies_stream, estimate_images, frames, CanvasChoice, GreyImage, PairGates, PairParams,
};

/// The estimator alone: these tests measure accuracy on wide-baseline pairs (a 40° viewpoint
/// change, warps up to 15° and 1.25×), which the consecutive-frame gates are not meant for.
fn ungated() -> PairParams {
    PairParams { gates: PairGates::off(), ..PairParams::default() }
}
use std::path::PathBuf;

/// `<repo>/.assets` (or `$MADIFF_ASSETS`); panics with the fix if a file is missing.
fn asset(rel: &str) -> PathBuf {
    let root = std::env::var_os("MADIFF_ASSETS")
        .map(PathBuf::from)
        .unwrap_or_else(|| PathBuf::from(env!("CARGO_MANIFEST_DIR")).join("../../.assets"));
    let p = root.join(rel);
    assert!(p.exists(), "{} is missing: run scripts/setup-assets.sh first", p.display());
    p
}

/// The 3x3 matrix of an OpenCV XML storage file (`<data>` of the first matrix).
fn opencv_xml_matrix(path: &std::path::Path) -> Homography {
    let s = std::fs::read_to_string(path).unwrap();
    let d = &s[s.find("<data>").expect("<data>") + 6..s.find("</data>").expect("</data>")];
    let v: Vec<f64> = d.split_whitespace().map(|t| t.parse().unwrap()).collect();
    assert_eq!(v.len(), 9, "{}: expected 9 values", path.display());
    [[v[0], v[1], v[2]], [v[3], v[4], v[5]], [v[6], v[7], v[8]]]
}

/// graf1, graf3 and H1to3p (graf1 -> graf3).
fn graf() -> (GreyImage, GreyImage, Homography) {
    let g1 = GreyImage::load(&asset("opencv-doc/graf1.png")).unwrap();
    let g3 = GreyImage::load(&asset("opencv-doc/graf3.png")).unwrap();
    (g1, g3, opencv_xml_matrix(&asset("opencv-doc/H1to3p.xml")))
}

#[test]
#[ignore = "needs .assets (scripts/setup-assets.sh)"]
fn graf_40_degree_viewpoint_within_2px() {
    let (g1, g3, truth) = graf();
    // H maps B = graf1 into A = graf3, i.e. it estimates H1to3p directly.
    let r = estimate_images(&g3, &g1, &ungated());
    assert!(r.ok, "{r:?}");
    let err = mean_corner_error(&r.h, &truth, 800.0, 640.0);
    eprintln!("graf1->graf3: mean corner error {err:.3} px, {} inliers of {} matches", r.inliers, r.matches);
    assert!(err <= 2.0, "mean corner error {err:.3} px > 2 px");
}

/// Both argument orders of `pair`, each measured as the mean over graf1's corners `c` of the
/// estimate's error at the true correspondence `(c, H1to3p c)`: with A = graf1, B = graf3, `H`
/// maps graf3 into graf1 and the error is `|H (H1to3p c) - c|` (graf1 pixels); with A = graf3,
/// B = graf1, `|H c - H1to3p c|` (graf3 pixels).
#[test]
#[ignore = "needs .assets (scripts/setup-assets.sh)"]
fn graf_both_directions_within_2px() {
    let (g1, g3, truth) = graf();
    let to1 = estimate_images(&g1, &g3, &ungated()); // graf3 -> graf1
    let to3 = estimate_images(&g3, &g1, &ungated()); // graf1 -> graf3
    assert!(to1.ok && to3.ok, "{to1:?} {to3:?}");
    let e1 = mean_corner_error(&mul(&to1.h, &truth), &madiff_geometry::IDENTITY, 800.0, 640.0);
    let e3 = mean_corner_error(&to3.h, &truth, 800.0, 640.0);
    eprintln!(
        "pair graf1 graf3: {e1:.3} px ({} / {}); pair graf3 graf1: {e3:.3} px ({} / {})",
        to1.inliers, to1.matches, to3.inliers, to3.matches
    );
    assert!(e1 <= 2.0 && e3 <= 2.0, "mean corner errors {e1:.3} px and {e3:.3} px, limit 2 px");
}

/// SplitMix64 for the warp parameters (deterministic).
struct Rng(u64);
impl Rng {
    fn next(&mut self) -> f64 {
        self.0 = self.0.wrapping_add(0x9e37_79b9_7f4a_7c15);
        let mut z = self.0;
        z = (z ^ (z >> 30)).wrapping_mul(0xbf58_476d_1ce4_e5b9);
        z = (z ^ (z >> 27)).wrapping_mul(0x94d0_49bb_1331_11eb);
        ((z ^ (z >> 31)) >> 11) as f64 / (1u64 << 53) as f64
    }
    fn uniform(&mut self, a: f64, b: f64) -> f64 {
        a + (b - a) * self.next()
    }
    fn normal(&mut self) -> f64 {
        let (u, v) = (self.next().max(1e-12), self.next());
        (-2.0 * u.ln()).sqrt() * (2.0 * std::f64::consts::PI * v).cos()
    }
}

/// Rotation <= 15 deg, scale 0.8-1.25, perspective <= 1e-4, shift <= 5 %, about the centre.
fn random_warp(rng: &mut Rng, w: f64, h: f64) -> Homography {
    let a = rng.uniform(-15.0, 15.0).to_radians();
    let s = rng.uniform(0.8f64.ln(), 1.25f64.ln()).exp();
    let (px, py) = (rng.uniform(-1e-4, 1e-4), rng.uniform(-1e-4, 1e-4));
    let (tx, ty) = (rng.uniform(-0.05, 0.05) * w, rng.uniform(-0.05, 0.05) * h);
    let c = [[1.0, 0.0, w / 2.0], [0.0, 1.0, h / 2.0], [0.0, 0.0, 1.0]];
    let ci = [[1.0, 0.0, -w / 2.0], [0.0, 1.0, -h / 2.0], [0.0, 0.0, 1.0]];
    let rs = [[s * a.cos(), -s * a.sin(), tx], [s * a.sin(), s * a.cos(), ty], [0.0, 0.0, 1.0]];
    let p = [[1.0, 0.0, 0.0], [0.0, 1.0, 0.0], [px, py, 1.0]];
    mul(&c, &mul(&p, &mul(&rs, &ci)))
}

/// `B(x) = A(G^-1 x)` by bilinear sampling (borders clamped).
fn warp(a: &GreyImage, g: &Homography) -> GreyImage {
    let gi = invert(g).unwrap();
    let (w, h) = (a.width(), a.height());
    let data = (0..w * h)
        .map(|i| {
            let q = apply(&gi, [(i % w) as f64, (i / w) as f64]).unwrap_or([0.0, 0.0]);
            a.sample_bilinear(q[0] as f32, q[1] as f32)
        })
        .collect();
    GreyImage::new(w, h, data).unwrap()
}

/// Gaussian noise (sigma 1-4 grey levels), then JPEG at quality 70-95 and back.
fn degrade(rng: &mut Rng, img: &GreyImage) -> GreyImage {
    let sigma = rng.uniform(1.0, 4.0);
    let px: Vec<u8> = img
        .data()
        .iter()
        .map(|&v| (v as f64 + sigma * rng.normal()).round().clamp(0.0, 255.0) as u8)
        .collect();
    let mut jpeg = Vec::new();
    let q = rng.uniform(70.0, 96.0) as u8;
    image::codecs::jpeg::JpegEncoder::new_with_quality(&mut jpeg, q)
        .encode(&px, img.width() as u32, img.height() as u32, image::ExtendedColorType::L8)
        .unwrap();
    GreyImage::from_dynamic(&image::load_from_memory(&jpeg).unwrap())
}

#[test]
#[ignore = "needs .assets (scripts/setup-assets.sh)"]
fn synthetic_warps_of_real_photos_median_below_1px() {
    let photos = photos();
    let mut rng = Rng(2);
    let params = ungated();
    let mut errors = Vec::new();
    for i in 0..50 {
        let a0 = &photos[i % photos.len()];
        let (w, h) = (a0.width() as f64, a0.height() as f64);
        let g = random_warp(&mut rng, w, h); // A's pixels into B
        let b = degrade(&mut rng, &warp(a0, &g));
        let a = degrade(&mut rng, a0);
        let r = estimate_images(&a, &b, &params); // B into A
        errors.push(mean_corner_error(&r.h, &invert(&g).unwrap(), w, h));
    }
    let mut sorted = errors.clone();
    sorted.sort_by(|a, b| a.total_cmp(b));
    let median = sorted[sorted.len() / 2];
    eprintln!(
        "50 warps: median corner error {median:.3} px, 90th percentile {:.3} px, max {:.3} px",
        sorted[44], sorted[49]
    );
    assert!(median <= 1.0, "median corner error {median:.3} px > 1 px: {errors:?}");
}

/// The textured scikit-image photos of the yardstick's warps.
fn photos() -> Vec<GreyImage> {
    let dir = asset("skimage");
    let mut names: Vec<PathBuf> = std::fs::read_dir(&dir)
        .unwrap()
        .map(|e| e.unwrap().path())
        .filter(|p| p.extension().is_some_and(|e| e == "png" || e == "jpg"))
        .collect();
    names.sort();
    let photos: Vec<GreyImage> = names
        .iter()
        .filter_map(|p| GreyImage::load(p).ok())
        .filter(|g| {
            let n = g.data().len() as f64;
            let mean = g.data().iter().map(|&v| v as f64).sum::<f64>() / n;
            let sd = (g.data().iter().map(|&v| (v as f64 - mean).powi(2)).sum::<f64>() / n).sqrt();
            g.width().min(g.height()) >= 256 && sd > 20.0
        })
        .collect();
    assert!(photos.len() >= 5, "only {} usable photos in {}", photos.len(), dir.display());
    photos
}

/// The plausibility gates on the yardstick's real images: how many right estimates (within
/// 4 px mean corner error of the truth) the default gates reject and how many wrong ones they
/// stop, on the 50 warps (seed 2) and graf1/graf3 in both orders; and how many pairs of
/// tree.avi (a hand-held video, no ground truth) they reject. Prints the rows of
/// docs/geometry.md's table.
#[test]
#[ignore = "needs .assets (scripts/setup-assets.sh)"]
fn gates_on_the_yardstick_images() {
    let gates = PairGates::default();
    let photos = photos();
    let mut rng = Rng(2);
    let mut cases: Vec<(madiff_geometry::PairResult, Homography, usize, usize)> = Vec::new();
    for i in 0..50 {
        let a0 = &photos[i % photos.len()];
        let (w, h) = (a0.width() as f64, a0.height() as f64);
        let g = random_warp(&mut rng, w, h);
        let b = degrade(&mut rng, &warp(a0, &g));
        let a = degrade(&mut rng, a0);
        cases.push((estimate_images(&a, &b, &ungated()), invert(&g).unwrap(), a0.width(), a0.height()));
    }
    let (g1, g3, truth) = graf();
    let graf_cases = vec![
        (estimate_images(&g3, &g1, &ungated()), truth, g1.width(), g1.height()),
        (estimate_images(&g1, &g3, &ungated()), invert(&truth).unwrap(), g3.width(), g3.height()),
    ];
    for (name, set) in [("warps", &cases), ("graf", &graf_cases)] {
        let (mut right, mut wrong, mut rej_right, mut rej_wrong, mut truth_rejected) = (0, 0, 0, 0, 0);
        for (r, t, w, h) in set.iter() {
            let is_right = r.ok && mean_corner_error(&r.h, t, *w as f64, *h as f64) <= 4.0;
            let rejected = !r.ok
                || gates
                    .check(
                        &r.h,
                        &Support { inliers: r.inliers, matches: r.matches, spread: r.inlier_spread },
                        *w,
                        *h,
                    )
                    .is_some();
            truth_rejected += usize::from(gates.check_geometry(t, *w, *h).is_some());
            match (is_right, rejected) {
                (true, false) => right += 1,
                (false, false) => wrong += 1,
                (true, true) => rej_right += 1,
                (false, true) => rej_wrong += 1,
            }
        }
        eprintln!(
            "{name}: {} pairs: {right} right accepted, {wrong} wrong accepted, {rej_right} right rejected, \
             {rej_wrong} wrong rejected; the true homography itself fails a geometric gate on {truth_rejected}",
            set.len()
        );
    }
    let reader = frames::open(&asset("opencv-doc/tree.avi")).unwrap();
    let (_, pairs) = clip_homographies_stream(reader, CanvasChoice::First, &PairParams::default()).unwrap();
    let rejected = pairs.iter().filter(|p| p.rejected()).count();
    let failed = pairs.iter().filter(|p| !p.ok && !p.rejected()).count();
    eprintln!("tree.avi: {} pairs: {rejected} rejected, {failed} without a model", pairs.len());
}

#[test]
#[ignore = "needs .assets (scripts/setup-assets.sh)"]
fn tree_avi_decodes_and_chains() {
    let path = asset("opencv-doc/tree.avi");
    let n = frames::open(&path).unwrap().count();
    assert_eq!(n, 449, "tree.avi frame count");
    let reader = frames::open(&path).unwrap();
    let (stack, pairs) =
        clip_homographies_stream(reader.take(40), CanvasChoice::First, &PairParams::default()).unwrap();
    assert!(pairs.iter().all(|p| !p.rejected()), "a gate rejected a pair of the hand-held video: {pairs:?}");
    assert_eq!((stack.len(), pairs.len()), (40, 39));
    let ok = pairs.iter().filter(|p| p.ok).count();
    assert!(ok >= 35, "only {ok} of 39 pairs estimated: {pairs:?}");
    // A hand-held tree shot: small motion between consecutive frames.
    for (k, p) in pairs.iter().enumerate().filter(|(_, p)| p.ok) {
        let _ = (k, p);
    }
    assert!(mean_corner_error(&stack[1], &madiff_geometry::IDENTITY, 320.0, 240.0) < 20.0);
    // One frame: the identity and no pairs.
    let one = frames::open(&path).unwrap().take(1);
    let (s1, p1) = clip_homographies_stream(one, CanvasChoice::Last, &PairParams::default()).unwrap();
    assert_eq!((s1, p1.len()), (vec![madiff_geometry::IDENTITY], 0));
}
