#!/usr/bin/env bash
# Build the GPU (CUDA) release binary `target/release/madiff` without a system CUDA toolkit.
#
# candle 0.11's CUDA backend needs, at build time (see docs/gpu.md):
#   * nvcc + cicc + the CUDA headers: candle-kernels compiles its .cu files with nvcc (through
#     `cudaforge`), to PTX and to a static lib (sm_$CUDA_COMPUTE_CAP) that links `-lcudart`;
#     our own kernels (crates/madiff-model/kernels/*.cu) are compiled to PTX by madiff-model's
#     build.rs. The only PyPI wheels that ship an `nvcc` binary are CUDA 13's (`nvidia-cuda-nvcc`;
#     every `nvidia-cuda-nvcc-cu12` wheel ships ptxas only), so the toolchain is CUDA 13.0.
#   * the libraries cudarc links (its `dynamic-linking` feature, forced by candle-core): libcuda,
#     libnvrtc, libcurand, libcublas, libcublasLt, plus libcudart for candle-kernels. The wheels
#     provide all but libcuda (which comes with the driver); for libcuda this script builds a stub
#     (`lib/stubs/libcuda.so`, soname libcuda.so.1, every `cu*` entry point of cuda.h) exactly as a
#     toolkit's own stubs/ folder would, so linking works on a machine without a GPU driver.
#
# Everything goes into <repo>/.assets/cuda/ (git-ignored). Idempotent: the venv is reused when
# the pinned wheels are installed, the stub and links are rebuilt only when missing, and cargo
# rebuilds only what changed.
#
# Usage: scripts/build-cuda.sh                 (CUDA_COMPUTE_CAP defaults to 90: H100/H200)
#        CUDA_COMPUTE_CAP=80 scripts/build-cuda.sh
#        scripts/build-cuda.sh --env           (print the environment exports and exit)
# Run time needs an NVIDIA driver for CUDA 13 (R580 or newer) and the .so files listed by
# `scripts/gpu-check.sh` on LD_LIBRARY_PATH; see docs/gpu.md.
set -euo pipefail

REPO="$(cd "$(dirname "${BASH_SOURCE[0]}")/.." && pwd)"
CUDA_ASSETS="$REPO/.assets/cuda"
VENV="$CUDA_ASSETS/venv"
PY="${PYTHON:-python3}"

# Pinned wheels: one CUDA 13.0 toolchain (cudarc 0.19 supports 13.0-13.4; 13.0 needs the oldest
# driver of the 13.x line).
WHEELS=(
    "nvidia-cuda-nvcc==13.0.88"     # nvcc, ptxas, fatbinary, nvlink
    "nvidia-nvvm==13.0.88"          # cicc + libdevice (nvcc's device front end)
    "nvidia-cuda-crt==13.0.88"      # include/crt/*.h (host_config.h, ...)
    "nvidia-cuda-cccl==13.0.85"     # include/nv/target, cuda/std (needed by cuda_fp16.h)
    "nvidia-cuda-runtime==13.0.96"  # cuda_runtime.h, cuda.h, libcudart.so.13
    "nvidia-cuda-nvrtc==13.0.88"    # libnvrtc.so.13 (linked by cudarc)
    "nvidia-cublas==13.0.2.14"      # libcublas.so.13, libcublasLt.so.13 (candle's matmul)
    "nvidia-curand==10.4.0.35"      # libcurand.so.10 (candle's device RNG)
)

log() { echo "build-cuda: $*" >&2; }
die() { echo "build-cuda: error: $*" >&2; exit 1; }

install_toolchain() {
    local stamp="$CUDA_ASSETS/wheels.stamp"
    local want
    want="$(printf '%s\n' "${WHEELS[@]}")"
    if [ -f "$stamp" ] && [ "$(cat "$stamp")" = "$want" ] && [ -x "$VENV/bin/python" ]; then
        return
    fi
    mkdir -p "$CUDA_ASSETS"
    [ -x "$VENV/bin/python" ] || "$PY" -m venv "$VENV" || die "cannot create venv $VENV"
    log "installing ${WHEELS[*]}"
    "$VENV/bin/pip" install --quiet --disable-pip-version-check "${WHEELS[@]}" \
        || die "pip install of the CUDA wheels failed"
    echo "$want" >"$stamp"
}

