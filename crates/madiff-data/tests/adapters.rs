//! Every adapter on its fixture (written by `scripts/make_data_fixtures.py`), checked field by
//! field against values computed by hand from the fixture's definition.

use madiff_data::{load, Canvas, Clip, FeatureRef, Format, FrameSource, Hand, LoadOptions, Split};
use std::path::PathBuf;

fn fixture(name: &str) -> PathBuf {
    PathBuf::from(env!("CARGO_MANIFEST_DIR")).join("tests").join("fixtures").join(name)
}

fn clips(format: Format, root: &str, split: Split) -> Vec<Clip> {
    load(format, &fixture(root), split, &LoadOptions::default()).unwrap()
}

#[track_caller]
fn assert_points(got: &[[f32; 2]], want: &[[f64; 2]]) {
    assert_eq!(got.len(), want.len(), "number of points");
    for (i, (g, w)) in got.iter().zip(want).enumerate() {
        assert!(
            (g[0] as f64 - w[0]).abs() < 1e-6 && (g[1] as f64 - w[1]).abs() < 1e-6,
            "point {i}: got {g:?}, want {w:?}"
        );
    }
}

fn shift(tx: f64, ty: f64) -> [[f64; 3]; 3] {
    [[1.0, 0.0, tx], [0.0, 1.0, ty], [0.0, 0.0, 1.0]]
}

#[track_caller]
fn assert_homographies(got: &[[[f64; 3]; 3]], want: &[[[f64; 3]; 3]]) {
    assert_eq!(got.len(), want.len());
    for (k, (g, w)) in got.iter().zip(want).enumerate() {
        for r in 0..3 {
            for c in 0..3 {
                assert!(
                    (g[r][c] - w[r][c]).abs() < 1e-9,
                    "homography {k} [{r}][{c}]: {} vs {}",
                    g[r][c],
                    w[r][c]
                );
            }
        }
    }
}

// --- EgoPAT3D-DT --------------------------------------------------------------------------

#[test]
fn egopat3d_train_truncates_to_40_and_normalises_by_960x540() {
    let c = clips(Format::EgoPat3d, "egopat3d", Split::Train);
    // Scene 3 record 7 is not a training record (scenes 3, 5, 6 train on records 1–6).
    assert_eq!(c.len(), 1);
    let c = &c[0];
    let name = "c1_s10_e54_sx100_sy200_ex300_ey250";
    assert_eq!(c.id, format!("1/bathroomCabinet_1/{name}"));
    assert_eq!((c.n_valid(), c.n_obs), (40, 24));
    assert_eq!(c.frame_size, (960, 540));
    assert_eq!(c.canvas, Canvas::Local);
    assert_eq!(c.hand, None);
    assert_eq!(c.verb, None);
    assert!(c.affordance.is_empty());
    assert_eq!(c.frame_ids, (0..40).collect::<Vec<u32>>());
    assert!(c.point_valid.iter().all(|&v| v));
    // traj2d = (96 + 9.6k, 54 + 5.4k) px → (0.1 + 0.01k, 0.1 + 0.01k).
    let want: Vec<[f64; 2]> = (0..40).map(|k| [0.1 + 0.01 * k as f64, 0.1 + 0.01 * k as f64]).collect();
    assert_points(&c.points, &want);
    // Motion file: frame k → first frame shifts by (k, −k/2).
    let want_h: Vec<_> = (0..40).map(|k| shift(k as f64, -0.5 * k as f64)).collect();
    assert_homographies(c.homographies.as_ref().unwrap(), &want_h);
    assert_eq!(c.features, None);
    let root = fixture("egopat3d");
    assert_eq!(
        c.frames,
        Some(FrameSource::Video {
            path: root.join(format!("video_clips_hand/1/bathroomCabinet_1/{name}.mp4")),
            frames: (0..40).collect()
        })
    );
}

