//! Properties of the synthetic world as a whole: determinism, ground-truth consistency, and
//! the "hard in the right way" properties the brief asks for.

use madiff_linalg::homography::apply as apply_homography;
use madiff_synth::{generate, HeadSpeed, SynthClip, SynthConfig};

fn small(clips: usize, seed: u64) -> SynthConfig {
    SynthConfig { clips, seed, width: 160, height: 90, frames: 40, ..Default::default() }
}

fn clips(n: usize, seed: u64) -> Vec<SynthClip> {
    generate(&small(n, seed)).unwrap()
}

#[test]
fn same_seed_same_clips_other_seed_other_clips() {
    let a = clips(3, 7);
    let b = clips(3, 7);
    let c = clips(3, 8);
    for (x, y) in a.iter().zip(&b) {
        assert_eq!(x.id, y.id);
        assert_eq!(x.hands_local, y.hands_local);
        assert_eq!(x.homographies, y.homographies);
        assert!(x.frames.iter().zip(&y.frames).all(|(f, g)| f.as_raw() == g.as_raw()));
    }
    assert_ne!(a[0].hands_local, c[0].hands_local);
    assert_ne!(a[0].frames[0].as_raw(), c[0].frames[0].as_raw());
}

#[test]
fn true_homography_maps_local_track_onto_canvas_track() {
    for clip in clips(8, 1) {
        let h0 = clip.homographies[0];
        for (i, row) in h0.iter().enumerate() {
            for (j, &v) in row.iter().enumerate() {
                assert!((v - if i == j { 1.0 } else { 0.0 }).abs() < 1e-9, "H_0 is not the identity");
            }
        }
        for ((h, l), c) in clip.homographies.iter().zip(&clip.hands_local).zip(&clip.hands_canvas) {
            let m = apply_homography(h, *l).unwrap();
            assert!((m[0] - c[0]).abs() < 1e-6 && (m[1] - c[1]).abs() < 1e-6, "{m:?} vs {c:?}");
        }
        // The canvas track is also the palm's plane point seen by camera 0.
        let k = clip.intrinsics;
        for (p, c) in clip.palm_plane.iter().zip(&clip.hands_canvas) {
            let q = madiff_synth::camera::project(&clip.poses[0], &k, [p[0], p[1], 0.0]).unwrap();
            assert!((q[0] - c[0]).abs() < 1e-9 && (q[1] - c[1]).abs() < 1e-9);
        }
    }
}

/// Bilinear grey value of `img` at `(x, y)`, `None` outside.
fn grey_at(img: &image::RgbImage, x: f64, y: f64) -> Option<f64> {
    let (w, h) = (img.width() as f64, img.height() as f64);
    if x < 0.0 || y < 0.0 || x > w - 2.0 || y > h - 2.0 {
        return None;
    }
    let (x0, y0) = (x.floor() as u32, y.floor() as u32);
    let (ax, ay) = (x - x0 as f64, y - y0 as f64);
    let g = |u: u32, v: u32| {
        let p = img.get_pixel(u, v).0;
        (p[0] as f64 + p[1] as f64 + p[2] as f64) / 3.0
    };
    let top = g(x0, y0) * (1.0 - ax) + g(x0 + 1, y0) * ax;
    let bot = g(x0, y0 + 1) * (1.0 - ax) + g(x0 + 1, y0 + 1) * ax;
    Some(top * (1.0 - ay) + bot * ay)
}

