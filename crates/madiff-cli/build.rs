//! Tells the CLI's tests whether the machine building them has AMX bf16
//! (`cfg(madiff_build_cpu_amx)`, the check of madiff-model's own build script): the bf16 tests are
//! ignored elsewhere, so that `cargo test` lists them as not run instead of passing them without
//! running them.

#[path = "../madiff-model/src/ops/amx/detect.rs"]
mod amx_detect;

fn main() {
    println!("cargo:rerun-if-changed=build.rs");
    println!("cargo:rerun-if-changed=../madiff-model/src/ops/amx/detect.rs");
    println!("cargo:rustc-check-cfg=cfg(madiff_build_cpu_amx)");
    if std::env::var("HOST").ok() == std::env::var("TARGET").ok() && amx_detect::detect() {
        println!("cargo:rustc-cfg=madiff_build_cpu_amx");
    }
}