#[test]
fn egopat3d_val_honours_num_preserve_and_scene_exceptions() {
    let c = clips(Format::EgoPat3d, "egopat3d", Split::Val);
    let ids: Vec<&str> = c.iter().map(|c| c.id.as_str()).collect();
    assert_eq!(
        ids,
        [
            "1/bathroomCabinet_8/c2_s0_e11_sx0_sy540_ex528_ey243",
            "3/kitchenCounter_7/c5_s1_e8_sx480_sy270_ex480_ey270"
        ]
    );
    // 12 stored frames, num_preserve 10: n = 10, n_obs = 6; (48k, 540 − 27k) px.
    assert_eq!((c[0].n_valid(), c[0].n_obs), (10, 6));
    let want: Vec<[f64; 2]> = (0..10).map(|k| [0.05 * k as f64, 1.0 - 0.05 * k as f64]).collect();
    assert_points(&c[0].points, &want);
    assert_eq!(c[0].homographies, None);
    assert_eq!(c[0].frames, None);
    assert_eq!((c[1].n_valid(), c[1].n_obs), (8, 4));
    assert_points(&c[1].points, &[[0.5, 0.5]; 8]);
}

#[test]
fn egopat3d_test_has_frames_folder_and_glip_handle() {
    let c = clips(Format::EgoPat3d, "egopat3d", Split::Test);
    // Scene 5 tests on records 8, 9 (record 10 excluded); scene 8 is never used.
    assert_eq!(c.len(), 1);
    let c = &c[0];
    let name = "c4_s3_e9_sx960_sy0_ex900_ey30";
    assert_eq!(c.id, format!("5/microwave_8/{name}"));
    assert_eq!((c.n_valid(), c.n_obs), (7, 4));
    let want: Vec<[f64; 2]> =
        (0..7).map(|k| [(960.0 - 10.0 * k as f64) / 960.0, 5.0 * k as f64 / 540.0]).collect();
    assert_points(&c.points, &want);
    let root = fixture("egopat3d");
    let dir = root.join(format!("video_clips_hand/5/microwave_8/{name}"));
    assert_eq!(c.frames, Some(FrameSource::Files((0..7).map(|i| dir.join(format!("{i:05}.png"))).collect())));
    let visual = root.join(format!("glip_feats/video_clips_hand__5__microwave_8__{name}.npy"));
    assert_eq!(c.features, Some(FeatureRef { path: visual.clone(), frames: 0..7 }));
    let (rows, shape) = madiff_data::features::load_features(c.features.as_ref().unwrap()).unwrap();
    assert_eq!(shape, [2, 7, 12]);
    assert_eq!(rows.len(), 7 * 168);
    assert_eq!((rows[0], rows[7 * 168 - 1]), (0.0, (7 * 168 - 1) as f32));
}

#[test]
fn egopat3d_unseen_scenes_and_alias() {
    let c = clips(Format::EgoPat3d, "egopat3d", "test_novel".parse().unwrap());
    let ids: Vec<&str> = c.iter().map(|c| c.id.as_str()).collect();
    // Scene 14 record 1 is excluded from the unseen split.
    assert_eq!(
        ids,
        ["13/shelf_3/c10_s0_e5_sx480_sy270_ex480_ey405", "14/table_2/c9_s0_e2_sx192_sy108_ex384_ey216"]
    );
    assert_eq!((c[0].n_valid(), c[0].n_obs), (6, 3));
    let want: Vec<[f64; 2]> = (0..6).map(|k| [0.5, 0.5 + 0.05 * k as f64]).collect();
    assert_points(&c[0].points, &want);
    assert_eq!((c[1].n_valid(), c[1].n_obs), (3, 1));
    assert_points(&c[1].points, &[[0.2, 0.2], [0.3, 0.3], [0.4, 0.4]]);
}

// --- H2O-PT -------------------------------------------------------------------------------

const FX: f64 = 636.6593;
const FY: f64 = 636.2520;
const CX: f64 = 635.2839;
const CY: f64 = 366.8740;

/// Hand computation for a camera translated by `shift` along world x (no rotation).
fn h2o_expected(x: f64, y: f64, z: f64, shift: f64) -> [f64; 2] {
    let u = ((x - shift) * FX / (z + 1e-6) + CX).clamp(0.0, 1279.0).floor();
    let v = (y * FY / (z + 1e-6) + CY).clamp(0.0, 719.0).floor();
    [u / 1280.0, v / 720.0]
}

