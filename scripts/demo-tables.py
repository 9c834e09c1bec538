#!/usr/bin/env python3
"""Writes the README's demo section from the committed demo outputs.

    python3 scripts/demo-tables.py            # rewrite README.md between the demo-table markers
    python3 scripts/demo-tables.py --check    # exit 1 if README.md is not what the files give

Inputs: docs/demo/report.json and docs/demo/timings.json, as `madiff demo --out DIR` writes
them (copy DIR/report.json, DIR/timings.json, DIR/report.md and DIR/error_bars.png into
docs/demo/ to update). Every value is the mean ± sample std over the report's training seeds;
methods are ordered by mean seen ADE, and one whose mean differs from the method ranked above
it by less than the larger std shares its rank (the rule of `madiff report`).
Only the standard library is used.
"""
import json
import pathlib
import sys

ROOT = pathlib.Path(__file__).resolve().parent.parent
BEGIN, END = "<!-- demo-table:begin -->", "<!-- demo-table:end -->"
NAMES = {
    "madiff": "**madiff** (full MDSS)",
    "seq2seq": "seq2seq (GRU encoder-decoder)",
    "v1_no_egomotion": "v1 no egomotion",
    "v2_early_fusion": "v2 egomotion fused early",
    "v3_sum_fusion": "v3 summation instead of concatenation",
    "v4_bidirectional": "v4 bidirectional scan",
    "mlp_denoiser": "MLP denoiser",
    "transformer_denoiser": "Transformer denoiser",
    "trajectory_only": "trajectory only (no visual input)",
    "cvh": "cvh (constant velocity)",
}
# (column title, where, key, lower is better)
COLUMNS = [
    ("ADE", "seen", "ADE", True),
    ("FDE", "seen", "FDE", True),
    ("SIM", "seen", "SIM", False),
    ("AUC-J", "seen", "AUC_J", False),
    ("NSS", "seen", "NSS", False),
    ("unseen ADE", "unseen", "ADE", True),
    ("unseen SIM", "unseen", "SIM", False),
]


def spread(report, name, where, key):
    """(mean, std) of a method's metric over the seeds, or None."""
    s = report["spread"].get(name, {}).get(where, {}).get(key)
    return (s["mean"], s["std"]) if s else None


def ties(a, b):
    """The rule of madiff_eval::Spread::ties_with."""
    d = abs(a[0] - b[0])
    return d < max(a[1], b[1]) or d == 0.0


def ranked(report, where="seen", key="ADE", low=True):
    """[(name, rank)] by mean, best first; ties share the rank of the method above them."""
    names = [n for n in report["spread"] if spread(report, n, where, key)]
    names.sort(key=lambda n: spread(report, n, where, key)[0] * (1 if low else -1))
    out, prev = [], None
    for i, n in enumerate(names):
        s = spread(report, n, where, key)
        rank = prev[1] if prev and ties(s, prev[0]) else i + 1
        prev = (s, rank)
        out.append((n, rank))
    return out


def compare(report, a, b):
    """How method a's seen ADE stands against b's: a phrase with both mean ± std."""
    sa, sb = spread(report, a, "seen", "ADE"), spread(report, b, "seen", "ADE")
    if not (sa and sb):
        return None
    verdict = "a tie within the spread" if ties(sa, sb) else ("ahead" if sa[0] < sb[0] else "behind")
    return f"{NAMES.get(b, b)} {sb[0]:.4f} ± {sb[1]:.4f}: {verdict}"


