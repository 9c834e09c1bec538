//! The readers on files written by Python (pickle protocols 2–5 with numpy arrays, `np.save`),
//! and our writers read back by Python (ignored unless python3 with numpy is installed).

use madiff_data::pickle::{self, Value};
use madiff_data::{features, npy, oct, usst, ArrayData, NdArray};
use std::path::PathBuf;

fn fixture(name: &str) -> PathBuf {
    PathBuf::from(env!("CARGO_MANIFEST_DIR")).join("tests").join("fixtures").join(name)
}

fn arr(v: &Value, key: &str) -> NdArray {
    v.get(key).and_then(Value::as_array).unwrap_or_else(|| panic!("{key} is not an array")).clone()
}

#[test]
fn numpy_pickles_of_every_protocol() {
    for proto in 2..=5 {
        let v = pickle::read(&fixture(&format!("pickles/numpy_p{proto}.pkl"))).unwrap();
        let a = arr(&v, "f32");
        assert_eq!(
            (a.shape.clone(), a.data),
            (vec![2, 3], ArrayData::F32(vec![0.0, 0.5, 1.0, 1.5, 2.0, 2.5])),
            "p{proto}"
        );
        let a = arr(&v, "f64_fortran");
        assert_eq!(
            (a.shape.clone(), a.data),
            (vec![2, 3], ArrayData::F64(vec![1.0, 2.0, 3.0, 4.0, 5.0, 6.0])),
            "p{proto}"
        );
        assert_eq!(arr(&v, "i64").data, ArrayData::I64(vec![-1, 1 << 40]));
        let a = arr(&v, "i32");
        assert_eq!((a.shape.clone(), a.data), (vec![2, 1], ArrayData::I32(vec![7, -8])));
        assert_eq!(arr(&v, "u8").data, ArrayData::U8(vec![0, 255]));
        assert_eq!(arr(&v, "bool").data, ArrayData::Bool(vec![true, false, true]));
        assert_eq!(arr(&v, "be_f8").data, ArrayData::F64(vec![1.5, -2.25]));
        assert_eq!(arr(&v, "f16").data, ArrayData::F32(vec![1.0, -0.5]));
        assert_eq!(v.get("scalar_f64"), Some(&Value::Float(2.5)));
        assert_eq!(v.get("scalar_i64"), Some(&Value::Int(-3)));
        assert_eq!(v.get("scalar_bool"), Some(&Value::Bool(true)));
        assert_eq!(
            v.get("list"),
            Some(&Value::List(vec![
                Value::Int(1),
                Value::Float(2.5),
                Value::Str("x".into()),
                Value::None,
                Value::Bool(true),
                Value::Bytes(vec![0, 255]),
            ])),
            "p{proto}"
        );
        assert_eq!(
            v.get("tuple"),
            Some(&Value::Tuple(vec![Value::Int(1), Value::Tuple(vec![Value::Int(2), Value::Int(3)])]))
        );
        let nested = v.get("nested").unwrap();
        assert_eq!(nested.get_int(1), Some(&Value::Str("a".into())));
        let deep = arr(nested.get("k").unwrap(), "deep");
        assert_eq!((deep.shape, deep.data), (vec![0, 2], ArrayData::F32(vec![])));
        assert_eq!(v.get("set"), Some(&Value::List(vec![Value::Int(3)])));
        assert_eq!(
            v.get("spline"),
            Some(&Value::Unknown("scipy.interpolate._cubic.CubicHermiteSpline".into()))
        );
        assert!(matches!(v.get("big"), Some(Value::Unknown(_))));
        let shared = v.get("shared").and_then(Value::as_list).unwrap();
        assert_eq!(shared.len(), 2);
        assert_eq!(shared[0], shared[1], "memoised array referenced twice");
        assert_eq!(shared[0].as_array().unwrap().data, ArrayData::F32(vec![1.0, 1.0]));
    }
}