#[test]
fn h2o_test_windows_projection_and_reanchored_motion() {
    let c = clips(Format::H2o, "h2o", Split::Test);
    let ids: Vec<&str> = c.iter().map(|c| c.id.as_str()).collect();
    // Left first (40-frame segment → one window), then right: 80 frames → starts 0 and 15
    // (absolute 100, 115); 70 frames → one window (absolute 200).
    assert_eq!(
        ids,
        ["sub1_h1_0/left/0", "sub1_h1_0/right/100", "sub1_h1_0/right/115", "sub1_h1_0/right/200"]
    );
    let lens: Vec<(usize, usize)> = c.iter().map(|c| (c.n_valid(), c.n_obs)).collect();
    assert_eq!(lens, [(40, 24), (64, 38), (64, 38), (64, 38)]);
    let hands: Vec<Option<Hand>> = c.iter().map(|c| c.hand).collect();
    assert_eq!(hands, [Some(Hand::Left), Some(Hand::Right), Some(Hand::Right), Some(Hand::Right)]);
    for clip in &c {
        assert_eq!(clip.frame_size, (1280, 720));
        assert_eq!(clip.canvas, Canvas::Local);
        assert!(clip.point_valid.iter().all(|&v| v));
    }
    // Literal check of the first left point: u = −0.2·fx/0.500001 + cx = 380.62 → 380;
    // v = 0.05·fy/0.500001 + cy = 430.50 → 430.
    assert_points(&c[0].points[..1], &[[380.0 / 1280.0, 430.0 / 720.0]]);
    let left: Vec<[f64; 2]> = (0..40).map(|t| h2o_expected(-0.2 + 0.01 * t as f64, 0.05, 0.5, 0.0)).collect();
    assert_points(&c[0].points, &left);
    // Right segment 1: x = −1 + 0.025 t, z = 0.4, camera shifted +0.1: clipped at both borders.
    for (clip, ps) in [(&c[1], 0usize), (&c[2], 15)] {
        let want: Vec<[f64; 2]> =
            (ps..ps + 64).map(|t| h2o_expected(-1.0 + 0.025 * t as f64, 0.05, 0.4, 0.1)).collect();
        assert_points(&clip.points, &want);
    }
    assert_eq!(c[1].points[0][0], 0.0);
    assert_eq!(c[2].points[63][0], 1279.0 / 1280.0);
    assert_eq!(c[1].frame_ids, (100..164).collect::<Vec<u32>>());
    assert_eq!(c[2].frame_ids, (115..179).collect::<Vec<u32>>());
    assert_eq!(c[3].frame_ids, (200..264).collect::<Vec<u32>>());
    // Motion H_t shifts by (t, 2t); re-anchored at the window start: (j, 2j).
    for clip in &c {
        let n = clip.n_valid();
        let want: Vec<_> = (0..n).map(|j| shift(j as f64, 2.0 * j as f64)).collect();
        assert_homographies(clip.homographies.as_ref().unwrap(), &want);
    }
}

#[test]
fn h2o_train_and_val_and_no_unseen() {
    let c = clips(Format::H2o, "h2o", Split::Train);
    assert_eq!(c.len(), 1);
    assert_eq!(c[0].id, "sub2_h2_1/right/5");
    assert_eq!((c[0].n_valid(), c[0].n_obs), (10, 6));
    assert_points(&c[0].points, &[[635.0 / 1280.0, 430.0 / 720.0]; 10]);
    assert_eq!(c[0].homographies, None);
    assert!(clips(Format::H2o, "h2o", Split::Val).is_empty());
    let e = load(Format::H2o, &fixture("h2o"), Split::TestUnseen, &LoadOptions::default()).unwrap_err();
    assert!(e.to_string().contains("unseen"), "{e}");
}

// --- EK100 --------------------------------------------------------------------------------

const RIGHT_PH: [f64; 2] = [0.75, 1.5];
const LEFT_PH: [f64; 2] = [0.25, 1.5];

