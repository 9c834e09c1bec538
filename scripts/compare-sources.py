#!/usr/bin/env python3
"""Feature sources side by side on the demo's worlds and budget: each source trains MADiff and
Seq2Seq with the demo's configuration (configs/demo/base.toml) on the demo's training world and
is scored on its seen (test) and unseen (test_unseen) scenes with `madiff eval`.

Usage (after `cargo build -p madiff-cli`, or with MADIFF_BIN naming a madiff binary): python3 scripts/compare-sources.py DEMO_OUT [OUT_DIR] [--seeds=1,2,3] [--sources=a,b]
       python3 scripts/compare-sources.py --table OUT_DIR/compare.json
DEMO_OUT is a `madiff demo --out` folder (its data-train/, data-test/ and goal/goal.safetensors,
the goal detector the demo trained, reused by the "+ goal" rows). Prints a markdown table and
writes OUT_DIR/compare.json (keeping the results of earlier invocations); runs already in OUT_DIR
with both evaluations are reused, interrupted ones start again.
"""

import json
import os
import shutil
import subprocess
import sys
import tomllib

REPO = os.path.dirname(os.path.dirname(os.path.abspath(__file__)))
# The madiff binary: MADIFF_BIN, else the debug build.
BIN = os.environ.get("MADIFF_BIN") or os.path.join(REPO, "target", "debug", "madiff")

# name → overlay on the demo's base configuration (goal detector off unless "+ goal").
SOURCES = {
    "trajectory only": {"model": {"use_visual": False}, "features": {"source": "none"}},
    "backbone": {"features": {"source": "backbone"}},
    "backbone + goal": {"features": {"source": "backbone", "goal": {"enabled": True}}},
    "mobilenet_v2": {"features": {"source": "mobilenet_v2", "input_size": [384, 224]}},
    # The demo's detector sees its own 192×112 frame: mobilenet_v2's 384×224 averaged 2×2.
    "mobilenet_v2 + goal": {"features": {"source": "mobilenet_v2", "input_size": [384, 224],
                                         "goal": {"enabled": True, "input_size": [192, 112]}}},
    "mobilenet_v2 fine-tuned": {"features": {"source": "mobilenet_v2", "input_size": [384, 224],
                                             "finetune_stages": 1}},
    "handfeat": {"features": {"source": "handfeat", "input_size": [384, 224]}},
}
METHODS = {"MADiff": {}, "Seq2Seq": {"method": "seq2seq"}}


def merge(a, b):
    out = dict(a)
    for k, v in b.items():
        out[k] = merge(out[k], v) if isinstance(v, dict) and isinstance(out.get(k), dict) else v
    return out


def value(v):
    if isinstance(v, bool):
        return "true" if v else "false"
    if isinstance(v, str):
        return json.dumps(v)
    if isinstance(v, list):
        return "[" + ", ".join(value(x) for x in v) + "]"
    return repr(v)


def dump(d, prefix=""):
    lines, tables = [], []
    for k, v in d.items():
        if isinstance(v, dict):
            tables.append((k, v))
        else:
            lines.append(f"{k} = {value(v)}")
    out = "\n".join(lines) + ("\n" if lines else "")
    for k, v in tables:
        name = f"{prefix}.{k}" if prefix else k
        out += f"\n[{name}]\n" + dump(v, name)
    return out


def run(cmd):
    r = subprocess.run(cmd, capture_output=True, text=True)
    if r.returncode != 0:
        raise RuntimeError(f"{' '.join(cmd)}: {r.stderr[-2000:]}")
    return r.stdout


