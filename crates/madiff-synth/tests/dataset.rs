//! The on-disk dataset: EgoPAT3D-DT layout, readable pickles and npy files, manifest schema,
//! byte-identical output for a seed, and the speed of writing it.

use madiff_data::{npy, pickle};
use madiff_synth::{write_dataset, Manifest, SynthConfig};
use std::collections::BTreeMap;
use std::path::Path;

fn all_files(root: &Path) -> BTreeMap<String, Vec<u8>> {
    let mut out = BTreeMap::new();
    let mut stack = vec![root.to_path_buf()];
    while let Some(d) = stack.pop() {
        for e in std::fs::read_dir(&d).unwrap() {
            let p = e.unwrap().path();
            if p.is_dir() {
                stack.push(p);
            } else {
                out.insert(
                    p.strip_prefix(root).unwrap().to_string_lossy().into_owned(),
                    std::fs::read(&p).unwrap(),
                );
            }
        }
    }
    out
}

fn cfg(seed: u64) -> SynthConfig {
    SynthConfig { clips: 6, seed, width: 96, height: 64, frames: 12, ..Default::default() }
}

#[test]
fn layout_files_and_manifest_schema() {
    let dir = tempfile::tempdir().unwrap();
    let m = write_dataset(dir.path(), &cfg(3)).unwrap();
    let json: serde_json::Value =
        serde_json::from_slice(&std::fs::read(dir.path().join("synth_manifest.json")).unwrap()).unwrap();
    assert_eq!(json["frame_size"], serde_json::json!([96, 64]));
    assert_eq!(json["fps"], 30.0);
    assert_eq!(json["seed"], 3);
    let clips = json["clips"].as_array().unwrap();
    assert_eq!(clips.len(), 6);
    for c in clips {
        let keys: Vec<&str> = c.as_object().unwrap().keys().map(String::as_str).collect();
        for k in ["id", "split", "hand", "verb", "affordance", "n_frames", "hands_local", "hands_canvas"] {
            assert!(keys.contains(&k), "manifest clip lacks {k}");
        }
        assert!(["train", "val", "test", "test_unseen"].contains(&c["split"].as_str().unwrap()));
        assert!(["left", "right"].contains(&c["hand"].as_str().unwrap()));
        assert!(["reach", "put", "pull", "shake", "cut"].contains(&c["verb"].as_str().unwrap()));
        assert_eq!(c["n_frames"], 12);
        assert_eq!(c["hands_local"].as_array().unwrap().len(), 12);
        assert_eq!(c["hands_canvas"][0].as_array().unwrap().len(), 2);
    }
    // Read back: equal up to the last bit of JSON float parsing.
    let back = Manifest::read(&dir.path().join("synth_manifest.json")).unwrap();
    assert_eq!(back.clips.len(), m.clips.len());
    for (a, b) in back.clips.iter().zip(&m.clips) {
        assert_eq!(
            (&a.id, &a.split, &a.hand, &a.verb, a.n_frames),
            (&b.id, &b.split, &b.hand, &b.verb, b.n_frames)
        );
        let close = |x: &[[f64; 2]], y: &[[f64; 2]]| {
            x.len() == y.len()
                && x.iter().flatten().zip(y.iter().flatten()).all(|(u, v)| (u - v).abs() < 1e-9)
        };
        assert!(
            close(&a.hands_local, &b.hands_local)
                && close(&a.hands_canvas, &b.hands_canvas)
                && close(&a.affordance, &b.affordance)
        );
    }

    for c in &m.clips {
        let parts: Vec<&str> = c.id.split('/').collect();
        assert_eq!(parts.len(), 3);
        let (scene, record, name) = (parts[0], parts[1], parts[2]);
        let rec: u32 = record.rsplit_once('_').unwrap().1.parse().unwrap();
        let split = madiff_synth::layout::split_of(scene.parse().unwrap(), rec).unwrap();
        assert_eq!(split.label(), c.split);
        // c<id>_s<start>_e<end>_sx<x>_sy<y>_ex<x>_ey<y>
        let fields: Vec<&str> = name.split('_').collect();
        let prefixes = ["c", "s", "e", "sx", "sy", "ex", "ey"];
        assert_eq!(fields.len(), 7, "{name}");
        for (f, p) in fields.iter().zip(prefixes) {
            assert!(f.starts_with(p) && f[p.len()..].parse::<u64>().is_ok(), "{name}: field {f}");
        }
        let s: u64 = fields[1][1..].parse().unwrap();
        let e: u64 = fields[2][1..].parse().unwrap();
        assert_eq!(e - s + 1, 12);

        let root = dir.path();
        let pkl = pickle::read(
            &root.join("trajectory_repair").join(scene).join(record).join(format!("{name}.pkl")),
        )
        .unwrap();
        let t2 = pkl.get("traj2d").and_then(|v| v.as_array()).unwrap();
        assert_eq!(t2.shape, vec![12, 2]);
        assert!(matches!(t2.data, madiff_data::ArrayData::F32(_)));
        let local = t2.to_f64();
        for (i, p) in c.hands_local.iter().enumerate() {
            assert!((local[2 * i] - p[0]).abs() < 1e-3 && (local[2 * i + 1] - p[1]).abs() < 1e-3);
        }
        let t3 = pkl.get("traj3d").and_then(|v| v.as_array()).unwrap();
        assert_eq!(t3.shape, vec![12, 3]);
        assert!(matches!(t3.data, madiff_data::ArrayData::F64(_)));
        assert!(t3.to_f64().chunks(3).all(|p| p[2] > 0.1), "palm in front of the camera");
        assert_eq!(pkl.get("num_preserve"), Some(&madiff_data::Value::Int(12)));

        let odo =
            npy::read(&root.join("odometry").join(scene).join(record).join(format!("{name}.npy"))).unwrap();
        assert_eq!(odo.shape, vec![12, 4, 4]);
        let o = odo.to_f64();
        for (i, v) in o[..16].iter().enumerate() {
            assert_eq!(*v, if i % 5 == 0 { 1.0 } else { 0.0 }, "odometry[0] is the identity");
        }
        let mot = npy::read(
            &root.join("motion_feats").join(format!("video_clips_hand__{scene}__{record}__{name}.npy")),
        )
        .unwrap();
        assert_eq!(mot.shape, vec![12, 3, 3]);
        let h = mot.to_f64();
        for (i, lp) in c.hands_local.iter().enumerate() {
            let m = &h[9 * i..9 * i + 9];
            let w = m[6] * lp[0] + m[7] * lp[1] + m[8];
            let x = (m[0] * lp[0] + m[1] * lp[1] + m[2]) / w;
            let y = (m[3] * lp[0] + m[4] * lp[1] + m[5]) / w;
            assert!((x - c.hands_canvas[i][0]).abs() < 1e-6 && (y - c.hands_canvas[i][1]).abs() < 1e-6);
        }
        for i in 0..12 {
            let f =
                root.join("video_clips_hand").join(scene).join(record).join(name).join(format!("{i:05}.jpg"));
            let img = image::open(&f).unwrap();
            assert_eq!((img.width(), img.height()), (96, 64));
        }
        assert!(!root
            .join("video_clips_hand")
            .join(scene)
            .join(record)
            .join(name)
            .join("00012.jpg")
            .exists());
    }
    // No temporary files are left behind.
    assert!(all_files(dir.path()).keys().all(|k| !k.contains(".tmp")));
}

