#!/usr/bin/env bash
# Bounded load test of `madiff serve` on loopback: N concurrent streams of the same 456×256 clip
# (the hand part of tree.avi) at FPS frames per second each, a keyframe every EVERY frames,
# SAMPLES samples per forecast. Every stream stops by itself after FRAMES frames.
#
#   bash scripts/serve-load.sh RUN [LABEL]      (RUN: a run folder or checkpoint)
#   STREAMS="1 8 32" FPS=4 EVERY=1 FRAMES=99 SAMPLES=10 WORKERS=0 SERVE_ARGS= (defaults;
#   SERVE_ARGS: more `madiff serve` flags, e.g. "--egomotion-downscale 2")
#
# Writes target/serve-load/LABEL-N.json (the client's load report) and prints a markdown table.
set -euo pipefail
cd "$(dirname "$0")/.."
run=${1:?usage: scripts/serve-load.sh RUN [LABEL]}
label=${2:-$(basename "$run")}
streams=${STREAMS:-"1 8 32"}
fps=${FPS:-4}
every=${EVERY:-1}
frames=${FRAMES:-99}
samples=${SAMPLES:-10}
workers=${WORKERS:-0}
out=target/serve-load
mkdir -p "$out"
cargo build -q -p madiff-cli
bin=target/debug/madiff
ffmpeg=.assets/ffmpeg/ffmpeg
[ -x "$ffmpeg" ] || ffmpeg=ffmpeg
clip=$out/tree-hand-456x256.mp4
if [ ! -s "$clip" ]; then
  "$ffmpeg" -v error -y -i .assets/opencv-doc/tree.avi \
    -vf 'fps=15,select=gte(n\,400),setpts=PTS-STARTPTS,scale=456:342,crop=456:256:0:0' -pix_fmt yuv420p "$clip"
fi
for n in $streams; do
  log=$out/$label-$n.serve.log
  "$bin" serve --checkpoint "$run" --listen 127.0.0.1:0 --workers "$workers" ${SERVE_ARGS:-} 2> "$log" &
  pid=$!
  url=
  for _ in $(seq 100); do
    url=$(grep -o 'http://[0-9.:]*' "$log" | head -1 || true)
    [ -n "$url" ] && break
    sleep 0.1
  done
  [ -n "$url" ] || { cat "$log"; kill "$pid"; exit 1; }
  echo "== $label: $n streams at $fps frames/s, a keyframe every $every ($url), load $(cut -d' ' -f1 /proc/loadavg)" >&2
  "$bin" client --server "$url" "$clip" --load --streams "$n" --fps "$fps" --every "$every" --samples "$samples" \
    --max-frames "$frames" --out "$out/$label-$n.json" > /dev/null || echo "streams $n: frames not accounted" >&2
  kill -TERM "$pid"
  wait "$pid" || true
done
python3 - "$out" "$label" $streams <<'PY'
import json, sys
out, label, streams = sys.argv[1], sys.argv[2], sys.argv[3:]
print(f"| {label}: streams | keyframes/s asked | forecasts/s | dropped frames | p50 ms | p99 ms | p99 queue | p99 hands | p99 homography | p99 features | p99 forecast |")
print("|---|---|---|---|---|---|---|---|---|---|---|")
for n in streams:
    r = json.load(open(f"{out}/{label}-{n}.json"))
    st = dict((k, v) for k, v in r["stages"])
    asked = r["keyframes_asked"] / r["wall_s"]
    drop = f'{r["dropped"]} of {r["sent"]}'
    print(f'| {n} | {asked:.1f} | {r["forecasts_per_s"]:.1f} | {drop} | {st["total"]["p50"]:.0f} | {st["total"]["p99"]:.0f} | '
          f'{st["queue"]["p99"]:.0f} | {st["tracking"]["p99"]:.0f} | {st["homography"]["p99"]:.0f} | {st["features"]["p99"]:.0f} | {st["forecast"]["p99"]:.0f} |')
PY
