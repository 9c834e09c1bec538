//! One function per reader of outside bytes. Each calls the real reader through its public API
//! and must never panic, hang or allocate far beyond its input, whatever the bytes: an error is
//! the right answer to a damaged file. Each returns whether the reader accepted the input (the
//! mutation loop keeps accepted mutants as new bases).

use std::path::{Path, PathBuf};

use madiff_data::csv::Table;
use madiff_data::{epic, npy, oct, pickle, torch_legacy};

/// A fuzz target: a name (also its folder of regression inputs) and the function it runs.
#[derive(Clone, Copy, Debug)]
pub struct Target {
    /// Short name, e.g. `pickle`.
    pub name: &'static str,
    /// What it reads.
    pub about: &'static str,
    /// Runs the reader on one input; true when the reader accepted it.
    pub run: fn(&[u8]) -> bool,
    /// The longest input the mutation loop makes for it.
    pub max_len: usize,
}

/// Every target, in the order the bounded run takes them.
pub const TARGETS: &[Target] = &[
    Target {
        name: "pickle",
        about: "Python pickles (protocols 0-5, numpy arrays)",
        run: pickle,
        max_len: 1 << 16,
    },
    Target {
        name: "npy",
        about: ".npy arrays (whole file and header-only reads)",
        run: npy,
        max_len: 1 << 16,
    },
    Target {
        name: "safetensors",
        about: "madiff checkpoints (safetensors with the configuration in its metadata)",
        run: safetensors,
        max_len: 1 << 21,
    },
    Target {
        name: "pth_zip",
        about: "official `.pth.tar` checkpoints, the whole zip archive",
        run: pth_zip,
        max_len: 1 << 19,
    },
    Target {
        name: "pth_pickle",
        about: "official `.pth.tar` checkpoints: the archive's `data.pkl`, packed into a valid zip",
        run: pth_pickle,
        max_len: 1 << 16,
    },
    Target { name: "torch_legacy", about: "legacy `torch.save` files", run: torch_legacy, max_len: 1 << 16 },
    Target { name: "csv", about: "CSV tables, with and without a header", run: csv, max_len: 1 << 16 },
    Target {
        name: "epic",
        about: "EPIC-KITCHENS label csvs, RULSTM splits, video info and `video_info.json`",
        run: epic,
        max_len: 1 << 16,
    },
    Target { name: "oct", about: "OCT training and evaluation label pickles", run: oct, max_len: 1 << 16 },
    Target { name: "image", about: "PNG and JPEG frames through `image`", run: image, max_len: 1 << 18 },
    Target {
        name: "experiment_toml",
        about: "experiment TOML files (alone, and as a layer over a base file)",
        run: experiment_toml,
        max_len: 1 << 14,
    },
];

/// The target named `name`.
pub fn target(name: &str) -> Option<&'static Target> {
    TARGETS.iter().find(|t| t.name == name)
}

/// A file of this process and thread under the system's temporary folder, for readers that
/// take a path. The folder is made on first use.
pub fn scratch_file(name: &str) -> PathBuf {
    let tid = format!("{:?}", std::thread::current().id());
    let tid: String = tid.chars().filter(char::is_ascii_digit).collect();
    let dir = std::env::temp_dir().join(format!("madiff-fuzz-{}-{tid}", std::process::id()));
    let _ = std::fs::create_dir_all(&dir);
    dir.join(name)
}

fn with_file<T>(name: &str, data: &[u8], read: impl FnOnce(&Path) -> T) -> T {
    let path = scratch_file(name);
    std::fs::write(&path, data).expect("scratch file is writable");
    let out = read(&path);
    let _ = std::fs::remove_file(&path);
    out
}

/// `pickle::from_bytes`, and the value's display.
pub fn pickle(data: &[u8]) -> bool {
    match pickle::from_bytes(data) {
        Ok(v) => {
            let _ = v.to_string();
            true
        }
        Err(e) => {
            let _ = e.to_string();
            false
        }
    }
}

/// `npy::from_bytes` and the header-only `npy::read_shape`.
pub fn npy(data: &[u8]) -> bool {
    let whole = npy::from_bytes(data);
    let shape = with_file("fuzz.npy", data, npy::read_shape);
    if let (Ok(a), Ok((shape, _))) = (&whole, &shape) {
        assert_eq!(&a.shape, shape, "read_shape and from_bytes disagree");
    }
    whole.is_ok()
}

