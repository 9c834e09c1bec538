//! Choosing where the model runs: `cpu`, `cuda` or `cuda:N` (the `--device` of the CLI).

use crate::error::{Error, Result};
use candle_core::Device;

/// Whether this build can run on CUDA devices (the `cuda` cargo feature).
pub const CUDA_BUILD: bool = cfg!(feature = "cuda");

/// Parses a device spec: `cpu`, `cuda` (device 0) or `cuda:N`, and opens the device.
///
/// Errors name the spec: an unknown name, a bad ordinal, a CUDA spec in a build without the
/// `cuda` feature (see docs/gpu.md), or a CUDA device that cannot be opened (no driver, no GPU
/// with that ordinal).
pub fn parse_device(spec: &str) -> Result<Device> {
    let s = spec.trim().to_ascii_lowercase();
    let ordinal = match s.as_str() {
        "cpu" => return Ok(Device::Cpu),
        "cuda" | "gpu" => 0,
        _ => match s.strip_prefix("cuda:") {
            Some(n) => n.parse::<usize>().map_err(|_| {
                Error::Config(format!(
                    "device `{spec}`: `{n}` is not a CUDA device ordinal (cuda:0, cuda:1, …)"
                ))
            })?,
            None => return Err(Error::Config(format!("unknown device `{spec}` (cpu, cuda or cuda:N)"))),
        },
    };
    if !CUDA_BUILD {
        return Err(Error::Config(format!(
            "device `{spec}`: this madiff was built without CUDA support; build it with \
             scripts/build-cuda.sh (cargo feature `cuda`, see docs/gpu.md)"
        )));
    }
    Device::new_cuda(ordinal)
        .map_err(|e| Error::Config(format!("device `{spec}`: cannot open CUDA device {ordinal}: {e}")))
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn cpu_parses_in_any_case() {
        assert!(matches!(parse_device("cpu").unwrap(), Device::Cpu));
        assert!(matches!(parse_device(" CPU ").unwrap(), Device::Cpu));
    }

    #[test]
    fn bad_specs_are_named() {
        let e = parse_device("tpu").unwrap_err().to_string();
        assert!(e.contains("unknown device `tpu`"), "{e}");
        let e = parse_device("cuda:x").unwrap_err().to_string();
        assert!(e.contains("`x` is not a CUDA device ordinal"), "{e}");
    }

    #[cfg(not(feature = "cuda"))]
    #[test]
    fn cuda_needs_the_feature() {
        for spec in ["cuda", "cuda:1"] {
            let e = parse_device(spec).unwrap_err().to_string();
            assert!(e.contains("built without CUDA support"), "{e}");
        }
    }
}
