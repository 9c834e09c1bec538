#!/usr/bin/env python3
"""MediaPipe yardstick for `madiff hands`: accuracy and speed against MediaPipe's own Python hand
solution (mediapipe 0.10.21 and its bundled TFLite models) on the same frames, in the same run.

Needs `scripts/setup-assets.sh` (opencv-doc's handSrc.jpg and tree.avi, .assets/venv-mediapipe)
and a built `madiff` binary. Run with the MediaPipe venv's python:

    .assets/venv-mediapipe/bin/python scripts/hands_yardstick.py --madiff target/debug/madiff \
        --out target/hands-yardstick.json

Reports (JSON on stdout and in --out):
  accuracy:  on handSrc.jpg (static mode) and every frame of tree.avi (video mode, 2 hands):
             frame agreement (both find the same hands, matched by landmark centroid within 10 %
             of the diagonal), agreement on frames where either finds a hand, box IoU of matched
             hands (box of the 21 landmarks), median landmark distance in pixels and as a
             fraction of the diagonal, and handedness agreement (MediaPipe's label is for a
             mirrored image; madiff writes the unmirrored side, so one is flipped to compare).
  synthetic: clips of madiff's synthetic world at 456x256 and 960x540 (`madiff synth`, rendered
             capsule hands, truth from synth_manifest.json's hands_local): detection rate and
             error of the nearest hand's box centre to the true hand, for both tools.
  speed:     tree.avi resized to 456x256 and to 960x540 (both tools see the same frames):
             frames per second of madiff end to end (decoding included), of madiff's tracker
             alone, and of MediaPipe's process() alone (decoding excluded), on the threads each
             uses by default.
"""
import argparse
import re
import json
import os
import statistics
import subprocess
import sys
import tempfile
import time

import cv2
import mediapipe as mp
import numpy as np

REPO = os.path.dirname(os.path.dirname(os.path.abspath(__file__)))
DATA = os.path.join(REPO, ".assets", "opencv-doc")


def mediapipe_run(frames, static):
    """MediaPipe's hands on RGB frames: per frame a list of (landmarks px [21x3], label, score)."""
    out, seconds = [], 0.0
    with mp.solutions.hands.Hands(
        static_image_mode=static, max_num_hands=2, model_complexity=1,
        min_detection_confidence=0.5, min_tracking_confidence=0.5,
    ) as hands:
        for rgb in frames:
            h, w = rgb.shape[:2]
            t = time.perf_counter()
            res = hands.process(rgb)
            seconds += time.perf_counter() - t
            found = []
            for lm, hd in zip(res.multi_hand_landmarks or [], res.multi_handedness or []):
                pts = np.array([[p.x * w, p.y * h, p.z * w] for p in lm.landmark], np.float64)
                c = hd.classification[0]
                found.append((pts, c.label.lower(), c.score))
            out.append(found)
    return out, seconds


def madiff_run(binary, path, static, tmp):
    out = os.path.join(tmp, "hands.json")
    cmd = [binary, "hands", path, "--out", out, "--quiet"] + (["--static-images"] if static else [])
    t = time.perf_counter()
    summary = json.loads(subprocess.run(cmd, check=True, capture_output=True, text=True).stdout)
    seconds = time.perf_counter() - t
    with open(out) as f:
        data = json.load(f)
    frames = []
    for fr in data["frames"]:
        frames.append([(np.array(hd["landmarks"], np.float64), hd["handedness"], hd["score"]) for hd in fr["hands"]])
    return frames, seconds, summary


def box(pts):
    return np.array([pts[:, 0].min(), pts[:, 1].min(), pts[:, 0].max(), pts[:, 1].max()])


def iou(a, b):
    w = max(0.0, min(a[2], b[2]) - max(a[0], b[0]))
    h = max(0.0, min(a[3], b[3]) - max(a[1], b[1]))
    inter = w * h
    union = (a[2] - a[0]) * (a[3] - a[1]) + (b[2] - b[0]) * (b[3] - b[1]) - inter
    return inter / union if union > 0 else 0.0