def section(report, timings):
    order = ranked(report)
    digits = {"NSS": 2, "SIM": 3, "AUC-J": 3, "unseen SIM": 3}
    best = {}
    for title, where, key, low in COLUMNS:
        r = ranked(report, where, key, low)
        best[title] = {n for n, k in r if k == 1}
    lines = [
        "| rank | method | " + " | ".join(c[0] for c in COLUMNS) + " |",
        "|---" * (len(COLUMNS) + 2) + "|",
    ]
    for n, rank in order:
        cells = []
        for title, where, key, _ in COLUMNS:
            v = spread(report, n, where, key)
            if v is None:
                cells.append("–")
                continue
            d = digits.get(title, 4)
            text = f"{v[0]:.{d}f} ± {v[1]:.{d}f}"
            cells.append(f"**{text}**" if n in best[title] else text)
        lines.append(f"| {rank} | {NAMES.get(n, n)} | " + " | ".join(cells) + " |")
    table = "\n".join(lines)

    clips = report["clips"]
    seen, unseen = clips.get("test_seen", 0), clips.get("test_unseen", 0)
    seeds = report["seeds"]
    total_min = timings["seconds"].get("total", 0.0) / 60.0
    visual = (
        "Every method but trajectory-only and CVH sees the backbone map with the goal detector's 5 channels."
        if report.get("goal_detector")
        else "Every method but trajectory-only and CVH sees a CNN map of the last observed frame, trained "
        "with the model (no goal detector here: one frame does not say which look-alike object the hand "
        "will take)."
    )
    cpu = {"avx512": "AVX-512", "avx2": "AVX2 (no AVX-512)"}.get(timings.get("cpu"), timings.get("cpu", "?"))
    out = [
        f"`cargo run -p madiff-cli -- demo`: the {report['world']} world, seeds "
        f"{', '.join(str(s) for s in seeds)}, on a 2-core CPU with {cpu}: {total_min:.1f} min into an "
        f"empty folder ([docs/demo/timings.json](docs/demo/timings.json), every seed's scores in "
        f"[docs/demo/report.json](docs/demo/report.json)).",
        "",
        f"A training world of {clips.get('train', 0) + clips.get('val', 0)} clips and a held-out world of "
        f"another seed: several look-alike candidate objects, the head turning towards the target before "
        f"the hand sets off, glances, walking, hands entering from the border and occluded, two hands, "
        f"varied speeds, pauses and retargeting ([docs/synth.md](docs/synth.md)). Every method trains "
        f"once per seed (initialisation, batches, diffusion noise, sampling) on the same worlds, and is "
        f"scored with the USST/MADiff protocol (per-clip ADE/FDE in normalised [0,1] coordinates, mean "
        f"over 10 samples) and hotspots from the interaction points (32×32 maps): seen scene families "
        f"({seen} clips), then the unseen families ({unseen} clips). Mean ± std over the {len(seeds)} "
        f"seeds; a method whose mean ADE differs from the one above it by less than the larger std "
        f"shares its rank, and the best group of each column is in bold. {visual} "
        f"`--all-methods` adds trajectory-only, the ablations v2-v4 and the MLP and Transformer "
        f"denoisers.",
        "",
        table,
        "",
        "![Mean ± std over the seeds: seen ADE, seen FDE, unseen ADE](docs/demo/error_bars.png)",
        "",
    ]
    if "madiff" in report["spread"]:
        m = spread(report, "madiff", "seen", "ADE")
        rank = dict(order)["madiff"]
        parts = [compare(report, "madiff", b) for b in ["v1_no_egomotion", "seq2seq", "trajectory_only", "cvh"]]
        parts = [p for p in parts if p]
        out.append(
            f"MADiff's seen ADE is {m[0]:.4f} ± {m[1]:.4f}, rank {rank} of {len(order)}; against "
            + "; ".join(parts) + ". Every method over the seeds, and what the world shows: "
            "[docs/train.md](docs/train.md#what-the-egocentric-world-shows)."
        )
        out.append("")
    g = report.get("goal_detector")
    if g:
        out.append(
            f"The goal detector, trained from scratch on the training clips' last observed frames before "
            f"the models (once, with the first seed), locates where the hand ends within "
            f"{g['val_error']:.3f} frame units on the validation clips, against "
            f"{g['val_mean_goal_error']:.3f} for always answering the mean goal."
        )
        out.append("")
    h = report.get("homography", {})
    if h.get("estimated"):
        out.append(
            f"Homographies estimated from the frames for all {h['clips']} clips ({h['pairs']:,} pairs, "
            f"{h['failed_pairs']} failed): median corner error {h['median_corner_error_px']:.2f} px, "
            f"p90 {h['p90_corner_error_px']:.1f} px, against the truth at the last frame."
        )
        out.append("")
    cps = timings.get("train_clips_per_second", {})
    if "madiff" in cps:
        others = ", ".join(f"{n} {cps[n]:.0f}" for n in sorted(cps) if n != "madiff")
        out.append(
            f"Training throughput, clips/s, each run on one core while another trains beside it: "
            f"madiff {cps['madiff']:.0f}; {others}."
        )
        out.append("")
    out.append(
        "On a CPU of another kind (AVX-512 against AVX2) the matrix products sum in another order and "
        "training ends at other weights, like another seed: `cargo test -- --ignored` checks that a "
        "run agrees with this report within twice the spread, method by method (on another kind, "
        "or within 5 % of the mean)."
    )
    out.append("")
    if (ROOT / "docs" / "demo" / "prediction_0.png").exists():
        out.append("![MADiff on a held-out clip: past (red), samples and their mean (white), truth (blue), hotspot](docs/demo/prediction_0.png)")
    return "\n".join(out).rstrip()


def main():
    demo = ROOT / "docs" / "demo"
    report = json.loads((demo / "report.json").read_text())
    timings = json.loads((demo / "timings.json").read_text())
    readme_path = ROOT / "README.md"
    readme = readme_path.read_text()
    if BEGIN not in readme or END not in readme:
        sys.exit(f"{readme_path}: missing the {BEGIN} / {END} markers")
    head, rest = readme.split(BEGIN, 1)
    _, tail = rest.split(END, 1)
    new = f"{head}{BEGIN}\n{section(report, timings)}\n{END}{tail}"
    if "--check" in sys.argv[1:]:
        if new != readme:
            sys.exit("README.md's demo section differs from docs/demo/report.json: run python3 scripts/demo-tables.py")
        print("README demo section matches docs/demo/report.json")
        return
    readme_path.write_text(new)


if __name__ == "__main__":
    main()