#[test]
fn ek100_train_uid_sampling_boxes_and_labels() {
    let c = clips(Format::Ek100, "ek100", Split::Train);
    // uid 1 starts too early (t0 < 0) and uid 2 is unlabelled: only uid 0, right then left.
    assert_eq!(c.len(), 2);
    let (r, l) = (&c[0], &c[1]);
    assert_eq!(
        (r.id.as_str(), r.hand, l.id.as_str(), l.hand),
        ("0", Some(Hand::Right), "0", Some(Hand::Left))
    );
    for x in [r, l] {
        assert_eq!((x.n_valid(), x.n_obs), (14, 10));
        assert_eq!(x.frame_size, (456, 256));
        assert_eq!(x.canvas, Canvas::Last);
        assert_eq!(x.verb.as_deref(), Some("open"));
        // s = 601 at 59.94 fps: t0 = 600/59.94 − 1; frame = floor(t_k·59.94) + 1; future from
        // the 9-frame label window 541…549 with step (9−1)//4 = 2.
        assert_eq!(x.frame_ids, [406, 421, 436, 451, 466, 481, 496, 511, 526, 541, 543, 545, 547, 549]);
        assert_points(&x.affordance, &[[100.0 / 456.0, 50.0 / 256.0], [110.0 / 456.0, 60.0 / 256.0]]);
        // Past: cache k → first observed shifts x by 4k, re-based to the last: 4k − 36.
        // Future: label homography[2j] shifts by (4j, −2j).
        let mut want_h: Vec<_> = (0..10).map(|k| shift(4.0 * k as f64 - 36.0, 0.0)).collect();
        want_h.extend((1..=4).map(|j| shift(4.0 * j as f64, -2.0 * j as f64)));
        assert_homographies(x.homographies.as_ref().unwrap(), &want_h);
    }
    // Right past: box centre x = 0.15 + 0.02 i, y = 0.3, mapped by (4i − 36) px.
    let mut want: Vec<[f64; 2]> =
        (0..9).map(|i| [0.15 + 0.02 * i as f64 + (4.0 * i as f64 - 36.0) / 456.0, 0.3]).collect();
    // Label track (228 + 4k, 128 − 2k) at k = 0, 2, 4, 6, 8.
    want.extend((0..5).map(|j| [(228.0 + 8.0 * j as f64) / 456.0, (128.0 - 4.0 * j as f64) / 256.0]));
    assert_points(&r.points, &want);
    assert!(r.point_valid.iter().all(|&v| v));
    // Left past: boxes on even steps only; no LEFT track in the label.
    let mut want = Vec::new();
    let mut valid = Vec::new();
    for i in 0..9 {
        if i % 2 == 0 {
            want.push([0.65 + (4.0 * i as f64 - 36.0) / 456.0, 0.7]);
            valid.push(true);
        } else {
            want.push(LEFT_PH);
            valid.push(false);
        }
    }
    want.extend([LEFT_PH; 5]);
    valid.extend([false; 5]);
    assert_points(&l.points, &want);
    assert_eq!(l.point_valid, valid);
}

#[test]
fn ek100_val_real_fps_validity_and_compat_option() {
    let c = clips(Format::Ek100, "ek100", Split::Val);
    // Validation uids continue after the 3 train rows: 3, 4; only 3 is labelled.
    assert_eq!(c.len(), 2);
    let (r, l) = (&c[0], &c[1]);
    assert_eq!(r.id, "3");
    assert_eq!(r.verb.as_deref(), Some("put"));
    // P01_101 runs at 50 fps: s = 301 → t0 = 5.0.
    assert_eq!(r.frame_ids, [138, 151, 163, 176, 188, 201, 213, 226, 238, 251, 247, 253, 259, 265]);
    let mut want = vec![RIGHT_PH; 9];
    want.extend((0..5).map(|k| [0.1 * k as f64, 0.1 * k as f64]));
    assert_points(&r.points, &want);
    assert_eq!(r.point_valid, [[false; 9].as_slice(), &[true; 5]].concat());
    assert_eq!(r.future_valid(), [true; 4]);
    // Left (400 + 20k, 200): x ≥ 456 px leaves the image from k = 3.
    let mut want = vec![LEFT_PH; 9];
    want.extend((0..5).map(|k| [(400.0 + 20.0 * k as f64) / 456.0, 200.0 / 256.0]));
    assert_points(&l.points, &want);
    assert_eq!(l.future_valid(), [true, true, false, false]);
    assert_eq!(r.homographies, None, "no past homography cache for the validation video");
    assert_points(&r.affordance, &[[0.5, 0.5]]);
    // The reference's hard-coded 60 fps: t0 = 300/60 − 1 = 4.
    let opts = LoadOptions { ek_fps_compat: true, ..LoadOptions::default() };
    let c = load(Format::Ek100, &fixture("ek100"), Split::Val, &opts).unwrap();
    assert_eq!(c[0].frame_ids[..10], [106, 121, 136, 151, 166, 181, 196, 211, 226, 241]);
}