#[test]
fn frames_are_rendered_through_the_true_homographies() {
    // Warping a later frame's pixels into frame 0 with the true H matches frame 0's content far
    // better than assuming no head motion (pixels on the hands differ either way).
    let set = generate(&SynthConfig {
        clips: 12,
        seed: 3,
        width: 160,
        height: 90,
        frames: 20,
        ..Default::default()
    })
    .unwrap();
    let mut tested = 0;
    for clip in set.iter().filter(|c| c.head_speed != HeadSpeed::Still) {
        let last = clip.frames.len() - 1;
        let (f0, fk, h) = (&clip.frames[0], &clip.frames[last], clip.homographies[last]);
        let (mut err_h, mut err_id, mut n) = (Vec::new(), Vec::new(), 0);
        for y in (4..60).step_by(3) {
            for x in (4..156).step_by(3) {
                let v = fk.get_pixel(x, y).0;
                let g = (v[0] as f64 + v[1] as f64 + v[2] as f64) / 3.0;
                let m = apply_homography(&h, [x as f64, y as f64]).unwrap();
                if let (Some(a), Some(b)) = (grey_at(f0, m[0], m[1]), grey_at(f0, x as f64, y as f64)) {
                    err_h.push((a - g).abs());
                    err_id.push((b - g).abs());
                    n += 1;
                }
            }
        }
        if n < 200 {
            continue;
        }
        err_h.sort_by(f64::total_cmp);
        err_id.sort_by(f64::total_cmp);
        let (med_h, med_id) = (err_h[n / 2], err_id[n / 2]);
        println!(
            "{}: median |frame_k(H x) - frame_0| {med_h:.2} grey levels vs {med_id:.2} with no motion",
            clip.id
        );
        assert!(med_h < 4.0, "{}: median error {med_h} through the true H", clip.id);
        if med_id > 6.0 {
            assert!(med_h < 0.5 * med_id, "{}: {med_h} vs identity {med_id}", clip.id);
        }
        tested += 1;
    }
    assert!(tested >= 4, "only {tested} clips tested");
}

/// Constant-velocity extrapolation of the observed canvas track (last observed velocity),
/// mean distance to the future canvas track, in pixels.
fn cvh_error(clip: &SynthClip, n_obs: usize) -> f64 {
    let t = &clip.hands_canvas;
    let v = [t[n_obs - 1][0] - t[n_obs - 2][0], t[n_obs - 1][1] - t[n_obs - 2][1]];
    let fut = &t[n_obs..];
    fut.iter()
        .enumerate()
        .map(|(j, p)| {
            let k = (j + 1) as f64;
            let q = [t[n_obs - 1][0] + v[0] * k, t[n_obs - 1][1] + v[1] * k];
            ((p[0] - q[0]).powi(2) + (p[1] - q[1]).powi(2)).sqrt()
        })
        .sum::<f64>()
        / fut.len() as f64
}

#[test]
fn constant_velocity_is_clearly_wrong() {
    let set = clips(30, 5);
    let n_obs = (40.0f64 * 0.6).floor() as usize;
    let errs: Vec<f64> = set.iter().map(|c| cvh_error(c, n_obs)).collect();
    let mean = errs.iter().sum::<f64>() / errs.len() as f64;
    // Displacement of the hand over the future, for scale.
    let travel: f64 = set
        .iter()
        .map(|c| {
            let (a, b) = (c.hands_canvas[n_obs - 1], c.hands_canvas[39]);
            ((a[0] - b[0]).powi(2) + (a[1] - b[1]).powi(2)).sqrt()
        })
        .sum::<f64>()
        / set.len() as f64;
    println!("CVH mean error {mean:.2} px, mean future travel {travel:.2} px (160x90 frames)");
    // 160 px wide frames: a mean CVH error of several pixels, comparable to the future travel.
    assert!(mean > 4.0, "CVH mean error {mean} px (future travel {travel} px)");
    assert!(errs.iter().filter(|&&e| e > 2.0).count() > set.len() / 2, "{errs:?}");
}

#[test]
fn the_past_track_points_at_a_distractor_often() {
    // The direction of the last observed motion is at least as well aligned with some distractor
    // as with the target in a large share of clips: the past alone does not identify the target.
    let set = clips(40, 9);
    let n_obs = 24;
    let mut ambiguous = 0;
    for c in &set {
        let p = &c.palm_plane;
        let here = p[n_obs - 1];
        let dir = [here[0] - p[n_obs - 4][0], here[1] - p[n_obs - 4][1]];
        let cos = |t: [f64; 2]| {
            let d = [t[0] - here[0], t[1] - here[1]];
            (d[0] * dir[0] + d[1] * dir[1]) / ((d[0].hypot(d[1])) * dir[0].hypot(dir[1])).max(1e-12)
        };
        let target = cos(c.target_plane);
        if c.distractors_plane.iter().any(|&d| cos(d) >= target) {
            ambiguous += 1;
        }
    }
    println!(
        "past direction at least as aligned with a distractor as with the target: {ambiguous}/{}",
        set.len()
    );
    assert!(ambiguous * 4 >= set.len(), "only {ambiguous}/{} clips ambiguous", set.len());
    assert!(ambiguous < set.len(), "the target is never the best aligned: the hand never turns to it");
}