#[test]
fn same_seed_same_bytes() {
    let (a, b, c) =
        (tempfile::tempdir().unwrap(), tempfile::tempdir().unwrap(), tempfile::tempdir().unwrap());
    write_dataset(a.path(), &cfg(11)).unwrap();
    write_dataset(b.path(), &cfg(11)).unwrap();
    write_dataset(c.path(), &cfg(12)).unwrap();
    let (fa, fb, fc) = (all_files(a.path()), all_files(b.path()), all_files(c.path()));
    assert_eq!(fa.len(), fb.len());
    for (k, v) in &fa {
        assert!(fb.get(k) == Some(v), "{k} differs between two runs with the same seed");
    }
    assert_ne!(fa.get("synth_manifest.json"), fc.get("synth_manifest.json"));
}

#[test]
fn bad_config_and_unwritable_output_are_errors() {
    let dir = tempfile::tempdir().unwrap();
    let bad = SynthConfig { frames: 1, ..cfg(1) };
    let e = write_dataset(dir.path(), &bad).unwrap_err().to_string();
    assert!(e.contains("frames"), "{e}");
    assert!(!dir.path().join("synth_manifest.json").exists());
    let file = dir.path().join("a_file");
    std::fs::write(&file, b"x").unwrap();
    let e = write_dataset(&file.join("sub"), &cfg(1)).unwrap_err().to_string();
    assert!(e.contains("a_file"), "{e}");
}

#[test]
fn the_data_crate_loads_what_is_written() {
    use madiff_data::{load, Format, LoadOptions, Split};
    let dir = tempfile::tempdir().unwrap();
    let cfg = SynthConfig { clips: 10, seed: 4, width: 96, height: 64, frames: 40, ..Default::default() };
    let m = write_dataset(dir.path(), &cfg).unwrap();
    for format in [Format::Synth, Format::EgoPat3d] {
        let mut total = 0;
        for split in [Split::Train, Split::Val, Split::Test, Split::TestUnseen] {
            let clips = load(format, dir.path(), split, &LoadOptions::default())
                .unwrap_or_else(|e| panic!("{format:?} {split:?}: {e}"));
            let expected: Vec<_> = m.clips.iter().filter(|c| c.split == split.name()).collect();
            assert_eq!(clips.len(), expected.len(), "{format:?} {split:?}");
            for clip in &clips {
                let truth = m
                    .clips
                    .iter()
                    .find(|c| c.id == clip.id)
                    .unwrap_or_else(|| panic!("unknown id {}", clip.id));
                assert_eq!(clip.frame_size, (96, 64));
                assert_eq!(clip.n_valid(), 40);
                assert_eq!(clip.n_obs, 24);
                for (p, q) in clip.points.iter().zip(&truth.hands_local) {
                    assert!(
                        (p[0] as f64 - q[0] / 96.0).abs() < 1e-5 && (p[1] as f64 - q[1] / 64.0).abs() < 1e-5,
                        "{}",
                        clip.id
                    );
                }
                let h = clip.homographies.as_ref().expect("motion features found");
                assert_eq!(h.len(), 40);
                if format == Format::Synth {
                    assert_eq!(clip.verb.as_deref(), Some(truth.verb.as_str()));
                    assert_eq!(clip.affordance.len(), truth.affordance.len());
                }
            }
            total += clips.len();
        }
        assert_eq!(total, 10, "{format:?}");
    }
}