def compare(ours, theirs, diag):
    """Greedy matching per frame by landmark centroid; the measures of the module doc."""
    agree = any_hand = agree_any = 0
    ious, dists, sides = [], [], []
    for a, b in zip(ours, theirs):
        pairs, used = [], set()
        cand = sorted(
            (np.linalg.norm(p[0][:, :2].mean(0) - q[0][:, :2].mean(0)), i, j)
            for i, p in enumerate(a) for j, q in enumerate(b)
        )
        taken_a = set()
        for d, i, j in cand:
            if d < 0.1 * diag and i not in taken_a and j not in used:
                taken_a.add(i)
                used.add(j)
                pairs.append((a[i], b[j]))
        same = len(pairs) == len(a) == len(b)
        agree += same
        if a or b:
            any_hand += 1
            agree_any += same
        for p, q in pairs:
            ious.append(iou(box(p[0]), box(q[0])))
            dists.extend(np.linalg.norm(p[0][:, :2] - q[0][:, :2], axis=1).tolist())
            # MediaPipe's label assumes a mirrored image; madiff's is the unmirrored side.
            flipped = {"left": "right", "right": "left"}[q[1]]
            sides.append(p[1] == flipped)
    n = len(ours)
    med = statistics.median(dists) if dists else None
    return {
        "frames": n,
        "frames_with_a_hand_in_either": any_hand,
        "madiff_hands": sum(len(a) for a in ours),
        "mediapipe_hands": sum(len(b) for b in theirs),
        "frame_agreement": agree / n,
        "agreement_on_frames_with_a_hand": agree_any / any_hand if any_hand else None,
        "matched_hands": len(ious),
        "box_iou_mean": float(np.mean(ious)) if ious else None,
        "box_iou_median": float(np.median(ious)) if ious else None,
        "landmark_distance_median_px": med,
        "landmark_distance_median_of_diagonal": med / diag if med is not None else None,
        "handedness_agreement": float(np.mean(sides)) if sides else None,
    }


FFMPEG = os.path.join(REPO, ".assets", "ffmpeg", "ffmpeg")


def read_video(path, size=None):
    """Every frame as RGB, decoded by the same ffmpeg madiff uses (OpenCV's wheel misses frames
    of Cinepak videos); `size` rescales with ffmpeg's area filter."""
    probe = subprocess.run([FFMPEG, "-hide_banner", "-i", path], capture_output=True, text=True).stderr
    w, h = map(int, re.search(r"Video:.*?(\d{2,5})x(\d{2,5})", probe).groups())
    cmd = [FFMPEG, "-v", "error", "-i", path]
    if size:
        cmd += ["-vf", f"scale={size[0]}:{size[1]}:flags=area"]
        w, h = size
    cmd += ["-f", "rawvideo", "-pix_fmt", "rgb24", "-"]
    raw = subprocess.run(cmd, check=True, capture_output=True).stdout
    n = len(raw) // (w * h * 3)
    return [np.frombuffer(raw, np.uint8, w * h * 3, i * w * h * 3).reshape(h, w, 3).copy() for i in range(n)]


def markdown(r):
    """The report as the tables of docs/hands.md."""
    f = lambda v, d=3: "–" if v is None else (f"{v:.{d}f}" if isinstance(v, float) else str(v))
    out = [f"Against MediaPipe's own Python solution (mediapipe {r['mediapipe']}, its bundled TFLite models), "
           "same frames, same run (`scripts/hands_yardstick.py`):", "",
           "| footage | frames | frames with a hand (either) | hands madiff / MediaPipe | frame agreement | agreement where either has a hand | box IoU (median) | landmark distance, median | of the diagonal | handedness agreement |",
           "|---|---|---|---|---|---|---|---|---|---|"]
    for name, a in r["accuracy"].items():
        out.append(f"| {name} | {a['frames']} | {a['frames_with_a_hand_in_either']} | {a['madiff_hands']} / {a['mediapipe_hands']} | "
                   f"{f(a['frame_agreement'])} | {f(a['agreement_on_frames_with_a_hand'])} | {f(a['box_iou_median'])} | "
                   f"{f(a['landmark_distance_median_px'], 1)} px | {100 * a['landmark_distance_median_of_diagonal']:.2f} % | {f(a['handedness_agreement'], 2)} |")
    if r.get("synthetic"):
        out += ["", "On the synthetic world's rendered hands (truth: the hand position the world placed):", "",
                "| frames | tool | frames | detection rate | box-centre error, median |", "|---|---|---|---|---|"]
        for size, tools in r["synthetic"].items():
            for tool, v in tools.items():
                out.append(f"| {size} | {tool} | {v['frames']} | {f(v['detection_rate'])} | {f(v['centre_error_median_px'], 1)} px |")
    if r.get("speed"):
        out += ["", "Speed on 2 cores, tree.avi resized (both tools see the same frames):", "",
                "| frames | madiff end to end (decoding included) | madiff tracker alone | MediaPipe process() alone | ratio end to end | ratio tracker alone |",
                "|---|---|---|---|---|---|"]
        for size, v in r["speed"].items():
            out.append(f"| {size} | {v['madiff_fps_end_to_end']:.1f} fps | {v['madiff_fps_tracker_only']:.1f} fps | "
                       f"{v['mediapipe_fps_process_only']:.1f} fps | {v['ratio_end_to_end_over_mediapipe']:.2f}× | {v['ratio_tracker_only_over_mediapipe']:.2f}× |")
    return "\n".join(out) + "\n"