#[test]
fn oct_label_with_scipy_splines_inside() {
    let l = oct::read_label(&fixture("ek100/data/ek100/labels/label_0.pkl")).unwrap();
    assert_eq!(l.frame_indices, (541..550).collect::<Vec<u64>>());
    assert_eq!(l.homography.len(), 9);
    assert_eq!(l.homography[3], [[1.0, 0.0, 6.0], [0.0, 1.0, -3.0], [0.0, 0.0, 1.0]]);
    assert_eq!(l.contact, [[false; 8].as_slice(), &[true]].concat());
    let r = l.right.unwrap();
    assert_eq!(r.traj.len(), 9);
    assert_eq!(r.traj[8], [260.0, 112.0]);
    assert_eq!(r.fill_indices, [0, 2, 4, 6, 8]);
    assert!(l.left.is_none());
    assert_eq!(l.contact_points, [[100.0, 50.0], [110.0, 60.0]]);
    let e = oct::read_eval_labels(&fixture("ek100/data/ek100/ek100_eval_labels.pkl")).unwrap();
    assert_eq!(e.keys().copied().collect::<Vec<_>>(), [4]);
    assert_eq!(e[&4].right.as_ref().unwrap()[4], [0.7, 0.5]);
    assert_eq!(e[&4].norm_contacts.len(), 3);
    assert!(e[&4].left.is_none());
}

#[test]
fn usst_trajectories_and_npy_side_files() {
    let p = fixture("egopat3d/trajectory_repair/1/bathroomCabinet_1/c1_s10_e54_sx100_sy200_ex300_ey250.pkl");
    let t = usst::read_egopat_trajectory(&p).unwrap();
    assert_eq!((t.traj2d.len(), t.traj3d.len(), t.num_preserve), (45, 45, 45));
    assert_eq!(t.traj3d[2], [0.02, -0.04, 0.5]);
    let h = usst::read_h2o_trajectory(&fixture("h2o/traj/sub1_h1_0.pkl")).unwrap();
    assert_eq!((h.left.len(), h.right.len()), (1, 2));
    assert_eq!((h.right[0].start, h.right[0].end, h.right[0].traj3d.len()), (100, 179, 80));
    assert_eq!(h.right[0].cam2world[0][0], [1.0, 0.0, 0.0, 0.1]);
    assert_eq!((h.intrinsics.width, h.intrinsics.height, h.intrinsics.fx), (1280, 720, 636.6593));
    let odo = features::read_odometry(&fixture(
        "egopat3d/odometry/1/bathroomCabinet_1/c1_s10_e54_sx100_sy200_ex300_ey250.npy",
    ))
    .unwrap();
    assert_eq!(odo.len(), 45);
    assert_eq!(odo[44][3], [0.0, 0.0, 0.0, 1.0]);
    let g = features::glip_info(&fixture(
        "egopat3d/glip_feats/video_clips_hand__5__microwave_8__c4_s3_e9_sx960_sy0_ex900_ey30.npy",
    ))
    .unwrap();
    assert_eq!((g.frames, g.frame_shape), (7, [2, 7, 12]));
    // A motion file is not a GLIP file (3-d, float64).
    let m = fixture("h2o/motion_feats/video__sub1_h1_0.npy");
    assert!(features::glip_info(&m).unwrap_err().to_string().contains("video__sub1_h1_0.npy"));
    assert_eq!(npy::read(&m).unwrap().shape, [270, 3, 3]);
}

#[test]
fn corrupt_and_missing_files_name_the_file() {
    let dir = std::env::temp_dir().join(format!("madiff-readers-{}", std::process::id()));
    std::fs::create_dir_all(&dir).unwrap();
    let src = std::fs::read(fixture("pickles/numpy_p4.pkl")).unwrap();
    let cut = dir.join("cut.pkl");
    std::fs::write(&cut, &src[..src.len() / 2]).unwrap();
    let e = pickle::read(&cut).unwrap_err().to_string();
    assert!(e.contains("cut.pkl") && e.contains("pickle"), "{e}");
    let e = npy::read(&dir.join("absent.npy")).unwrap_err().to_string();
    assert!(e.contains("absent.npy") && e.contains("missing"), "{e}");
    // A trajectory pickle without traj2d names the field.
    let p = dir.join("no_traj.pkl");
    pickle::write(&p, &Value::Dict(vec![(Value::Str("traj3d".into()), Value::None)])).unwrap();
    let e = usst::read_egopat_trajectory(&p).unwrap_err().to_string();
    assert!(e.contains("no_traj.pkl") && e.contains("`traj2d`"), "{e}");
    // NaN in a trajectory is rejected.
    let nan = NdArray::from_f32(vec![1, 2], vec![f32::NAN, 0.0]).unwrap();
    pickle::write(&p, &Value::Dict(vec![(Value::Str("traj2d".into()), Value::Array(nan))])).unwrap();
    let e = usst::read_egopat_trajectory(&p).unwrap_err().to_string();
    assert!(e.contains("non-finite"), "{e}");
    std::fs::remove_dir_all(&dir).unwrap();
}

