#!/usr/bin/env python3
"""Writes the README's demo section from the committed demo outputs.

    python3 scripts/demo-tables.py            # rewrite README.md between the demo-table markers
    python3 scripts/demo-tables.py --check    # exit 1 if README.md is not what the files give

Inputs: docs/demo/report.json and docs/demo/timings.json, as `madiff demo --out DIR` writes
them on a CPU with AVX-512 (copy DIR/report.json, DIR/timings.json and DIR/report.md into
docs/demo/ to update), and the same three files from a CPU with AVX2 but no AVX-512 in
docs/demo/avx2/.
Reports of other seeds, `docs/demo/seeds/seed-<S>.json` (the report.json of `madiff demo --seed
S`), make docs/demo-seeds.md: every seed's ADE / FDE / unseen ADE side by side, and their mean.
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


def value(m, where, key):
    v = (m if where == "seen" else m.get("unseen", {})).get(key)
    return v if isinstance(v, (int, float)) else None


def by_ade(methods):
    """Method names by seen ADE, best first (methods without one last)."""
    return sorted(methods, key=lambda n: value(methods[n], "seen", "ADE") or float("inf"))


def other_cpu(report, timings):
    """The paragraph on the run of docs/demo/avx2/ (a CPU without AVX-512), or None."""
    m, c = report["methods"].get("madiff"), report["methods"].get("cvh")
    if not (m and c):
        return None
    methods = report["methods"]
    order = by_ade(methods)
    total_min = timings["seconds"].get("total", 0.0) / 60.0
    return (
        f"Without AVX-512 the matrix products run AVX2 kernels that sum in another order, training "
        f"drifts to other weights: the methods that see the backbone map score differently "
        f"(trajectory-only and CVH the same). The same command on "
        f"a 2-core CPU with AVX2 only ({total_min:.1f} min, "
        f"[docs/demo/avx2/report.md](docs/demo/avx2/report.md)): MADiff's ADE "
        f"{value(m, 'seen', 'ADE'):.4f} and FDE {value(m, 'seen', 'FDE'):.4f} on the seen scenes, "
        f"rank {order.index('madiff') + 1} of {len(order)} by ADE, against CVH's "
        f"{value(c, 'seen', 'ADE'):.4f} and {value(c, 'seen', 'FDE'):.4f}; the best, "
        f"{NAMES.get(order[0], order[0])}, {value(methods[order[0]], 'seen', 'ADE'):.4f}. "
        f"`cargo test -- --ignored` compares a demo run with the report of its CPU's kind."
    )


def section(report, timings, avx2=None):
    methods = report["methods"]
    order = by_ade(methods)
    best = {}
    for title, where, key, low in COLUMNS:
        vals = [value(methods[n], where, key) for n in order]
        vals = [v for v in vals if v is not None]
        best[title] = (min if low else max)(vals) if vals else None
    digits = {"NSS": 2, "SIM": 3, "AUC-J": 3, "unseen SIM": 3}
    lines = ["| method | " + " | ".join(c[0] for c in COLUMNS) + " |", "|---" * (len(COLUMNS) + 1) + "|"]
    for n in order:
        cells = []
        for title, where, key, _ in COLUMNS:
            v = value(methods[n], where, key)
            if v is None:
                cells.append("–")
                continue
            text = f"{v:.{digits.get(title, 4)}f}"
            cells.append(f"**{text}**" if v == best[title] else text)
        lines.append(f"| {NAMES.get(n, n)} | " + " | ".join(cells) + " |")
    table = "\n".join(lines)

    clips = report["clips"]
    seen, unseen = clips.get("test_seen", 0), clips.get("test_unseen", 0)
    total_min = timings["seconds"].get("total", 0.0) / 60.0
    out = [
        f"`cargo run -p madiff-cli -- demo`, seed {report['seed']}, on a 2-core CPU with AVX-512: "
        f"{total_min:.1f} min into an empty folder ([docs/demo/timings.json](docs/demo/timings.json)).",
        "",
        f"A training world of {clips.get('train', 0) + clips.get('val', 0)} clips and a held-out world of "
        f"another seed, scored with the USST/MADiff protocol (per-clip ADE/FDE in normalised [0,1] "
        f"coordinates, mean over 10 samples) and hotspots from the interaction points (32×32 maps). "
        f"Seen scene families ({seen} clips) first, then the unseen families ({unseen} clips). "
        f"Every method but trajectory-only and CVH sees the backbone map with the goal detector's "
        f"5 channels. Best value of each column in bold.",
        "",
        table,
        "",
    ]
    m, c = methods.get("madiff"), methods.get("cvh")
    if m and c:
        def below(key):
            a, b = value(m, "seen", key), value(c, "seen", key)
            return 100.0 * (1.0 - a / b) if a is not None and b else float("nan")
        rank = order.index("madiff") + 1
        out.append(
            f"MADiff is {below('ADE'):.0f} % below CVH in ADE and {below('FDE'):.0f} % in FDE on the seen "
            f"scenes, and ranks {rank} of {len(order)} by ADE there; on the unseen families its ADE is "
            f"{value(m, 'unseen', 'ADE'):.4f} against CVH's {value(c, 'unseen', 'ADE'):.4f}."
        )
        out.append("")
    g = report.get("goal_detector")
    if g:
        out.append(
            f"The goal detector, trained from scratch on the training clips' last observed frames before "
            f"the models, locates where the hand ends within {g['val_error']:.3f} frame units on the "
            f"validation clips, against {g['val_mean_goal_error']:.3f} for always answering the mean goal."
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
            f"Training throughput, clips/s, each method on one core while another trains beside it: "
            f"madiff {cps['madiff']:.0f}; {others}."
        )
        out.append("")
    para = other_cpu(*avx2) if avx2 is not None else None
    if para:
        out.append(para)
        out.append("")
    if (ROOT / "docs" / "demo" / "prediction_0.png").exists():
        out.append("![MADiff on a held-out clip: past (red), samples and their mean (white), truth (blue), hotspot](docs/demo/prediction_0.png)")
        out.append("")
    if (ROOT / "docs" / "demo-seeds.md").exists():
        out.append("Other seeds: [docs/demo-seeds.md](docs/demo-seeds.md).")
    return "\n".join(out).rstrip()


def seeds_page(first):
    """docs/demo-seeds.md from seed 1's report and docs/demo/seeds/seed-*.json (None if none)."""
    files = sorted((ROOT / "docs" / "demo" / "seeds").glob("seed-*.json"), key=lambda p: int(p.stem.split("-")[1]))
    if not files:
        return None
    reports = [first] + [json.loads(f.read_text()) for f in files]
    seeds = [r["seed"] for r in reports]
    methods = by_ade(first["methods"])
    out = [
        "# The demo over seeds",
        "",
        "`madiff demo --seed S` for each seed (a training world, a held-out world and every initialisation",
        "follow the seed); seed 1 is the README's. ADE on the seen scene families, FDE, and ADE on the",
        "unseen families, per seed, then the mean over the seeds. Generated by `python3 scripts/demo-tables.py`",
        "from `docs/demo/report.json` and `docs/demo/seeds/seed-<S>.json`.",
        "",
        "| method | " + " | ".join(f"seed {s}" for s in seeds) + " | mean |",
        "|---" * (len(seeds) + 2) + "|",
    ]
    for n in methods:
        cells, sums = [], [0.0, 0.0, 0.0]
        for r in reports:
            m = r["methods"].get(n, {})
            v = [value(m, "seen", "ADE"), value(m, "seen", "FDE"), value(m, "unseen", "ADE")]
            cells.append(" / ".join("–" if x is None else f"{x:.4f}" for x in v))
            sums = [a + (b or 0.0) for a, b in zip(sums, v)]
        mean = " / ".join(f"{x / len(reports):.4f}" for x in sums)
        out.append(f"| {NAMES.get(n, n)} | " + " | ".join(cells) + f" | {mean} |")
    out += ["", "Each cell: seen ADE / seen FDE / unseen ADE."]
    return "\n".join(out) + "\n"


