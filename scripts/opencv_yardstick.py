#!/usr/bin/env python3
"""OpenCV yardstick for madiff-geometry: accuracy and speed of `madiff homography pair`
against OpenCV SIFT + BFMatcher (k=2, ratio 0.7) + findHomography (RANSAC, 4 px) on the same
pairs, in the same run, on the same number of threads.

Needs `scripts/setup-assets.sh` (assets + the .assets/venv with opencv-python-headless) and a
built `madiff` binary. Run with the venv's python:

    .assets/venv/bin/python scripts/opencv_yardstick.py --madiff target/debug/madiff \
        --warps 50 --out target/yardstick.json

Reports (JSON on stdout and in --out):
  graf:      mean corner error on graf1/graf3 vs H1to3p, both argument orders (both tools)
  warps:     per-warp corner errors on random warps of scikit-image photos (rotation <= 15 deg,
             scale 0.8-1.25, perspective <= 1e-4, noise, JPEG), medians, ratio madiff/OpenCV
  downscale: the same warps at 960x540 with --downscale 2 (the accuracy it costs)
  online:    warps at 456x256 (the service's frames): native SIFT on the 2x upsampled frame
             (predict's setting), --no-upsample (the service's default) and --downscale 2,
             median corner error and time per pair
  speed:     per pair at 960x540 and 456x256 (both detections + matching + homography), medians
             of wall time and of process CPU time (less sensitive to other load), ratios
             madiff/OpenCV, and madiff's online figure (one new frame + estimate)
Pairs and warps are deterministic for --seed.
"""
import argparse
import json
import os
import statistics
import subprocess
import sys
import tempfile
import time

import cv2
import numpy as np

REPO = os.path.dirname(os.path.dirname(os.path.abspath(__file__)))


def corner_error(h_est, h_true, w, h):
    corners = np.float64([[0, 0], [w, 0], [w, h], [0, h]]).reshape(1, -1, 2)
    a = cv2.perspectiveTransform(corners, np.asarray(h_est, np.float64))[0]
    b = cv2.perspectiveTransform(corners, np.asarray(h_true, np.float64))[0]
    return float(np.linalg.norm(a - b, axis=1).mean())


class OpenCV:
    """The reference pipeline: OpenCV SIFT, BFMatcher 2-NN with ratio 0.7, RANSAC at 4 px."""

    def __init__(self, threads):
        cv2.setNumThreads(threads)
        self.sift = cv2.SIFT_create()
        self.bf = cv2.BFMatcher(cv2.NORM_L2)

    def pair(self, a, b):
        """H mapping b's pixels into a's, inliers, matches, seconds (detect both + match + RANSAC)."""
        t0, c0 = time.perf_counter(), time.process_time()
        ka, da = self.sift.detectAndCompute(a, None)
        kb, db = self.sift.detectAndCompute(b, None)
        good = []
        if da is not None and db is not None and len(ka) >= 2:
            for m in self.bf.knnMatch(db, da, k=2):
                if len(m) == 2 and m[0].distance < 0.7 * m[1].distance:
                    good.append(m[0])
        h, inl = np.eye(3), 0
        if len(good) > 4:
            src = np.float32([kb[g.queryIdx].pt for g in good])
            dst = np.float32([ka[g.trainIdx].pt for g in good])
            est, mask = cv2.findHomography(src, dst, cv2.RANSAC, 4.0)
            if est is not None and abs(np.linalg.det(est)) > 1e-12:
                h, inl = est, int(mask.sum())
        self.last_cpu = time.process_time() - c0
        return h, inl, len(good), time.perf_counter() - t0


def madiff_pair(binary, a_path, b_path, threads, extra=(), repeat=1):
    env = dict(os.environ, RAYON_NUM_THREADS=str(threads))
    # The yardstick compares estimators on wide-baseline pairs (graf's 40 degree viewpoint, warps up
    # to 15 degrees and 1.25x), which the consecutive-frame plausibility gates are not meant for.
    cmd = [binary, "homography", "pair", a_path, b_path, "--json", "--timing", "--repeat", str(repeat),
           "--no-gates", *extra]
    out = subprocess.run(cmd, env=env, capture_output=True, text=True)
    if out.returncode != 0:
        raise RuntimeError(f"{' '.join(cmd)} failed: {out.stderr.strip()}")
    return json.loads(out.stdout)


