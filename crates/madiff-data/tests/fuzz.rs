//! Property tests: random and mutated inputs to every reader give errors, never panics.

use madiff_data::{csv::Table, npy, pickle};
use proptest::prelude::*;
use std::path::{Path, PathBuf};

fn fixture(name: &str) -> PathBuf {
    PathBuf::from(env!("CARGO_MANIFEST_DIR")).join("tests").join("fixtures").join(name)
}

fn seeds() -> Vec<Vec<u8>> {
    let mut v: Vec<Vec<u8>> =
        (2..=5).map(|p| std::fs::read(fixture(&format!("pickles/numpy_p{p}.pkl"))).unwrap()).collect();
    v.push(std::fs::read(fixture("ek100/data/ek100/labels/label_3.pkl")).unwrap());
    v.push(std::fs::read(fixture("h2o/traj/sub1_h1_0.pkl")).unwrap());
    v
}

/// Flip, overwrite, insert or delete bytes of a valid input.
fn mutate(mut b: Vec<u8>, edits: &[(usize, u8, u8)]) -> Vec<u8> {
    for &(pos, val, kind) in edits {
        if b.is_empty() {
            b.push(val);
            continue;
        }
        let i = pos % b.len();
        match kind % 4 {
            0 => b[i] ^= val | 1,
            1 => b[i] = val,
            2 => b.insert(i, val),
            _ => {
                b.remove(i);
            }
        }
    }
    b
}

proptest! {
    #![proptest_config(ProptestConfig { cases: 400, ..ProptestConfig::default() })]

    #[test]
    fn random_bytes_never_panic_the_pickle_reader(bytes in proptest::collection::vec(any::<u8>(), 0..512)) {
        let _ = pickle::from_bytes(&bytes);
        let mut p = vec![0x80, 4];
        p.extend_from_slice(&bytes);
        let _ = pickle::from_bytes(&p);
    }

    #[test]
    fn mutated_pickles_never_panic(which in 0usize..6, edits in proptest::collection::vec((any::<usize>(), any::<u8>(), any::<u8>()), 1..8)) {
        let s = seeds();
        let b = mutate(s[which % s.len()].clone(), &edits);
        let _ = pickle::from_bytes(&b);
    }

    #[test]
    fn mutated_npy_never_panics(edits in proptest::collection::vec((0usize..160, any::<u8>(), any::<u8>()), 1..6), shape in proptest::collection::vec(0usize..5, 0..4)) {
        let n: usize = shape.iter().product();
        let a = npy::NdArray::from_f64(shape, (0..n).map(|i| i as f64).collect()).unwrap();
        let b = mutate(npy::to_bytes(&a), &edits);
        let _ = npy::from_bytes(&b);
    }

    #[test]
    fn npy_header_text_never_panics(header in "\\PC{0,120}", data in proptest::collection::vec(any::<u8>(), 0..64)) {
        let mut b = b"\x93NUMPY\x01\x00".to_vec();
        b.extend_from_slice(&(header.len() as u16).to_le_bytes());
        b.extend_from_slice(header.as_bytes());
        b.extend_from_slice(&data);
        let _ = npy::from_bytes(&b);
    }

    #[test]
    fn csv_rows_never_panic(text in "[a-z0-9,\"\\n\\r ]{0,200}", header in any::<bool>()) {
        if let Ok(t) = Table::parse(Path::new("f.csv"), &text, header) {
            for row in &t.rows {
                for c in 0..4 {
                    let _ = t.parse_field::<u64>(row, c, "x");
                }
            }
        }
    }

    #[test]
    fn json_side_files_never_panic(text in "[\\[\\]{}:,\"a-z0-9 .-]{0,200}") {
        let dir = std::env::temp_dir().join(format!("madiff-fuzz-json-{}", std::process::id()));
        std::fs::create_dir_all(&dir).unwrap();
        let p = dir.join("video_info.json");
        std::fs::write(&p, &text).unwrap();
        let _ = madiff_data::epic::read_labelled_uids(&p);
        let m = dir.join("synth_manifest.json");
        std::fs::write(&m, &text).unwrap();
        let _ = madiff_data::adapters::read_manifest(&m);
    }
}

