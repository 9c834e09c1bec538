//! Seed inputs: the repository's own fixtures (the files the readers' tests load), a few
//! inputs built here where the fixtures lack a kind (JPEG frames, a small safetensors file), and
//! the kept regression inputs under `crates/madiff-fuzz/regressions/<target>/`.

use std::io::{Read, Write};
use std::path::{Path, PathBuf};
use std::sync::OnceLock;

/// The repository root (the fixtures are read from the source tree).
pub fn repo_root() -> PathBuf {
    Path::new(env!("CARGO_MANIFEST_DIR")).join("../..")
}

/// The folder of kept regression inputs of `target`.
pub fn regression_dir(target: &str) -> PathBuf {
    Path::new(env!("CARGO_MANIFEST_DIR")).join("regressions").join(target)
}

/// Every file below `dir` (recursively) whose name ends with one of `suffixes`, sorted.
fn files(dir: &Path, suffixes: &[&str]) -> Vec<PathBuf> {
    let mut out = Vec::new();
    let mut todo = vec![dir.to_path_buf()];
    while let Some(d) = todo.pop() {
        let Ok(entries) = std::fs::read_dir(&d) else { continue };
        for e in entries.flatten() {
            let p = e.path();
            if p.is_dir() {
                todo.push(p);
            } else if p
                .file_name()
                .and_then(|n| n.to_str())
                .is_some_and(|n| suffixes.iter().any(|s| n.ends_with(s)))
            {
                out.push(p);
            }
        }
    }
    out.sort();
    out
}

fn read_all(paths: &[PathBuf]) -> Vec<Vec<u8>> {
    paths.iter().filter_map(|p| std::fs::read(p).ok()).collect()
}

fn data_fixtures(suffixes: &[&str]) -> Vec<Vec<u8>> {
    read_all(&files(&repo_root().join("crates/madiff-data/tests/fixtures"), suffixes))
}

fn pth_fixtures() -> Vec<PathBuf> {
    files(&repo_root().join("crates/madiff-model/tests/fixtures"), &[".pth.tar"])
}

/// The entries of a zip archive, in archive order (empty when it is not one).
pub fn zip_entries(archive: &[u8]) -> Vec<(String, Vec<u8>)> {
    let Ok(mut z) = zip::ZipArchive::new(std::io::Cursor::new(archive)) else { return Vec::new() };
    let mut out = Vec::new();
    for i in 0..z.len() {
        let Ok(mut f) = z.by_index(i) else { continue };
        let mut data = Vec::new();
        let Ok(name) = f.name().map(|n| n.into_owned()) else { continue };
        if f.read_to_end(&mut data).is_ok() {
            out.push((name, data));
        }
    }
    out
}

/// The small official checkpoint's entries (its tensors' storages and the rest).
fn small_pth_entries() -> &'static [(String, Vec<u8>)] {
    static ENTRIES: OnceLock<Vec<(String, Vec<u8>)>> = OnceLock::new();
    ENTRIES.get_or_init(|| {
        let path = repo_root().join("crates/madiff-model/tests/fixtures/madiff_small.pth.tar");
        zip_entries(&std::fs::read(path).unwrap_or_default())
    })
}

/// The small official checkpoint with its `data.pkl` replaced by `pickle`, as a stored zip
/// archive with valid checksums, as `torch.save` writes it.
pub fn repack_pth(pickle: &[u8]) -> Vec<u8> {
    let mut out = std::io::Cursor::new(Vec::new());
    let mut w = zip::ZipWriter::new(&mut out);
    let opts = zip::write::SimpleFileOptions::default().compression_method(zip::CompressionMethod::Stored);
    let mut wrote_pickle = false;
    for (name, data) in small_pth_entries() {
        let body: &[u8] = if name.ends_with("data.pkl") {
            wrote_pickle = true;
            pickle
        } else {
            data
        };
        w.start_file(name.as_str(), opts).expect("zip entry starts");
        w.write_all(body).expect("zip entry is written");
    }
    if !wrote_pickle {
        w.start_file("archive/data.pkl", opts).expect("zip entry starts");
        w.write_all(pickle).expect("zip entry is written");
    }
    w.finish().expect("zip archive is finished");
    out.into_inner()
}