def main():
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("--madiff", default=os.path.join(REPO, "target", "debug", "madiff"))
    ap.add_argument("--out", default=None)
    ap.add_argument("--no-speed", action="store_true", help="accuracy only")
    ap.add_argument("--synth-clips", type=int, default=8, help="synthetic clips per frame size")
    ap.add_argument("--markdown", default=None, help="also write the tables of docs/hands.md here")
    args = ap.parse_args()
    report = {"mediapipe": mp.__version__, "accuracy": {}, "speed": {}}
    with tempfile.TemporaryDirectory() as tmp:
        photo = os.path.join(DATA, "handSrc.jpg")
        rgb = cv2.cvtColor(cv2.imread(photo), cv2.COLOR_BGR2RGB)
        theirs, _ = mediapipe_run([rgb], static=True)
        ours, _, _ = madiff_run(args.madiff, photo, True, tmp)
        h, w = rgb.shape[:2]
        report["accuracy"]["handSrc.jpg"] = compare(ours, theirs, float(np.hypot(w, h)))

        video = os.path.join(DATA, "tree.avi")
        frames = read_video(video)
        theirs, _ = mediapipe_run(frames, static=False)
        ours, _, _ = madiff_run(args.madiff, video, False, tmp)
        if len(ours) != len(theirs):
            sys.exit(f"frame counts differ: madiff {len(ours)}, ffmpeg {len(theirs)}")
        h, w = frames[0].shape[:2]
        report["accuracy"]["tree.avi"] = compare(ours, theirs, float(np.hypot(w, h)))

        report["synthetic"] = {}
        for w, h in [(456, 256), (960, 540)]:
            root = os.path.join(tmp, f"synth{w}")
            subprocess.run([args.madiff, "synth", "--out", root, "--clips", str(args.synth_clips), "--seed", "11",
                            "--size", f"{w}x{h}"], check=True, capture_output=True)
            with open(os.path.join(root, "synth_manifest.json")) as f:
                manifest = json.load(f)
            per_tool = {"madiff": [], "mediapipe": []}
            for clip in manifest["clips"]:
                folder = os.path.join(root, "video_clips_hand", clip["id"])
                names = sorted(n for n in os.listdir(folder) if n.endswith(".jpg"))
                frames = [cv2.cvtColor(cv2.imread(os.path.join(folder, n)), cv2.COLOR_BGR2RGB) for n in names]
                ours, _, _ = madiff_run(args.madiff, folder, False, tmp)
                theirs, _ = mediapipe_run(frames, static=False)
                truth = clip["hands_local"]
                for tool, found in [("madiff", ours), ("mediapipe", theirs)]:
                    for hands, t in zip(found, truth):
                        if t is None:
                            continue
                        errs = [float(np.linalg.norm((box(p[0])[:2] + box(p[0])[2:]) / 2 - np.array(t))) for p in hands]
                        per_tool[tool].append(min(errs) if errs else None)
            report["synthetic"][f"{w}x{h}"] = {
                tool: {
                    "frames": len(v),
                    "detection_rate": sum(e is not None for e in v) / len(v),
                    "centre_error_median_px": statistics.median([e for e in v if e is not None]) if any(e is not None for e in v) else None,
                }
                for tool, v in per_tool.items()
            }

        if not args.no_speed:
            for w, h in [(456, 256), (960, 540)]:
                frames = read_video(video, (w, h))
                folder = os.path.join(tmp, f"{w}x{h}")
                os.makedirs(folder)
                for i, f in enumerate(frames):
                    cv2.imwrite(os.path.join(folder, f"{i:05d}.png"), cv2.cvtColor(f, cv2.COLOR_RGB2BGR))
                clip = os.path.join(tmp, f"{w}x{h}.mp4")
                subprocess.run([FFMPEG, "-v", "error", "-y", "-framerate", "15", "-i", os.path.join(folder, "%05d.png"),
                                "-c:v", "libx264", "-crf", "12", "-pix_fmt", "yuv444p", clip], check=True)
                decoded = read_video(clip)
                _, mp_seconds = mediapipe_run(decoded, static=False)
                _, md_seconds, summary = madiff_run(args.madiff, clip, False, tmp)
                n = len(decoded)
                report["speed"][f"{w}x{h}"] = {
                    "frames": n,
                    "madiff_fps_end_to_end": n / md_seconds,
                    "madiff_fps_tracker_only": 1000.0 / summary["tracking_ms_per_frame"],
                    "mediapipe_fps_process_only": n / mp_seconds,
                    "ratio_end_to_end_over_mediapipe": (n / md_seconds) / (n / mp_seconds),
                    "ratio_tracker_only_over_mediapipe": (1000.0 / summary["tracking_ms_per_frame"]) / (n / mp_seconds),
                }
    text = json.dumps(report, indent=2)
    print(text)
    if args.markdown:
        with open(args.markdown, "w") as f:
            f.write(markdown(report))
    if args.out:
        with open(args.out + ".tmp", "w") as f:
            f.write(text + "\n")
        os.replace(args.out + ".tmp", args.out)


if __name__ == "__main__":
    main()
