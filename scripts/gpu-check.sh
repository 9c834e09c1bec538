#!/usr/bin/env bash
# GPU parity and speed check of the CUDA build, in one short run (a few minutes on an H100;
# needs no network). Run it from the repository root on the machine with the GPU, with the
# release binary built by scripts/build-cuda.sh (or its stripped copy .assets/cuda/dist/madiff.xz
# when the binary was built elsewhere):
#
#       scripts/gpu-check.sh
#
# Inputs (environment, all optional):
#   MADIFF_BIN         the CUDA build of madiff (default: .assets/cuda/dist/madiff.xz, the
#                      stripped, compressed copy build-cuda.sh leaves, unpacked to /tmp; else
#                      target/release/madiff)
#   MADIFF_GOLDEN      a golden file (default: golden/madiff_small.safetensors in the repository)
#   MADIFF_CUDA_LIBS   folder(s) holding libcublas.so.13, libcublasLt.so.13, libcurand.so.10,
#                      libnvrtc.so.13, libcudart.so.13 (default: found under python3's `nvidia`
#                      wheels, /usr/local/cuda*/lib64, or the ldconfig cache)
#   OUT                where every output goes (default ./gpu-check-out)
#
# Writes four files under $OUT: env.txt (GPU, driver,
# the libraries the binary resolves), summary.txt (one line per step plus the key numbers),
# golden_cuda.json (the full parity report) and steps.log (every step's JSON and stderr:
# golden on cuda and cpu; denoiser call and training step, official preset, B = 64, L = 40, on
# cuda and on the CPU of the same machine; the scan alone on cuda).
# Exit status: 0 when golden on cuda is ok and every step ran, 1 otherwise, 3 when the binary
# cannot load its CUDA libraries.
set -uo pipefail

REPO="$(cd "$(dirname "${BASH_SOURCE[0]}")/.." && pwd)"
cd "$REPO"
OUT="${OUT:-$REPO/gpu-check-out}"
mkdir -p "$OUT"
SUMMARY="$OUT/summary.txt"
WORK="$(mktemp -d)"
: >"$SUMMARY"
log() { echo "gpu-check: $*" | tee -a "$SUMMARY" >&2; }

BIN="${MADIFF_BIN:-}"
if [ -z "$BIN" ] && [ -f "$REPO/.assets/cuda/dist/madiff.xz" ]; then
    BIN="$WORK/madiff"
    if command -v xz >/dev/null 2>&1; then
        xz -dc "$REPO/.assets/cuda/dist/madiff.xz" >"$BIN"
    else
        python3 -c 'import lzma, sys, shutil; shutil.copyfileobj(lzma.open(sys.argv[1]), open(sys.argv[2], "wb"))' \
            "$REPO/.assets/cuda/dist/madiff.xz" "$BIN"
    fi || { log "cannot unpack .assets/cuda/dist/madiff.xz"; exit 3; }
    chmod +x "$BIN"
fi
BIN="${BIN:-$REPO/target/release/madiff}"

[ -x "$BIN" ] || { log "no executable at $BIN (build it with scripts/build-cuda.sh)"; exit 3; }

# --- CUDA user-space libraries -------------------------------------------------------------
find_lib_dirs() {
    local d
    if [ -n "${MADIFF_CUDA_LIBS:-}" ]; then echo "$MADIFF_CUDA_LIBS" | tr ':' '\n'; fi
    for py in python3 python /opt/torch/.venv/bin/python3; do
        command -v "$py" >/dev/null 2>&1 || [ -x "$py" ] || continue
        "$py" - 2>/dev/null <<'EOF'
import pathlib
try:
    import nvidia
except Exception:
    raise SystemExit
for root in nvidia.__path__:
    for lib in pathlib.Path(root).glob("*/lib"):
        print(lib)
EOF
    done
    for d in /usr/local/cuda/lib64 /usr/local/cuda-13*/lib64 /usr/local/cuda/targets/x86_64-linux/lib; do
        [ -d "$d" ] && echo "$d"
    done
}
LIBDIRS="$(find_lib_dirs | awk 'NF && !seen[$0]++' | paste -sd: -)"
export LD_LIBRARY_PATH="${LIBDIRS}${LD_LIBRARY_PATH:+:$LD_LIBRARY_PATH}"