#[test]
fn ek100_test_is_the_eval_label_split() {
    let c = clips(Format::Ek100, "ek100", Split::Test);
    assert_eq!(c.len(), 2);
    let (r, l) = (&c[0], &c[1]);
    assert_eq!((r.id.as_str(), r.verb.as_deref()), ("4", Some("cut")));
    // s = 451 at 50 fps: t0 = 8.0; no label file → future frames from the 4 fps times.
    assert_eq!(r.frame_ids, [288, 301, 313, 326, 338, 351, 363, 376, 388, 401, 413, 426, 438, 451]);
    let mut want = vec![RIGHT_PH; 9];
    want.extend([[0.5, 0.5], [0.55, 0.5], [0.6, 0.5], [0.65, 0.5], [0.7, 0.5]]);
    assert_points(&r.points, &want);
    assert_eq!(r.future_valid(), [true; 4]);
    assert_points(&l.points, &[LEFT_PH; 14]);
    assert_eq!(l.point_valid, [false; 14]);
    assert_points(&r.affordance, &[[0.7, 0.5], [0.72, 0.52], [0.74, 0.54]]);
}

// --- EK55 / EGTEA -------------------------------------------------------------------------

#[test]
fn ek55_rulstm_splits_and_eval() {
    let c = clips(Format::Ek55, "ek55", Split::Train);
    // RULSTM training uids 10, 12; only 10 is labelled.
    assert_eq!(c.len(), 2);
    let (r, l) = (&c[0], &c[1]);
    assert_eq!((r.id.as_str(), r.verb.as_deref()), ("10", Some("open")));
    // 60 fps from EPIC_video_info.csv; s = 301 → t0 = 4.
    assert_eq!(r.frame_ids, [106, 121, 136, 151, 166, 181, 196, 211, 226, 241, 247, 253, 259, 265]);
    assert_points(&r.points[9..], &[[0.5, 0.5]; 5]);
    assert_points(&l.points[9..], &[[0.25, 0.25], [0.25, 0.375], [0.25, 0.5], [0.25, 0.625], [0.25, 0.75]]);
    assert_eq!(l.future_valid(), [true; 4]);
    assert_points(&r.affordance, &[[0.0, 0.0]]);

    let c = clips(Format::Ek55, "ek55", Split::Val);
    assert_eq!(c.len(), 2);
    assert_eq!(c[0].id, "11");
    // s = 481 → t0 = 7: frames 420 − 15(10 − k) + 1.
    assert_eq!(c[0].frame_ids, [286, 301, 316, 331, 346, 361, 376, 391, 406, 421, 367, 373, 379, 385]);
    assert_eq!(c[0].point_valid, [false; 14], "label without hands");
    assert!(c[0].affordance.is_empty());

    let c = clips(Format::Ek55, "ek55", Split::Test);
    assert_eq!(c.len(), 2);
    let (r, l) = (&c[0], &c[1]);
    assert_eq!((r.id.as_str(), r.verb.as_deref()), ("12", Some("wash")));
    // s = 721 → t0 = 11; future floor((11 + j/4)·60) + 1.
    assert_eq!(r.frame_ids, [526, 541, 556, 571, 586, 601, 616, 631, 646, 661, 676, 691, 706, 721]);
    assert_eq!(r.point_valid, [false; 14]);
    assert_points(&l.points[9..], &[[0.1, 0.9]; 5]);
    assert_eq!(l.future_valid(), [true; 4]);
    assert_points(&l.affordance, &[[0.2, 0.8]]);
}