def main():
    demo = ROOT / "docs" / "demo"
    report = json.loads((demo / "report.json").read_text())
    timings = json.loads((demo / "timings.json").read_text())
    avx2_dir = demo / "avx2"
    avx2 = None
    if (avx2_dir / "report.json").exists():
        avx2 = (json.loads((avx2_dir / "report.json").read_text()), json.loads((avx2_dir / "timings.json").read_text()))
    seeds = seeds_page(report)
    seeds_path = ROOT / "docs" / "demo-seeds.md"
    if seeds is not None and "--check" not in sys.argv[1:]:
        seeds_path.write_text(seeds)
    readme_path = ROOT / "README.md"
    readme = readme_path.read_text()
    if BEGIN not in readme or END not in readme:
        sys.exit(f"{readme_path}: missing the {BEGIN} / {END} markers")
    head, rest = readme.split(BEGIN, 1)
    _, tail = rest.split(END, 1)
    new = f"{head}{BEGIN}\n{section(report, timings, avx2)}\n{END}{tail}"
    if "--check" in sys.argv[1:]:
        if new != readme:
            sys.exit("README.md's demo section differs from docs/demo/report.json: run python3 scripts/demo-tables.py")
        if seeds is not None and (not seeds_path.exists() or seeds_path.read_text() != seeds):
            sys.exit("docs/demo-seeds.md differs from docs/demo/seeds/: run python3 scripts/demo-tables.py")
        print("README demo section matches docs/demo/report.json")
        return
    readme_path.write_text(new)


if __name__ == "__main__":
    main()