/// Python's `pickle.load` / `np.load` read what our writers produce into real numpy arrays.
#[test]
#[ignore = "needs python3 with numpy"]
fn python_reads_our_pickles_and_npy() {
    let dir = std::env::temp_dir().join(format!("madiff-py-{}", std::process::id()));
    std::fs::create_dir_all(&dir).unwrap();
    let v = Value::Dict(vec![
        (
            Value::Str("traj2d".into()),
            Value::Array(NdArray::from_f32(vec![2, 2], vec![1.0, 2.0, 3.0, 4.5]).unwrap()),
        ),
        (
            Value::Str("h".into()),
            Value::Array(NdArray::from_f64(vec![1, 3, 3], vec![1., 0., 2., 0., 1., 3., 0., 0., 1.]).unwrap()),
        ),
        (
            Value::Str("m".into()),
            Value::Array(NdArray::new(vec![2], ArrayData::Bool(vec![true, false])).unwrap()),
        ),
        (
            Value::Str("i".into()),
            Value::Array(NdArray::new(vec![2], ArrayData::I64(vec![-5, 1 << 40])).unwrap()),
        ),
        (Value::Str("u".into()), Value::Array(NdArray::new(vec![1], ArrayData::U8(vec![200])).unwrap())),
        (Value::Str("num_preserve".into()), Value::Int(40)),
        (
            Value::Int(3),
            Value::List(vec![Value::Float(0.5), Value::Tuple(vec![Value::None, Value::Bytes(vec![1])])]),
        ),
    ]);
    pickle::write(&dir.join("ours.pkl"), &v).unwrap();
    npy::write(
        &dir.join("ours.npy"),
        &NdArray::from_f64(vec![2, 3, 3], (0..18).map(f64::from).collect()).unwrap(),
    )
    .unwrap();
    let script = r#"
import pickle, sys, numpy as np
d = pickle.load(open(sys.argv[1] + '/ours.pkl', 'rb'))
t = d['traj2d']; assert isinstance(t, np.ndarray) and t.dtype == np.float32 and t.shape == (2, 2), t
assert t.tolist() == [[1.0, 2.0], [3.0, 4.5]]
h = d['h']; assert h.dtype == np.float64 and h.shape == (1, 3, 3) and h[0, 1, 2] == 3.0
assert d['m'].dtype == np.bool_ and d['m'].tolist() == [True, False]
assert d['i'].dtype == np.int64 and d['i'].tolist() == [-5, 2**40]
assert d['u'].dtype == np.uint8 and d['u'].tolist() == [200]
assert d['num_preserve'] == 40 and d[3] == [0.5, (None, b'\x01')]
t[0, 0] = 9.0  # a normal, writable array
a = np.load(sys.argv[1] + '/ours.npy'); assert a.dtype == np.float64 and a.shape == (2, 3, 3) and a[1, 2, 2] == 17
print('ok')
"#;
    let out = std::process::Command::new("python3")
        .arg("-W")
        .arg("error")
        .arg("-c")
        .arg(script)
        .arg(&dir)
        .output()
        .unwrap();
    assert!(out.status.success(), "{}", String::from_utf8_lossy(&out.stderr));
    assert_eq!(String::from_utf8_lossy(&out.stdout).trim(), "ok");
    std::fs::remove_dir_all(&dir).unwrap();
}