def main():
    if "--table" in sys.argv:
        with open(sys.argv[sys.argv.index("--table") + 1]) as f:
            print(table(json.load(f)))
        return
    args = [a for a in sys.argv[1:] if not a.startswith("--")]
    opts = dict(a[2:].split("=", 1) for a in sys.argv[1:] if a.startswith("--") and "=" in a)
    demo = args[0]
    out = args[1] if len(args) > 1 else os.path.join(REPO, "target", "compare-sources")
    seeds = [int(s) for s in opts.get("seeds", "1").split(",")]
    sources = opts["sources"].split(",") if "sources" in opts else list(SOURCES)
    with open(os.path.join(REPO, "configs", "demo", "base.toml"), "rb") as f:
        base = tomllib.load(f)
    base = merge(base, {"features": {"goal": {"enabled": False}}})
    goal = os.path.join(demo, "goal", "goal.safetensors")
    os.makedirs(out, exist_ok=True)
    # Results of earlier invocations stay in compare.json beside this one's.
    saved = os.path.join(out, "compare.json")
    results = json.load(open(saved)) if os.path.exists(saved) else {}
    for seed in seeds:
        for source in sources:
            for method, m_over in METHODS.items():
                cfg = merge(merge(base, SOURCES[source]), m_over)
                cfg["seed"] = seed
                if cfg["features"].get("goal", {}).get("enabled"):
                    cfg["features"]["goal"]["weights"] = goal
                tag = f"{method}-{source}-{seed}".replace(" ", "_").replace("+", "plus")
                run_dir = os.path.join(out, tag)
                path = os.path.join(out, tag + ".toml")
                with open(path, "w") as f:
                    f.write(dump(cfg))
                # A run is done once both evaluations are written (`madiff eval` writes
                # eval-<split>.json into the run folder); a folder without them is an interrupted
                # run and starts again.
                evals = {split: os.path.join(run_dir, f"eval-{split}.json") for split in ["test", "test_unseen"]}
                done = all(os.path.exists(e) for e in evals.values())
                if not done:
                    if os.path.exists(run_dir):
                        shutil.rmtree(run_dir)
                    print(f"training {tag}", file=sys.stderr, flush=True)
                    run([BIN, "train", "--config", path, "--data", os.path.join(demo, "data-train"), "--out", run_dir])
                scores = {}
                for split in ["test", "test_unseen"]:
                    if done:
                        scores[split] = json.load(open(evals[split]))
                        continue
                    ev = json.loads(run([BIN, "eval", "--checkpoint", run_dir, "--data", os.path.join(demo, "data-test"),
                                         "--split", split, "--samples", "10", "--json"]))
                    scores[split] = ev
                results[tag] = {"method": method, "source": source, "seed": seed, "eval": scores}
                with open(os.path.join(out, "compare.json"), "w") as f:
                    json.dump(results, f, indent=1)
    print(table(results))


def overall(ev, method):
    """ADE and FDE of the run's model (not CVH) in an eval report."""
    key = next(k for k in ev["methods"] if k != "cvh")
    o = ev["methods"][key]["overall"]
    return o["ADE"], o["FDE"]


def table(results):
    """Markdown: one row per source, ADE / FDE of both methods on seen and unseen scenes (means
    over the seeds run)."""
    rows = {}
    for r in results.values():
        rows.setdefault(r["source"], {}).setdefault(r["method"], []).append(r)
    seeds = sorted({r["seed"] for r in results.values()})
    out = [f"Seeds {', '.join(map(str, seeds))}; ADE / FDE, mean over 10 samples (lower is better).", "",
           "| Source | MADiff seen | MADiff unseen | Seq2Seq seen | Seq2Seq unseen |", "|---|---|---|---|---|"]
    for source, by_method in rows.items():
        cells = []
        for method in METHODS:
            for split in ["test", "test_unseen"]:
                runs = by_method.get(method, [])
                if not runs:
                    cells.append("–")
                    continue
                a = sum(overall(r["eval"][split], method)[0] for r in runs) / len(runs)
                f = sum(overall(r["eval"][split], method)[1] for r in runs) / len(runs)
                cells.append(f"{a:.4f} / {f:.4f}")
        out.append(f"| {source} | " + " | ".join(cells) + " |")
    return "\n".join(out)


if __name__ == "__main__":
    main()