/// Small images of the kinds frame folders hold: RGB and grey PNG, 16-bit PNG, baseline JPEG.
fn images() -> Vec<Vec<u8>> {
    use image::{DynamicImage, ImageFormat, Rgb, RgbImage};
    let rgb = RgbImage::from_fn(16, 12, |x, y| Rgb([(x * 16) as u8, (y * 20) as u8, ((x + y) * 7) as u8]));
    let dynamic = DynamicImage::ImageRgb8(rgb);
    let mut out = data_fixtures(&[".png", ".jpg", ".jpeg"]);
    for (img, format) in [
        (dynamic.clone(), ImageFormat::Png),
        (DynamicImage::ImageLuma8(dynamic.to_luma8()), ImageFormat::Png),
        (DynamicImage::ImageRgb16(dynamic.to_rgb16()), ImageFormat::Png),
        (dynamic.clone(), ImageFormat::Jpeg),
        (DynamicImage::ImageLuma8(dynamic.to_luma8()), ImageFormat::Jpeg),
    ] {
        let mut buf = std::io::Cursor::new(Vec::new());
        img.write_to(&mut buf, format).expect("in-memory image encodes");
        out.push(buf.into_inner());
    }
    out
}

/// Checkpoints as `checkpoint::save` writes them: the golden weights and two tiny tensors, each
/// with the small configuration in the metadata; and the golden file itself (no configuration).
fn safetensors_files() -> Vec<Vec<u8>> {
    use safetensors::tensor::{Dtype, SafeTensors, TensorView};
    use std::collections::HashMap;
    let golden = std::fs::read(repo_root().join("golden/madiff_small.safetensors")).unwrap_or_default();
    let config =
        serde_json::to_string(&madiff_model::ModelConfig::small()).expect("the configuration serialises");
    let meta: HashMap<String, String> =
        [(madiff_model::checkpoint::CONFIG_KEY.to_string(), config), ("step".to_string(), "10".to_string())]
            .into();
    let mut out = Vec::new();
    let data: Vec<u8> = (0..6).flat_map(|i| (i as f32 * 0.5).to_le_bytes()).collect();
    let a = TensorView::new(Dtype::F32, vec![2, 3], &data).expect("view fits its data");
    let b = TensorView::new(Dtype::F32, vec![2], &data[..8]).expect("view fits its data");
    if let Ok(small) = safetensors::serialize([("a", a), ("b", b)], Some(meta.clone())) {
        out.push(small);
    }
    if let Ok(st) = SafeTensors::deserialize(&golden) {
        if let Ok(full) = safetensors::serialize(st.tensors(), Some(meta)) {
            out.push(full);
        }
    }
    out.push(golden);
    out
}

/// The seed inputs of `target`, fixtures first, then its kept regression inputs.
pub fn seeds(target: &str) -> Vec<Vec<u8>> {
    let root = repo_root();
    let mut out = match target {
        "pickle" => {
            let mut v = data_fixtures(&[".pkl"]);
            v.extend(pth_fixtures().iter().flat_map(|p| pickles_of(p)));
            v
        }
        "npy" => data_fixtures(&[".npy"]),
        "safetensors" => safetensors_files(),
        "pth_zip" => read_all(&pth_fixtures()),
        "pth_pickle" => pth_fixtures().iter().flat_map(|p| pickles_of(p)).collect(),
        "torch_legacy" => data_fixtures(&[".pth"]),
        "csv" | "epic" => data_fixtures(&[".csv", ".json", ".txt"]),
        "oct" => data_fixtures(&[".pkl"]).into_iter().filter(|b| b.len() < 1 << 15).collect(),
        "image" => images(),
        "experiment_toml" => read_all(&files(&root.join("configs"), &[".toml"])),
        _ => Vec::new(),
    };
    out.extend(regressions(target).into_iter().map(|(_, b)| b));
    out
}

/// The `data.pkl` entries of an official checkpoint.
fn pickles_of(path: &Path) -> Vec<Vec<u8>> {
    let bytes = std::fs::read(path).unwrap_or_default();
    zip_entries(&bytes).into_iter().filter(|(n, _)| n.ends_with("data.pkl")).map(|(_, d)| d).collect()
}

/// The kept regression inputs of `target`, by file name.
pub fn regressions(target: &str) -> Vec<(String, Vec<u8>)> {
    let mut out: Vec<(String, Vec<u8>)> = std::fs::read_dir(regression_dir(target))
        .into_iter()
        .flatten()
        .flatten()
        .filter(|e| e.path().is_file())
        .filter_map(|e| Some((e.file_name().to_str()?.to_string(), std::fs::read(e.path()).ok()?)))
        .collect();
    out.sort();
    out
}