{
    echo "date: $(date -u +%FT%TZ)"
    echo "binary: $BIN ($(stat -c %s "$BIN") bytes)"
    echo "LD_LIBRARY_PATH=$LD_LIBRARY_PATH"
    nvidia-smi --query-gpu=name,driver_version,memory.total,compute_cap --format=csv 2>&1 || echo "nvidia-smi failed"
    echo "--- ldd"
    ldd "$BIN" 2>&1
} >"$OUT/env.txt"
if grep -q "=> not found" "$OUT/env.txt"; then
    log "the binary cannot load: $(grep '=> not found' "$OUT/env.txt" | awk '{print $1}' | paste -sd' ' -)"
    log "set MADIFF_CUDA_LIBS to a folder holding them (CUDA 13 wheels: nvidia-cublas, nvidia-curand, nvidia-cuda-nvrtc, nvidia-cuda-runtime)"
    exit 3
fi
log "libraries resolve; GPU: $(sed -n 5p "$OUT/env.txt")"

# --- golden parity -------------------------------------------------------------------------
GOLDEN="${MADIFF_GOLDEN:-golden/madiff_small.safetensors}"
[ -f "$GOLDEN" ] || GOLDEN=""
STATUS=0
step() { # name timeout_s command...
    local name="$1" limit="$2"
    shift 2
    local t0=$SECONDS
    timeout "$limit" "$@" >"$WORK/$name.json" 2>"$WORK/$name.err"
    local rc=$?
    log "$name: rc=$rc in $((SECONDS - t0)) s$( [ $rc -ne 0 ] && echo "; $(tail -n 2 "$WORK/$name.err" | tr '\n' ' ')")"
    {
        echo "===== $name (rc=$rc): $*"
        cat "$WORK/$name.json"
        echo "----- stderr"
        tail -n 40 "$WORK/$name.err"
    } >>"$OUT/steps.log"
    return $rc
}
summarise_golden() { # name
    python3 - "$WORK/$1.json" <<'EOF' 2>/dev/null | tee -a "$SUMMARY" >&2
import json, sys
r = json.load(open(sys.argv[1]))
bad = [k for k, v in r["tensors"].items() if not v["ok"]]
worst = max(r["tensors"].items(), key=lambda kv: kv[1]["max_abs"] if kv[1]["max_abs"] == kv[1]["max_abs"] else 1e30)
print(f"  ok={r['ok']} tensors={len(r['tensors'])} failing={bad[:8]} worst max_abs={worst[0]}:{worst[1]['max_abs']:.3g}")
EOF
}
if [ -n "$GOLDEN" ]; then
    log "golden file: $GOLDEN"
    step golden_cuda 120 "$BIN" golden --device cuda "$GOLDEN" || STATUS=1
    summarise_golden golden_cuda
    cp "$WORK/golden_cuda.json" "$OUT/golden_cuda.json"
    step golden_cpu 90 "$BIN" golden --device cpu "$GOLDEN" || STATUS=1
    summarise_golden golden_cpu
else
    log "no golden file found (set MADIFF_GOLDEN); parity not checked"
    STATUS=1
fi

# --- speed: official preset, B = 64, L = 40 ------------------------------------------------
summarise_bench() { # name
    python3 - "$WORK/$1.json" <<'EOF' 2>/dev/null | tee -a "$SUMMARY" >&2
import json, sys
r = json.load(open(sys.argv[1]))
keys = ["device", "mode", "ms_per_clip", "gflops", "sgemm_gflops", "efficiency", "forward_ms", "forward_backward_ms"]
print("  " + " ".join(f"{k}={r[k]:.4g}" if isinstance(r.get(k), float) else f"{k}={r[k]}" for k in keys if k in r))
EOF
}
B=(--preset official --batch 64 --len 40)
step bench_cuda_call 90 "$BIN" bench denoiser "${B[@]}" --iters 20 --device cuda || STATUS=1
summarise_bench bench_cuda_call
step bench_cuda_train 120 "$BIN" bench denoiser "${B[@]}" --train --iters 10 --device cuda || STATUS=1
summarise_bench bench_cuda_train
step bench_cuda_scan 60 "$BIN" bench scan --batch 64 --len 40 --iters 20 --device cuda || STATUS=1
summarise_bench bench_cuda_scan
step bench_cpu_call 60 "$BIN" bench denoiser "${B[@]}" --iters 2 --device cpu || STATUS=1
summarise_bench bench_cpu_call
step bench_cpu_train 90 "$BIN" bench denoiser "${B[@]}" --train --iters 1 --device cpu || STATUS=1
summarise_bench bench_cpu_train

log "done, status $STATUS"
exit $STATUS