def random_warp(rng, w, h):
    """Rotation <= 15 deg, scale 0.8-1.25, perspective <= 1e-4, shift <= 5 % about the centre."""
    ang = np.deg2rad(rng.uniform(-15, 15))
    s = np.exp(rng.uniform(np.log(0.8), np.log(1.25)))
    px, py = rng.uniform(-1e-4, 1e-4, size=2)
    tx, ty = rng.uniform(-0.05, 0.05) * w, rng.uniform(-0.05, 0.05) * h
    c = np.array([[1, 0, w / 2], [0, 1, h / 2], [0, 0, 1]])
    ci = np.array([[1, 0, -w / 2], [0, 1, -h / 2], [0, 0, 1]])
    rs = np.array([[s * np.cos(ang), -s * np.sin(ang), tx], [s * np.sin(ang), s * np.cos(ang), ty], [0, 0, 1]])
    p = np.array([[1, 0, 0], [0, 1, 0], [px, py, 1]])
    return c @ p @ rs @ ci


def degrade(rng, img):
    """Gaussian noise (sigma 1-4 grey levels) then JPEG at quality 70-95."""
    noisy = np.clip(img.astype(np.float32) + rng.normal(0, rng.uniform(1, 4), img.shape), 0, 255).astype(np.uint8)
    ok, enc = cv2.imencode(".jpg", noisy, [cv2.IMWRITE_JPEG_QUALITY, int(rng.integers(70, 96))])
    return cv2.imdecode(enc, cv2.IMREAD_COLOR)


def photos(assets):
    d = os.path.join(assets, "skimage")
    out = []
    for name in sorted(os.listdir(d)):
        img = cv2.imread(os.path.join(d, name), cv2.IMREAD_COLOR)
        if img is not None and min(img.shape[:2]) >= 256 and img.std() > 20:
            out.append((name, img))
    if not out:
        sys.exit(f"no usable photos in {d}: run scripts/setup-assets.sh")
    return out


def write_pair(rng, img, size, stem):
    """A warped pair of `img` at `size` written as STEM_a.png / STEM_b.png: the paths and the truth."""
    a, b, truth = make_pair(rng, img, size)
    pa, pb = f"{stem}_a.png", f"{stem}_b.png"
    cv2.imwrite(pa, a)
    cv2.imwrite(pb, b)
    return pa, pb, truth


def make_pair(rng, img, size=None):
    if size is not None:
        img = cv2.resize(img, size, interpolation=cv2.INTER_AREA if img.shape[1] > size[0] else cv2.INTER_CUBIC)
    h, w = img.shape[:2]
    g = random_warp(rng, w, h)  # maps A's pixels into B
    b = cv2.warpPerspective(img, g, (w, h), flags=cv2.INTER_LINEAR, borderMode=cv2.BORDER_REFLECT)
    return degrade(rng, img), degrade(rng, b), np.linalg.inv(g)  # truth: B into A


