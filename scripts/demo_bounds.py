#!/usr/bin/env python3
"""Reference predictors on a synthetic world's manifest: how much of the future is predictable.

Usage: python3 scripts/demo_bounds.py DIR/data-test/synth_manifest.json [--split test_seen]

Scores, per clip in the split, ADE/FDE in normalised canvas coordinates (the USST/MADiff
protocol: n_obs = floor(0.6 n), mean over future frames, then over clips) of
  cvh      constant velocity from the last two observed points (madiff's CVH),
  damped   velocity decayed by a per frame (the hand slows down toward contact),
  goal-mj  a minimum-jerk move from the last observed point to the true grasp point
           (the manifest's first affordance point) over T frames: an oracle that knows
           where the target is, i.e. what a perfect visual grounding could bring.
It uses the synthesiser's true canvas coordinates, so cvh differs slightly from the
demo's report (which chains estimated homographies). Needs numpy.
"""
import argparse
import json

import numpy as np


def main():
    ap = argparse.ArgumentParser()
    ap.add_argument("manifest")
    ap.add_argument("--split", default=None, help="only clips of this split (default: all)")
    a = ap.parse_args()
    m = json.load(open(a.manifest))
    size = np.array(m["frame_size"], dtype=float)
    scores = {}

    def add(name, pred, fut):
        d = np.linalg.norm(pred - fut, axis=1)
        scores.setdefault(name, []).append((d.mean(), d[-1]))

    for c in m["clips"]:
        if a.split and c["split"] != a.split:
            continue
        p = np.array(c["hands_canvas"]) / size
        n = len(p)
        no = int(np.floor(0.6 * n))
        fut, last, v = p[no:], p[no - 1], p[no - 1] - p[no - 2]
        k = np.arange(1, n - no + 1)[:, None]
        add("cvh", last + v * k, fut)
        for r in (0.7, 0.8, 0.9):
            add(f"damped a={r}", last + v * np.cumsum(r ** k[:, 0])[:, None], fut)
        goal = np.array(c["affordance"][0])
        for t in (3, 4, 5):
            s = np.clip(k / t, 0, 1)
            add(f"goal-mj T={t}", last + (goal - last) * s**3 * (10 - 15 * s + 6 * s * s), fut)
    base = np.mean([x[0] for x in scores["cvh"]])
    print(f"{'predictor':<14} {'ADE':>7} {'FDE':>7} {'ADE/cvh':>8}   ({len(scores['cvh'])} clips)")
    for name, v in scores.items():
        ade, fde = np.mean([x[0] for x in v]), np.mean([x[1] for x in v])
        print(f"{name:<14} {ade:7.4f} {fde:7.4f} {ade / base:8.3f}")


if __name__ == "__main__":
    main()