/// `checkpoint::load_bytes`: the safetensors header, the configuration metadata and the tensors.
pub fn safetensors(data: &[u8]) -> bool {
    madiff_model::checkpoint::load_bytes(data, Path::new("fuzz.safetensors")).is_ok()
}

/// `checkpoint::official_from_bytes` on the whole archive.
pub fn pth_zip(data: &[u8]) -> bool {
    madiff_model::checkpoint::official_from_bytes(data, Path::new("fuzz.pth.tar")).is_ok()
}

/// The small official fixture's archive with `data.pkl` replaced by `data`.
pub fn pth_pickle(data: &[u8]) -> bool {
    let archive = crate::corpus::repack_pth(data);
    madiff_model::checkpoint::official_from_bytes(&archive, Path::new("fuzz.pth.tar")).is_ok()
}

/// `torch_legacy::from_bytes`, then every tensor of its state dict.
pub fn torch_legacy(data: &[u8]) -> bool {
    match torch_legacy::from_bytes(Path::new("fuzz.pth"), data) {
        Ok(ck) => ck.state_dict().is_ok(),
        Err(_) => false,
    }
}

fn text(data: &[u8]) -> Option<&str> {
    std::str::from_utf8(data).ok()
}

/// `Table::parse` with and without a header, then every field of every row.
pub fn csv(data: &[u8]) -> bool {
    let Some(text) = text(data) else { return false };
    let mut ok = false;
    for header in [true, false] {
        if let Ok(t) = Table::parse(Path::new("fuzz.csv"), text, header) {
            ok = true;
            let cols = t.header.as_ref().map_or(0, Vec::len);
            for row in &t.rows {
                for c in 0..cols.max(row.1.len()) + 1 {
                    let _ = t.field(row, c, "f");
                    let _ = t.parse_field::<f64>(row, c, "f");
                }
            }
            if let Some(h) = &t.header {
                for name in h {
                    assert!(t.column(name).is_ok(), "a header name is not found as a column");
                }
            }
        }
    }
    ok
}

/// The EPIC readers: action csvs (EK55 and EK100 kinds), RULSTM splits, video info csvs and
/// OCT's `video_info.json`.
pub fn epic(data: &[u8]) -> bool {
    let path = Path::new("fuzz.csv");
    let mut ok = epic::labelled_uids_in(Path::new("video_info.json"), data).is_ok();
    let Some(text) = text(data) else { return ok };
    if let Ok(t) = Table::parse(path, text, true) {
        ok |= epic::actions_in(&t, 1000).is_ok();
        ok |= epic::video_info_in(&t).is_ok();
    }
    if let Ok(t) = Table::parse(path, text, false) {
        ok |= epic::rulstm_rows_in(&t).is_ok();
    }
    ok
}

/// A pickle read as an OCT training label and as an evaluation-label file.
pub fn oct(data: &[u8]) -> bool {
    let Ok(v) = pickle::from_bytes(data) else { return false };
    let path = Path::new("label_0.pkl");
    let a = oct::parse_label(&v, path).is_ok();
    let b = oct::parse_eval_labels(&v, path).is_ok();
    a || b
}

/// `GreyImage::load`, the image reader of frame folders (PNG or JPEG, `image`'s default limits).
pub fn image(data: &[u8]) -> bool {
    with_file("frame.png", data, |p| madiff_geometry::image::GreyImage::load(p).is_ok())
}

/// The base experiment every layered parse sits on.
const BASE_TOML: &str = include_str!("../../../configs/demo/base.toml");

/// `TrainConfig::from_toml`; the text before the first NUL byte, if any, is parsed as a base
/// layer under the rest (`from_toml_layers`), and the whole input also over the demo base file.
pub fn experiment_toml(data: &[u8]) -> bool {
    use madiff_experiment::TrainConfig;
    let path = Path::new("fuzz.toml");
    let Some(text) = text(data) else { return false };
    let alone = TrainConfig::from_toml(text, path).is_ok();
    let over_base = TrainConfig::from_toml_layers(&[BASE_TOML, text], path).is_ok();
    let layered = match text.split_once('\0') {
        Some((a, b)) => TrainConfig::from_toml_layers(&[a, b], path).is_ok(),
        None => false,
    };
    alone || over_base || layered
}