def main():
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("--madiff", default=os.path.join(REPO, "target/debug/madiff"))
    ap.add_argument("--assets", default=os.path.join(REPO, ".assets"))
    ap.add_argument("--warps", type=int, default=50)
    ap.add_argument("--speed-pairs", type=int, default=3)
    ap.add_argument("--repeat", type=int, default=3)
    ap.add_argument("--threads", type=int, default=2)
    ap.add_argument("--seed", type=int, default=1)
    ap.add_argument("--skip", default="", help="comma list of sections to skip: graf,warps,downscale,online,speed")
    ap.add_argument("--out")
    args = ap.parse_args()
    if not os.path.exists(args.madiff):
        sys.exit(f"{args.madiff}: no madiff binary (cargo build -p madiff-cli)")
    skip = set(filter(None, args.skip.split(",")))
    cv = OpenCV(args.threads)
    rng = np.random.default_rng(args.seed)
    tmp = tempfile.mkdtemp(prefix="madiff-yardstick-")
    report = {"opencv": cv2.__version__, "threads": args.threads}

    if "graf" not in skip:
        d = os.path.join(args.assets, "opencv-doc")
        fs = cv2.FileStorage(os.path.join(d, "H1to3p.xml"), cv2.FILE_STORAGE_READ)
        h13 = fs.getNode("H13").mat()
        g1, g3 = (os.path.join(d, f) for f in ("graf1.png", "graf3.png"))
        i1, i3 = cv2.imread(g1), cv2.imread(g3)
        graf = {}
        # H maps graf1 into graf3 (A = graf3, B = graf1), compared with H1to3p on graf1's corners.
        h, inl, m, _ = cv.pair(i3, i1)
        graf["opencv"] = {"corner_error": corner_error(h, h13, 800, 640), "inliers": inl, "matches": m}
        r = madiff_pair(args.madiff, g3, g1, args.threads)
        graf["madiff"] = {"corner_error": corner_error(r["H"], h13, 800, 640), "inliers": r["inliers"], "matches": r["matches"]}
        # The other direction: H maps graf3 into graf1, compared with inverse(H1to3p) on graf3's corners,
        # and (corner_error_graf1) at the true correspondences of graf1's corners c: |H (H1to3p c) - c|.
        h, inl, m, _ = cv.pair(i1, i3)
        h31 = np.linalg.inv(h13)
        graf["opencv_reverse"] = {"corner_error": corner_error(h, h31, 800, 640),
                                  "corner_error_graf1": corner_error(h @ h13, np.eye(3), 800, 640), "inliers": inl, "matches": m}
        r = madiff_pair(args.madiff, g1, g3, args.threads)
        hm = np.asarray(r["H"], np.float64)
        graf["madiff_reverse"] = {"corner_error": corner_error(hm, h31, 800, 640),
                                  "corner_error_graf1": corner_error(hm @ h13, np.eye(3), 800, 640),
                                  "inliers": r["inliers"], "matches": r["matches"]}
        report["graf"] = graf
        print(json.dumps({"graf": graf}), file=sys.stderr)

    pics = photos(args.assets)
    if "warps" not in skip:
        rows = []
        for i in range(args.warps):
            name, img = pics[i % len(pics)]
            a, b, truth = make_pair(rng, img)
            pa, pb = os.path.join(tmp, f"w{i}_a.png"), os.path.join(tmp, f"w{i}_b.png")
            cv2.imwrite(pa, a)
            cv2.imwrite(pb, b)
            h, w = b.shape[:2]
            hc, inl, m, _ = cv.pair(a, b)
            r = madiff_pair(args.madiff, pa, pb, args.threads)
            rows.append({
                "photo": name, "size": [w, h],
                "opencv": corner_error(hc, truth, w, h), "opencv_inliers": inl,
                "madiff": corner_error(r["H"], truth, w, h), "madiff_inliers": r["inliers"], "madiff_ok": r["ok"],
            })
        med_cv = statistics.median(r["opencv"] for r in rows)
        med_md = statistics.median(r["madiff"] for r in rows)
        worse = sum(1 for r in rows if r["madiff"] > 1.2 * r["opencv"] and r["madiff"] > 0.5)
        report["warps"] = {
            "n": len(rows), "median_opencv": med_cv, "median_madiff": med_md, "ratio_of_medians": med_md / med_cv,
            "mean_opencv": statistics.mean(r["opencv"] for r in rows),
            "mean_madiff": statistics.mean(r["madiff"] for r in rows),
            "pairs_madiff_over_1.2x_opencv_and_over_0.5px": worse, "rows": rows,
        }
        print(json.dumps({k: v for k, v in report["warps"].items() if k != "rows"}), file=sys.stderr)

    if "downscale" not in skip:
        rows = []
        for i in range(min(args.warps, 20)):
            name, img = pics[i % len(pics)]
            pa, pb, truth = write_pair(rng, img, (960, 540), os.path.join(tmp, f"d{i}"))
            full = madiff_pair(args.madiff, pa, pb, args.threads)
            half = madiff_pair(args.madiff, pa, pb, args.threads, ["--downscale", "2"])
            rows.append({"photo": name, "full": corner_error(full["H"], truth, 960, 540), "full_ms": full["total_ms"],
                         "half": corner_error(half["H"], truth, 960, 540), "half_ms": half["total_ms"]})
        report["downscale"] = {
            "size": [960, 540], "n": len(rows),
            "median_error_full": statistics.median(r["full"] for r in rows),
            "median_error_downscale2": statistics.median(r["half"] for r in rows),
            "median_ms_full": statistics.median(r["full_ms"] for r in rows),
            "median_ms_downscale2": statistics.median(r["half_ms"] for r in rows),
            "rows": rows,
        }
        print(json.dumps({k: v for k, v in report["downscale"].items() if k != "rows"}), file=sys.stderr)

    if "online" not in skip:
        settings = {"upsampled": [], "no_upsample": ["--no-upsample"], "downscale2": ["--downscale", "2"]}
        rows = []
        for i in range(min(args.warps, 20)):
            name, img = pics[i % len(pics)]
            pa, pb, truth = write_pair(rng, img, (456, 256), os.path.join(tmp, f"o{i}"))
            row = {"photo": name}
            for key, extra in settings.items():
                r = madiff_pair(args.madiff, pa, pb, args.threads, extra, repeat=args.repeat)
                row[key] = corner_error(r["H"], truth, 456, 256)
                row[key + "_ms"] = r["total_ms"]
            rows.append(row)
        report["online"] = {"size": [456, 256], "n": len(rows), "rows": rows}
        for key in settings:
            report["online"]["median_error_" + key] = statistics.median(r[key] for r in rows)
            report["online"]["median_ms_" + key] = statistics.median(r[key + "_ms"] for r in rows)
        print(json.dumps({k: v for k, v in report["online"].items() if k != "rows"}), file=sys.stderr)

    if "speed" not in skip:
        speed = {}
        for size in [(960, 540), (456, 256)]:
            cv_t, md_t, md_online, md_det, cv_cpu, md_cpu = [], [], [], [], [], []
            for i in range(args.speed_pairs):
                name, img = pics[(3 * i + 1) % len(pics)]
                a, b, _ = make_pair(rng, img, size)
                pa, pb = os.path.join(tmp, f"s{i}_a.png"), os.path.join(tmp, f"s{i}_b.png")
                cv2.imwrite(pa, a)
                cv2.imwrite(pb, b)
                # Interleaved: OpenCV, madiff, OpenCV, madiff, ...
                for _ in range(args.repeat):
                    cv_t.append(cv.pair(a, b)[3] * 1e3)
                    cv_cpu.append(cv.last_cpu * 1e3)
                    r = madiff_pair(args.madiff, pa, pb, args.threads, repeat=5)
                    md_cpu.append(r["cpu_ms"])
                    md_t.append(r["total_ms"])
                    md_online.append(r["online_ms"])
                    md_det.append(r["detect_ms"])
            k = f"{size[0]}x{size[1]}"
            speed[k] = {
                "opencv_ms": statistics.median(cv_t), "madiff_ms": statistics.median(md_t),
                "ratio_madiff_over_opencv": statistics.median(md_t) / statistics.median(cv_t),
                "madiff_detect_both_ms": statistics.median(md_det),
                "madiff_online_ms": statistics.median(md_online), "samples": len(cv_t),
                "opencv_cpu_ms": statistics.median(cv_cpu), "madiff_cpu_ms": statistics.median(md_cpu),
                "cpu_ratio_madiff_over_opencv": statistics.median(md_cpu) / statistics.median(cv_cpu),
            }
            print(json.dumps({k: speed[k]}), file=sys.stderr)
        report["speed"] = speed

    text = json.dumps(report, indent=1)
    if args.out:
        tmp_out = args.out + ".tmp"
        with open(tmp_out, "w") as f:
            f.write(text)
        os.replace(tmp_out, args.out)
    print(text)


if __name__ == "__main__":
    main()
