//! Compiles the fused CUDA kernels (`kernels/*.cu`) to PTX when the `cuda` feature is on.
//!
//! It also tells the tests which CPU kernels the build machine runs (`cfg(madiff_build_cpu_amx)`,
//! `cfg(madiff_build_cpu_avx512)`, see `build_cpu_cfgs`).
//!
//! The default (CPU) build compiles no kernels and needs no CUDA toolkit. With `--features cuda`
//! it runs `nvcc --ptx -arch=compute_$CUDA_COMPUTE_CAP` (default 90, H100/H200) on every kernel
//! file into `$OUT_DIR/<name>.ptx`, which `src/ops/cuda/` embeds with `include_str!` and loads
//! through candle's `CudaDevice::get_or_load_custom_func`. nvcc is `$NVCC`, else `nvcc` on the
//! PATH (scripts/build-cuda.sh sets both).

use std::path::{Path, PathBuf};
use std::process::Command;

/// The kernel files, one PTX module each (the names `src/ops/cuda/mod.rs` loads).
const KERNELS: &[&str] = &["scan", "conv", "gate", "norm", "adamw"];

/// The AMX check of the crate itself, run here on the build machine.
#[path = "src/ops/amx/detect.rs"]
mod amx_detect;

fn main() {
    println!("cargo:rerun-if-changed=build.rs");
    build_cpu_cfgs();
    if std::env::var_os("CARGO_FEATURE_CUDA").is_none() {
        return;
    }
    println!("cargo:rerun-if-changed=kernels");
    println!("cargo:rerun-if-env-changed=NVCC");
    println!("cargo:rerun-if-env-changed=CUDA_COMPUTE_CAP");
    if let Err(e) = compile_all() {
        eprintln!("madiff-model build: {e}");
        std::process::exit(1);
    }
}

/// `cfg(madiff_build_cpu_amx)` and `cfg(madiff_build_cpu_avx512)` when the machine building the
/// crate for itself has AMX bf16 (with the OS's permission) or AVX-512 F and DQ: the tests of
/// those kernels are ignored elsewhere, so that `cargo test` lists them as not run instead of
/// passing them without running them.
fn build_cpu_cfgs() {
    println!("cargo:rerun-if-changed=src/ops/amx/detect.rs");
    println!("cargo:rustc-check-cfg=cfg(madiff_build_cpu_amx)");
    println!("cargo:rustc-check-cfg=cfg(madiff_build_cpu_avx512)");
    if std::env::var("HOST").ok() != std::env::var("TARGET").ok() {
        return;
    }
    if amx_detect::detect() {
        println!("cargo:rustc-cfg=madiff_build_cpu_amx");
    }
    #[cfg(target_arch = "x86_64")]
    {
        if std::arch::is_x86_feature_detected!("avx512f") && std::arch::is_x86_feature_detected!("avx512dq") {
            println!("cargo:rustc-cfg=madiff_build_cpu_avx512");
        }
    }
}

fn compile_all() -> Result<(), String> {
    let out = PathBuf::from(std::env::var("OUT_DIR").map_err(|e| format!("OUT_DIR: {e}"))?);
    let nvcc = std::env::var("NVCC").unwrap_or_else(|_| "nvcc".to_string());
    let cap = compute_cap()?;
    let dir = Path::new("kernels");
    for name in KERNELS {
        let src = dir.join(format!("{name}.cu"));
        println!("cargo:rerun-if-changed={}", src.display());
        let ptx = out.join(format!("{name}.ptx"));
        let tmp = out.join(format!("{name}.ptx.tmp"));
        let result = Command::new(&nvcc)
            .args(["--ptx", "-O3", "-std=c++17", "-Xptxas", "-O3"])
            .arg(format!("-arch=compute_{cap}"))
            .arg("-I")
            .arg(dir)
            .arg("-o")
            .arg(&tmp)
            .arg(&src)
            .output()
            .map_err(|e| format!("cannot run `{nvcc}` (set NVCC or put nvcc on PATH): {e}"))?;
        if !result.status.success() {
            return Err(format!(
                "nvcc failed on {}:\n{}{}",
                src.display(),
                String::from_utf8_lossy(&result.stdout),
                String::from_utf8_lossy(&result.stderr)
            ));
        }
        std::fs::rename(&tmp, &ptx).map_err(|e| format!("{}: {e}", ptx.display()))?;
    }
    Ok(())
}

/// `CUDA_COMPUTE_CAP` as digits ("90", "8.0" → "80"; a trailing "a" as in "90a" is kept), else 90.
fn compute_cap() -> Result<String, String> {
    let raw = match std::env::var("CUDA_COMPUTE_CAP") {
        Ok(v) => v,
        Err(_) => return Ok("90".to_string()),
    };
    let cap: String = raw.trim().chars().filter(|c| *c != '.').collect();
    let digits = cap.trim_end_matches('a');
    if digits.len() < 2 || !digits.chars().all(|c| c.is_ascii_digit()) {
        return Err(format!("CUDA_COMPUTE_CAP={raw:?} is not a compute capability such as 90"));
    }
    Ok(cap)
}