cuda_root() {
    "$VENV/bin/python" - <<'EOF'
import pathlib, nvidia
print(pathlib.Path(list(nvidia.__path__)[0]) / "cu13")
EOF
}

# Unversioned names for the linker (`-lcublas` wants libcublas.so) and the libcuda stub.
prepare_link_libs() {
    local root="$1" lib
    for lib in cudart cublas cublasLt nvrtc curand; do
        local real
        real="$(ls "$root/lib/lib$lib.so."* 2>/dev/null | grep -E "lib$lib\.so\.[0-9]+$" | head -n1)" \
            || true
        [ -n "$real" ] || die "lib$lib.so.* missing under $root/lib (wheel layout changed?)"
        ln -sfn "$(basename "$real")" "$root/lib/lib$lib.so"
    done
    local stubs="$root/lib/stubs"
    if [ ! -f "$stubs/libcuda.so" ]; then
        mkdir -p "$stubs"
        log "building the libcuda link stub from $root/include/cuda.h"
        # Every driver entry point after macro expansion (cuCtxCreate -> cuCtxCreate_v2, ...).
        gcc -E -P -I"$root/include" "$root/include/cuda.h" \
            | grep -oE '\bcu[A-Z][A-Za-z0-9_]*[[:space:]]*\(' | tr -d '( \t' | sort -u \
            | awk '{ printf "void %s(void) {}\n", $1 }' >"$stubs/libcuda_stub.c"
        [ -s "$stubs/libcuda_stub.c" ] || die "no cu* symbols found in cuda.h"
        gcc -shared -fPIC -Wl,-soname,libcuda.so.1 -o "$stubs/libcuda.so.tmp" "$stubs/libcuda_stub.c"
        mv "$stubs/libcuda.so.tmp" "$stubs/libcuda.so"
    fi
}

main() {
    install_toolchain
    local root
    root="$(cuda_root)"
    [ -x "$root/bin/nvcc" ] || die "nvcc not found at $root/bin/nvcc"
    prepare_link_libs "$root"

    export CUDA_ROOT="$root"
    export CUDA_HOME="$root"
    export NVCC="$root/bin/nvcc"
    export PATH="$root/bin:$root/nvvm/bin:$PATH"
    export CUDA_COMPUTE_CAP="${CUDA_COMPUTE_CAP:-90}"
    export LIBRARY_PATH="$root/lib:$root/lib/stubs${LIBRARY_PATH:+:$LIBRARY_PATH}"
    # cudaforge spreads nvcc jobs over rayon threads, one per core by default.
    export CUDAFORGE_THREADS="${CUDAFORGE_THREADS:-$(nproc)}"

    if [ "${1:-}" = "--env" ]; then
        for v in CUDA_ROOT CUDA_HOME NVCC PATH CUDA_COMPUTE_CAP LIBRARY_PATH; do
            printf 'export %s=%q\n' "$v" "${!v}"
        done
        return
    fi

    log "nvcc: $("$NVCC" --version | tail -n1); CUDA_COMPUTE_CAP=$CUDA_COMPUTE_CAP"
    local start=$SECONDS
    (cd "$REPO" && cargo build --release -p madiff-cli --features cuda "$@")
    log "built $REPO/target/release/madiff in $((SECONDS - start)) s"
    make_dist "$REPO/target/release/madiff"
}

# A portable copy: stripped (debug info and symbols) and xz-compressed, small enough to copy to
# a GPU machine (the binary itself is ~150 MB with debug info,
# ~63 MB stripped, mostly candle's sm_90 cubins and PTX). gpu-check.sh unpacks it.
make_dist() {
    local bin="$1" dist="$CUDA_ASSETS/dist"
    mkdir -p "$dist"
    objcopy --strip-all "$bin" "$dist/madiff.tmp" || die "objcopy --strip-all $bin failed"
    xz -T0 -6 -c "$dist/madiff.tmp" >"$dist/madiff.xz.tmp" || die "xz failed"
    mv "$dist/madiff.xz.tmp" "$dist/madiff.xz"
    rm -f "$dist/madiff.tmp"
    log "$(stat -c %s "$bin") bytes: $bin; $(stat -c %s "$dist/madiff.xz") bytes: $dist/madiff.xz (copy this to a GPU machine)"
}

main "$@"