#[test]
fn egtea_test_at_24_fps_and_unknown_splits_are_errors() {
    let c = clips(Format::Egtea, "egtea", Split::Test);
    // uid 5 has eval labels but no csv row: skipped.
    assert_eq!(c.len(), 2);
    let (r, l) = (&c[0], &c[1]);
    assert_eq!((r.id.as_str(), r.verb.as_deref()), ("0", Some("6")));
    // s = 145 at 24 fps: t0 = 5; past 121 − 6(10 − k); future floor((5 + j/4)·24) + 1.
    assert_eq!(r.frame_ids, [67, 73, 79, 85, 91, 97, 103, 109, 115, 121, 127, 133, 139, 145]);
    assert_points(&r.points[9..], &[[0.25, 0.75]; 5]);
    assert_eq!(r.future_valid(), [true; 4]);
    assert_points(&l.points[9..], &[[1.2, 0.5]; 5]);
    assert_eq!(l.future_valid(), [false; 4], "x = 1.2 is outside the canvas");
    assert_points(&r.affordance, &[[0.3, 0.7], [0.31, 0.71]]);
    assert_eq!(r.frames, None);
    let e = load(Format::Egtea, &fixture("egtea"), Split::Train, &LoadOptions::default()).unwrap_err();
    assert!(e.to_string().contains("only the test split"), "{e}");
    let opts = LoadOptions { egtea_fps: 30.0, ..LoadOptions::default() };
    let c = load(Format::Egtea, &fixture("egtea"), Split::Test, &opts).unwrap();
    // t0 = 144/30 − 1 = 3.8: last observed frame floor(3.8·30) + 1 = 115.
    assert_eq!(c[0].frame_ids[9], 115);
}

// --- Synth / user -------------------------------------------------------------------------

#[test]
fn synth_joins_manifest_labels_and_frame_size() {
    let c = clips(Format::Synth, "synth", Split::Train);
    assert_eq!(c.len(), 1);
    let c0 = &c[0];
    assert_eq!(c0.id, "1/room_1/c0");
    assert_eq!((c0.hand, c0.verb.as_deref()), (Some(Hand::Right), Some("reach")));
    assert_eq!(c0.frame_size, (320, 180));
    assert_eq!((c0.n_valid(), c0.n_obs), (10, 6));
    let want: Vec<[f64; 2]> = (0..10).map(|k| [0.1 + 0.05 * k as f64, 0.1 + 0.05 * k as f64]).collect();
    assert_points(&c0.points, &want);
    assert_points(&c0.affordance, &[[0.5, 0.25], [0.55, 0.3]]);
    let u = clips(Format::Synth, "synth", Split::TestUnseen);
    assert_eq!((u.len(), u[0].id.as_str(), u[0].hand, u[0].n_obs), (1, "13/room_1/c1", Some(Hand::Left), 3));
    assert_points(&u[0].points, &[[0.5, 0.5]; 5]);
    // The EgoPAT3D-DT adapter on the synthetic root: manifest frame size, hard-coded splits.
    let e = clips(Format::EgoPat3d, "synth", Split::Train);
    assert_eq!((e.len(), e[0].frame_size, e[0].verb.as_deref()), (1, (320, 180), None));
    assert_points(&e[0].points, &want);
}

#[test]
fn user_folders_csv_with_frames_and_json() {
    let c = clips(Format::User, "user/with_frames", Split::Test);
    assert_eq!(c.len(), 1);
    let c = &c[0];
    assert_eq!(c.id, "with_frames");
    assert_eq!(c.frame_size, (16, 8), "from the first image's header");
    assert_eq!((c.n_valid(), c.n_obs, c.canvas), (3, 3, Canvas::Local));
    assert_eq!(c.frame_ids, [0, 2, 3]);
    assert_points(&c.points, &[[0.25, 0.25], [0.5, 0.5], [0.75, 0.75]]);
    let dir = fixture("user/with_frames/frames");
    assert_eq!(
        c.frames,
        Some(FrameSource::Files(["img_000.png", "img_002.png", "img_003.png"].map(|f| dir.join(f)).to_vec()))
    );
    let j = &clips(Format::User, "user/json_only", Split::Test)[0];
    assert_eq!((j.frame_size, j.hand, j.frames.clone()), ((640, 480), Some(Hand::Left), None));
    assert_eq!(j.frame_ids, [5, 6]);
    assert_points(&j.points, &[[0.5, 0.5], [0.1, 0.1]]);
}

#[test]
fn bad_roots_and_files_name_the_path() {
    let e = load(Format::EgoPat3d, &fixture("nope"), Split::Train, &LoadOptions::default()).unwrap_err();
    assert!(e.to_string().contains("nope") && e.to_string().contains("missing"), "{e}");
    let e = load(Format::H2o, &fixture("egopat3d"), Split::Train, &LoadOptions::default()).unwrap_err();
    assert!(e.to_string().contains("train.txt"), "{e}");
    let e = load(Format::Ek100, &fixture("ek55"), Split::Train, &LoadOptions::default()).unwrap_err();
    assert!(e.to_string().contains("EPIC_100_train.csv"), "{e}");
}
