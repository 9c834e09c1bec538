//! What stays on the CPU when a command's `--device` names a GPU. The networks candle runs
//! (MADiff, its encoders, the goal detector, the `mobilenet_v2` feature source, `prepare`'s
//! MobileNetV2 maps) follow `--device`, and so do the hand tracker and `prepare`'s `handfeat`
//! maps on ONNX Runtime's provider; the stages below do not, and the command says so on stderr
//! before it runs (docs/gpu.md, "What stays on the CPU").

use clap::ArgMatches;

/// The feature sources that run on ONNX Runtime's CPU provider in training, evaluation and
/// prediction, whatever `--device` says.
const ONNX_SOURCES: &str =
    "the handfeat and onnx feature sources' maps (ONNX Runtime's CPU provider, once per clip before the model runs)";

/// SIFT + RANSAC.
const EGOMOTION: &str = "egomotion (SIFT + RANSAC)";

/// The stages of the subcommand `name` (with its arguments `m`; `bench`'s own subcommand
/// inside) that run on the CPU whatever its `--device` says.
pub fn cpu_stages(name: &str, m: &ArgMatches) -> Vec<&'static str> {
    let flag = |id: &str| m.try_get_one::<bool>(id).ok().flatten().copied().unwrap_or(false);
    let given = |id: &str| m.try_contains_id(id).unwrap_or(false);
    match name {
        "train" => vec![ONNX_SOURCES],
        "eval" => vec![ONNX_SOURCES, "the CVH baseline"],
        "predict" if given("video") => vec![EGOMOTION, "the overlay video"],
        "predict" => vec![ONNX_SOURCES],
        "demo" => vec!["synthesising the worlds", EGOMOTION, "the CVH baseline"],
        "prepare" => {
            let mut v = Vec::new();
            if flag("homographies") {
                v.push("--homographies (SIFT + RANSAC)");
            }
            if m.try_get_one::<String>("features").ok().flatten().is_some_and(|s| s == "onnx") {
                v.push("--features onnx (ONNX Runtime's CPU provider)");
            }
            v
        }
        "bench" => match m.subcommand() {
            Some(("scan", _)) => {
                vec!["the inference scan's exact and fused arithmetic (left out of the JSON)"]
            }
            _ => Vec::new(),
        },
        _ => Vec::new(),
    }
}

/// The `--device` value of a subcommand's arguments (`bench`'s inside its own subcommand).
fn device<'a>(name: &str, m: &'a ArgMatches) -> Option<&'a String> {
    let m = match (name, m.subcommand()) {
        ("bench", Some((_, inner))) => inner,
        _ => m,
    };
    m.try_get_one::<String>("device").ok().flatten()
}

/// `cuda`, `gpu` or `cuda:N` (what `madiff_model::parse_device` opens as a GPU); a malformed
/// name is left to the command's own error.
fn names_a_gpu(dev: &str) -> bool {
    let d = dev.trim().to_ascii_lowercase();
    d == "cuda"
        || d == "gpu"
        || d.strip_prefix("cuda:").is_some_and(|n| !n.is_empty() && n.bytes().all(|b| b.is_ascii_digit()))
}

/// The line said before the command of `matches` runs with a GPU `--device` while some of its
/// stages stay on the CPU; `None` on the CPU, and where every stage follows the device.
/// `serve` and `client` say where they run themselves.
pub fn note(matches: &ArgMatches) -> Option<String> {
    let (name, m) = matches.subcommand()?;
    let dev = device(name, m)?;
    if !names_a_gpu(dev) {
        return None;
    }
    let stages = cpu_stages(name, m);
    (!stages.is_empty()).then(|| {
        format!("madiff {name}: --device {dev}: on the CPU whatever --device says: {}", stages.join("; "))
    })
}

#[cfg(test)]
mod tests {
    use super::*;
    use clap::CommandFactory;

    fn note_of(args: &[&str]) -> Option<String> {
        note(&crate::Cli::command().try_get_matches_from(args).unwrap())
    }

    #[test]
    fn a_gpu_device_names_the_stages_that_stay_on_the_cpu() {
        let train = note_of(&[
            "madiff", "train", "--config", "c.toml", "--data", "d", "--out", "o", "--device", "cuda",
        ]);
        let train = train.expect("train on cuda leaves the ONNX sources on the CPU");
        assert!(train.starts_with("madiff train: --device cuda:") && train.contains("handfeat"), "{train}");
        let prep = |extra: &[&str]| {
            let mut a = vec!["madiff", "prepare", "--format", "synth", "--root", "r", "--split", "train"];
            a.extend_from_slice(extra);
            note_of(&a)
        };
        let p = prep(&["--homographies", "--features", "onnx", "--config", "e.toml", "--device", "cuda:1"])
            .unwrap();
        assert!(
            p.contains("--device cuda:1") && p.contains("SIFT + RANSAC") && p.contains("--features onnx"),
            "{p}"
        );
        // MobileNetV2 maps and the hand tracker follow the device: nothing to say.
        assert_eq!(prep(&["--hands", "--features", "mobilenet_v2", "--device", "cuda"]), None);
        let video = note_of(&[
            "madiff",
            "predict",
            "--checkpoint",
            "r",
            "--video",
            "v.mp4",
            "--out",
            "o",
            "--device",
            "cuda",
        ]);
        assert!(video.unwrap().contains("SIFT + RANSAC"));
        let scan = note_of(&["madiff", "bench", "scan", "--device", "cuda"]).unwrap();
        assert!(
            scan.starts_with("madiff bench: --device cuda:") && scan.contains("inference scan"),
            "{scan}"
        );
    }

    #[test]
    fn the_cpu_and_commands_that_run_whole_on_the_device_say_nothing() {
        assert_eq!(note_of(&["madiff", "train", "--config", "c.toml", "--data", "d", "--out", "o"]), None);
        assert_eq!(note_of(&["madiff", "demo", "--device", "cpu"]), None);
        assert_eq!(note_of(&["madiff", "golden", "g.safetensors", "--device", "cuda"]), None);
        assert_eq!(note_of(&["madiff", "bench", "denoiser", "--device", "cuda"]), None);
        assert_eq!(note_of(&["madiff", "bench", "scan", "--device", "cuda:x"]), None, "a malformed device");
        assert!(note_of(&["madiff", "demo", "--device", "cuda"]).unwrap().contains("SIFT + RANSAC"));
    }
}