proptest! {
    #![proptest_config(ProptestConfig { cases: 200, ..ProptestConfig::default() })]

    #[test]
    fn mutated_dataset_pickles_never_panic_the_interpreters(which in 0usize..3, edits in proptest::collection::vec((any::<usize>(), any::<u8>(), any::<u8>()), 1..6)) {
        let files = [
            "ek100/data/ek100/labels/label_0.pkl",
            "h2o/traj/sub1_h1_0.pkl",
            "egopat3d/trajectory_repair/1/bathroomCabinet_1/c1_s10_e54_sx100_sy200_ex300_ey250.pkl",
        ];
        let b = mutate(std::fs::read(fixture(files[which])).unwrap(), &edits);
        if let Ok(v) = pickle::from_bytes(&b) {
            let f = Path::new(files[which]);
            let _ = madiff_data::oct::parse_label(&v, f);
            let _ = madiff_data::usst::parse_h2o_trajectory(&v, f);
            let _ = madiff_data::usst::parse_egopat_trajectory(&v, f);
        }
    }
}

proptest! {
    #![proptest_config(ProptestConfig { cases: 24, ..ProptestConfig::default() })]

    /// Whole adapters on a copy of a fixture with one file corrupted.
    #[test]
    fn adapters_on_corrupted_fixtures_never_panic(which in 0usize..4, edits in proptest::collection::vec((any::<usize>(), any::<u8>(), any::<u8>()), 1..6)) {
        use madiff_data::{load, Format, LoadOptions, Split};
        let cases = [
            (Format::H2o, "h2o", "traj/sub1_h1_0.pkl", Split::Test),
            (Format::Ek100, "ek100", "data/ek100/labels/label_0.pkl", Split::Train),
            (Format::Ek100, "ek100", "data/ek100/hand_boxes.json", Split::Train),
            (Format::Synth, "synth", "synth_manifest.json", Split::Train),
        ];
        let (format, root, file, split) = cases[which];
        let dir = std::env::temp_dir().join(format!("madiff-fuzz-{}-{which}", std::process::id()));
        let _ = std::fs::remove_dir_all(&dir);
        copy_tree(&fixture(root), &dir);
        let b = mutate(std::fs::read(dir.join(file)).unwrap(), &edits);
        std::fs::write(dir.join(file), b).unwrap();
        let _ = load(format, &dir, split, &LoadOptions::default());
        std::fs::remove_dir_all(&dir).unwrap();
    }
}

fn copy_tree(from: &Path, to: &Path) {
    std::fs::create_dir_all(to).unwrap();
    for e in std::fs::read_dir(from).unwrap() {
        let e = e.unwrap();
        let t = to.join(e.file_name());
        if e.file_type().unwrap().is_dir() {
            copy_tree(&e.path(), &t);
        } else {
            std::fs::copy(e.path(), t).unwrap();
        }
    }
}

#[test]
fn deeply_nested_pickle_is_an_error_not_a_stack_overflow() {
    // 200 000 empty lists appended into each other: far deeper than any stack could unwind.
    let n = 200_000;
    let mut p = vec![0x80, 2];
    p.extend(std::iter::repeat_n(b']', n));
    p.extend(std::iter::repeat_n(b'a', n - 1));
    p.push(b'.');
    assert!(pickle::from_bytes(&p).is_err());
    // The same graph popped mid-run, then a normal result: dropped without recursion.
    p.pop();
    p.extend_from_slice(b"0N.");
    assert_eq!(pickle::from_bytes(&p), Ok(pickle::Value::None));
    // Discarded on an error path (STACK_GLOBAL of a list).
    p.truncate(p.len() - 3);
    p.extend_from_slice(&[b'N', 0x93]);
    assert!(pickle::from_bytes(&p).is_err());
}

#[test]
fn exponentially_shared_pickle_is_bounded() {
    // L_{k+1} = [L_k, L_k] 60 times: 2^60 leaves if expanded naively.
    let mut p = vec![0x80, 2, b']', b'q', 0];
    for k in 0..60u8 {
        p.extend_from_slice(&[b']', b'(', b'h', k, b'h', k, b'e', b'q', k + 1]);
    }
    p.push(b'.');
    assert!(pickle::from_bytes(&p).is_err());
}