#[test]
fn egomotion_moves_the_local_track() {
    let set = clips(30, 4);
    let moving: Vec<f64> = set
        .iter()
        .filter(|c| c.head_speed == HeadSpeed::FastTurn)
        .map(|c| {
            let (l, k) = (c.hands_local[39], c.hands_canvas[39]);
            (l[0] - k[0]).hypot(l[1] - k[1])
        })
        .collect();
    assert!(!moving.is_empty());
    let mean = moving.iter().sum::<f64>() / moving.len() as f64;
    println!(
        "fast-turning heads: mean |local - canvas| at the last frame {mean:.2} px over {} clips",
        moving.len()
    );
    assert!(mean > 5.0, "fast-turning heads shift the last local point by only {mean} px");
}

#[test]
fn target_and_start_are_visible_and_affordance_is_normalised() {
    for c in clips(20, 6) {
        let k = c.intrinsics;
        let t = madiff_synth::camera::project(&c.poses[0], &k, [c.target_plane[0], c.target_plane[1], 0.0])
            .unwrap();
        assert!(t[0] > 0.0 && t[1] > 0.0 && t[0] < 160.0 && t[1] < 90.0, "{}: target at {t:?}", c.id);
        let s = c.hands_local[0];
        assert!(s[1] > 0.8 * 90.0 && s[1] < 90.0, "{}: hand starts at {s:?}", c.id);
        assert!(c.affordance.len() >= 3);
        assert!(c.affordance.iter().all(|a| (0.0..=1.0).contains(&a[0]) && (0.0..=1.0).contains(&a[1])));
        let a = c.affordance[0];
        assert!(
            (a[0] * 160.0 - t[0]).hypot(a[1] * 90.0 - t[1]) < 15.0,
            "{}: contact far from the target",
            c.id
        );
    }
}

#[test]
fn verbs_splits_and_hands_all_occur() {
    let set = clips(60, 2);
    for verb in madiff_synth::Verb::ALL {
        assert!(set.iter().any(|c| c.verb == verb), "{verb:?} missing");
    }
    for split in madiff_synth::Split::ALL {
        assert!(set.iter().any(|c| c.split == split), "{split:?} missing");
    }
    assert!(
        set.iter().any(|c| c.hand == madiff_data::Hand::Left)
            && set.iter().any(|c| c.hand == madiff_data::Hand::Right)
    );
    for c in &set {
        assert_eq!(
            madiff_synth::layout::split_of(c.scene, c.record.rsplit('_').next().unwrap().parse().unwrap()),
            Some(c.split)
        );
        assert_eq!(c.split == madiff_synth::Split::TestUnseen, c.scene >= 13);
    }
}

#[test]
fn rendered_palm_sits_close_to_the_tracked_point() {
    // The palm is drawn PALM_HEIGHT above its plane point; in the image that is a small offset.
    let mut offsets = Vec::new();
    for c in clips(10, 12) {
        for (i, p) in c.palm_plane.iter().enumerate() {
            let k = c.intrinsics;
            let up =
                madiff_synth::camera::project(&c.poses[i], &k, [p[0], p[1], madiff_synth::hand::PALM_HEIGHT])
                    .unwrap();
            let l = c.hands_local[i];
            offsets.push((up[0] - l[0]).hypot(up[1] - l[1]));
        }
    }
    offsets.sort_by(f64::total_cmp);
    let median = offsets[offsets.len() / 2];
    println!("rendered palm centre vs tracked point: median {median:.2} px at 160x90");
    assert!(median < 2.0, "{median}");
}
