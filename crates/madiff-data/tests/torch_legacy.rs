//! The legacy `torch.save` reader on a fixture written by `scripts/make_pth_fixture.py`, and on
//! broken copies of it.

use madiff_data::npy::ArrayData;
use madiff_data::torch_legacy::read_legacy;
use std::path::PathBuf;

fn fixture() -> PathBuf {
    PathBuf::from(concat!(env!("CARGO_MANIFEST_DIR"), "/tests/fixtures/legacy_small.pth"))
}

#[test]
fn views_offsets_and_element_types_are_materialised() {
    let ck = read_legacy(&fixture()).unwrap();
    assert_eq!(ck.object.get("epoch").and_then(|v| v.as_int()), Some(3));
    let sd = ck.state_dict().unwrap();
    let names: Vec<&str> = sd.iter().map(|(n, _)| n.as_str()).collect();
    assert_eq!(names, ["w", "wt", "tail", "n", "h"]);
    let get = |i: usize| &sd[i].1;
    assert_eq!(get(0).shape, [2, 3]);
    assert_eq!(get(0).data, ArrayData::F32(vec![0.0, 1.0, 2.0, 3.0, 4.0, 5.0]));
    assert_eq!(get(1).shape, [3, 2]);
    assert_eq!(get(1).data, ArrayData::F32(vec![0.0, 3.0, 1.0, 4.0, 2.0, 5.0]));
    assert_eq!(get(2).data, ArrayData::F32(vec![4.0, 5.0]));
    assert_eq!(get(3).data, ArrayData::I64(vec![7]));
    assert_eq!(get(4).data, ArrayData::F32(vec![1.0, -2.0]));
}

#[test]
fn truncated_and_foreign_files_are_errors_naming_the_file() {
    let bytes = std::fs::read(fixture()).unwrap();
    let dir = std::env::temp_dir().join(format!("madiff-legacy-{}", std::process::id()));
    std::fs::create_dir_all(&dir).unwrap();
    let cut = dir.join("cut.pth");
    std::fs::write(&cut, &bytes[..bytes.len() - 5]).unwrap();
    let e = read_legacy(&cut).err().unwrap().to_string();
    assert!(e.contains("cut.pth") && e.contains("truncated"), "{e}");
    let zip = dir.join("zip.pth");
    std::fs::write(&zip, b"PK\x03\x04rest").unwrap();
    let e = read_legacy(&zip).err().unwrap().to_string();
    assert!(e.contains("zip-format"), "{e}");
    let junk = dir.join("junk.pth");
    std::fs::write(&junk, b"\x80\x02K\x05.\x80\x02K\x06.").unwrap();
    let e = read_legacy(&junk).err().unwrap().to_string();
    assert!(e.contains("junk.pth") && e.contains("protocol version"), "{e}");
    std::fs::remove_dir_all(&dir).unwrap();
}

/// A legacy file whose one tensor `w` has `size` and `stride` over a float storage of `count`
/// elements, of which the file holds `held` bytes.
fn hostile(size: u64, stride: u64, count: i64, held: usize) -> Vec<u8> {
    let x = |s: &str| [&[b'X'][..], &(s.len() as u32).to_le_bytes(), s.as_bytes()].concat();
    let long = |v: u64| [&[0x8a, 8][..], &v.to_le_bytes()].concat();
    let mut f =
        b"\x80\x02\x8a\x0a\x6c\xfc\x9c\x46\xf9\x20\x6a\xa8\x50\x19.\x80\x02M\xe9\x03.\x80\x02}.".to_vec();
    f.extend_from_slice(b"\x80\x02}(");
    f.extend(x("w"));
    f.extend_from_slice(b"ctorch._utils\n_rebuild_tensor_v2\n((");
    f.extend(x("storage"));
    f.extend_from_slice(b"ctorch\nFloatStorage\n");
    f.extend(x("0"));
    f.extend(x("cpu"));
    f.extend_from_slice(b"K\x01tQK\x00(");
    f.extend(long(size));
    f.extend_from_slice(b"t(");
    f.extend(long(stride));
    f.extend_from_slice(b"t\x89ccollections\nOrderedDict\n)RtRu.\x80\x02](");
    f.extend(x("0"));
    f.extend_from_slice(b"e.");
    f.extend_from_slice(&count.to_le_bytes());
    f.extend(std::iter::repeat_n(0u8, held));
    f
}

#[test]
fn hostile_sizes_are_errors_before_any_allocation() {
    use madiff_data::torch_legacy::from_bytes;
    let path = std::path::Path::new("hostile.pth");
    // The honest form of the file reads.
    let sd = from_bytes(path, &hostile(1, 1, 1, 4)).unwrap().state_dict().unwrap();
    assert_eq!(sd[0].1.shape, [1]);
    // A 4-byte storage viewed as 2^40 elements (4 TiB): refused, not allocated.
    let e = from_bytes(path, &hostile(1 << 40, 1, 1, 4)).unwrap().state_dict().unwrap_err().to_string();
    assert!(e.contains("hostile.pth") && e.contains("reads past storage 0"), "{e}");
    // Sizes whose product or reach overflows.
    for (size, stride) in [(u64::MAX / 2, 1), (2, u64::MAX / 2)] {
        let e = from_bytes(path, &hostile(size, stride, 1, 4)).unwrap().state_dict().unwrap_err().to_string();
        assert!(e.contains("reads past storage 0"), "{e}");
    }
    // An element count claiming more bytes than the file holds, or overflowing with the size.
    for count in [1 << 40, 1 << 62, -1] {
        let e = from_bytes(path, &hostile(1, 1, count, 4)).err().unwrap().to_string();
        assert!(e.contains("hostile.pth") && e.contains("storage 0"), "{count}: {e}");
    }
}

/// torchvision's ImageNet MobileNetV2 weights (`scripts/setup-assets.sh`): 314 tensors.
#[test]
#[ignore = "needs scripts/setup-assets.sh"]
fn torchvision_mobilenet_v2_weights_read() {
    let p = PathBuf::from(concat!(
        env!("CARGO_MANIFEST_DIR"),
        "/../../.assets/mobilenet/mobilenet_v2-b0353104.pth"
    ));
    let sd = read_legacy(&p).unwrap().state_dict().unwrap();
    assert_eq!(sd.len(), 314);
    assert_eq!(sd[0].0, "features.0.0.weight");
    assert_eq!(sd[0].1.shape, [32, 3, 3, 3]);
    let (name, fc) = sd.iter().find(|(n, _)| n == "classifier.1.weight").unwrap();
    assert_eq!((name.as_str(), fc.shape.as_slice()), ("classifier.1.weight", &[1000, 1280][..]));
    let ArrayData::F32(v) = &fc.data else { panic!("classifier weights are f32") };
    assert!(v.iter().all(|x| x.is_finite()) && v.iter().any(|&x| x != 0.0));
}
