#!/usr/bin/env python3
"""madiff against the official MADiff code on the same prepared data: one command from the two
synthetic worlds to the table and the figure of docs/official-parity.md.

    .yardstick/venv/bin/python scripts/official_yardstick/parity.py all \\
        --official .yardstick/MADiff --madiff target/debug/madiff --work .yardstick/parity

Stages (each also a subcommand; `all` runs them in order and skips what is already done):

* ``data``: the demo's two worlds with ``madiff synth`` (training world: seed S, 400 clips,
  85 % train / 15 % val; held-out world: seed S + 1, 320 clips, 70 % seen / 30 % unseen
  families; 320x180, 24 frames), then ``madiff prepare --homographies`` (SIFT + RANSAC
  egomotion into motion_feats/) and ``madiff prepare --features handfeat`` (256x7x12 maps into
  glip_feats/) on every split.
* ``train``: the official TrainLoop (official_side.py) and ``madiff train`` with the same
  recipe and sizes (configs/official.toml, or configs/official-h64.toml at --width 64), side by
  side, one thread each.
* ``eval``: each side's own test loop on the held-out world's seen and unseen splits, one
  sample per clip, repeated over --eval-seeds sampling seeds; then the cross-evaluation: the
  official checkpoint scored by ``madiff eval`` and madiff's checkpoint by the official test
  loop.
* ``baseline``: madiff's Seq2Seq on the same world, features and run settings, trained under
  the official recipe of the runs (the same epochs) and under the demo's Seq2Seq recipe, scored
  by ``madiff eval`` on both test splits beside constant velocity.
* ``pool`` (not part of ``all``): the reports of --seeds pooled into one mean ± std table.
* ``report``: docs/official-parity/<tag>.json (every number), docs/official-parity/<tag>.png
  (per-epoch loss terms and validation ADE, both sides) and the table between the markers of
  docs/official-parity.md.
"""

import argparse
import json
import os
import shutil
import subprocess
import sys
import time

HERE = os.path.dirname(os.path.abspath(__file__))
REPO = os.path.dirname(os.path.dirname(HERE))
SPLITS_TRAIN = ["train", "val"]
SPLITS_TEST = ["test", "test_unseen"]
# The sizes of configs/official-h64.toml (and of the official code at the official width).
WIDTHS = {
    512: dict(hidden=512, layers=6, loc_mid=256, post_h1=256, post_h2=64, config="configs/official.toml"),
    64: dict(hidden=64, layers=2, loc_mid=32, post_h1=64, post_h2=32, config="configs/official-h64.toml"),
}
TERMS = ["latent", "prior", "decoded", "reg", "angle"]
WEIGHTS = {"latent": 1.0, "prior": 1.0, "decoded": 1.0, "reg": 0.2, "angle": 0.01}


def log(msg):
    sys.stderr.write(f"parity: {msg}\n")
    sys.stderr.flush()


def run(cmd, env=None, quiet_to=None):
    log("$ " + " ".join(cmd))
    e = dict(os.environ, **(env or {}))
    if quiet_to:
        with open(quiet_to, "a") as f:
            r = subprocess.run(cmd, env=e, stdout=f, stderr=subprocess.STDOUT)
    else:
        r = subprocess.run(cmd, env=e)
    if r.returncode != 0:
        sys.exit(f"parity: {cmd[0]} failed with status {r.returncode}" + (f" (log: {quiet_to})" if quiet_to else ""))


def nice(cmd):
    return ["nice", "-n", "10"] + cmd


ONE_THREAD = {"RAYON_NUM_THREADS": "1", "OMP_NUM_THREADS": "1", "MKL_NUM_THREADS": "1"}


def worlds(a):
    return os.path.join(a.work, "data-train"), os.path.join(a.work, "data-test")


def cmd_data(a):
    train_root, test_root = worlds(a)
    for root, clips, seed, mix, splits in [
        (train_root, 400, a.seed, "0.85,0.15,0,0", SPLITS_TRAIN),
        (test_root, 320, a.seed + 1, "0,0,0.7,0.3", SPLITS_TEST),
    ]:
        if not os.path.isfile(os.path.join(root, "synth_manifest.json")):
            run(nice([a.madiff, "synth", "--out", root, "--clips", str(clips), "--seed", str(seed),
                      "--size", "320x180", "--frames", "24", "--split-mix", mix]))
        # `madiff synth` writes the true homographies where `prepare --homographies` writes its
        # estimates, and prepare keeps files that exist: the true ones go first.
        # (With --true-homographies the synthesiser's true ones stay, as `madiff demo
        # --true-homographies` keeps them.)
        estimated = os.path.join(root, ".homographies-estimated")
        if not a.true_homographies and not os.path.isfile(estimated):
            shutil.rmtree(os.path.join(root, "motion_feats"), ignore_errors=True)
        for split in splits:
            base = [a.madiff, "prepare", "--format", "synth", "--root", root, "--split", split, "--quiet",
                    "--jobs", str(a.jobs)]
            if not a.true_homographies:
                run(nice(base + ["--homographies"]))
            run(nice(base + ["--features", "handfeat"]))
        if not a.true_homographies:
            open(estimated, "w").close()


def sizes(a):
    return WIDTHS[a.width]


def side_args(a):
    s = sizes(a)
    return ["--hidden", str(s["hidden"]), "--layers", str(s["layers"]), "--loc-mid", str(s["loc_mid"]),
            "--post-h1", str(s["post_h1"]), "--post-h2", str(s["post_h2"]), "--threads", "1"]


def run_tag(a, with_seed=True):
    """The runs' name: width, epochs, seed (left out for a pool of seeds) and options."""
    return (f"h{a.width}-e{a.epochs}" + (f"-s{a.seed}" if with_seed else "")
            + ("-true-homographies" if a.true_homographies else "") + ("-same-init" if a.same_init else ""))


def dirs(a):
    tag = run_tag(a)
    return tag, os.path.join(a.work, f"official-{tag}"), os.path.join(a.work, f"madiff-{tag}")


def madiff_config(a, run_dir, method="madiff", optim=None):
    """The experiment file of this width with the run's epochs, seed and checkpoint cadence.

    `method` replaces the file's method (the Seq2Seq baseline reads the same features and run
    settings); `optim` replaces keys of its [optim] section."""
    src = os.path.join(REPO, sizes(a)["config"])
    text = open(src).read()
    optim = dict(optim or {})
    epochs = optim.get("epochs", a.epochs)
    out = []
    section = ""
    for line in text.splitlines():
        s = line.strip()
        if s.startswith("["):
            section = s
        key = s.split("=", 1)[0].strip() if "=" in s and not s.startswith("#") else None
        if section == "" and key == "method":
            line = f'method = "{method}"'
        if section == "" and key == "seed":
            line = f"seed = {a.seed}"
        if section == "[optim]" and key == "epochs":
            line = f"epochs = {epochs}"
        elif section == "[optim]" and key in optim:
            v = optim[key]
            line = f"{key} = " + (f'"{v}"' if isinstance(v, str) else repr(v))
        if section == "[run]" and key == "checkpoint_every":
            line = f"checkpoint_every = {epochs}"
        if section == "[run]" and key == "validate_every":
            line = f"validate_every = {min(a.validate_every, epochs)}"
        out.append(line)
    path = os.path.join(run_dir, "experiment.toml")
    os.makedirs(run_dir, exist_ok=True)
    with open(path, "w") as f:
        f.write("\n".join(out) + "\n")
    return path


def init_checkpoint(off_dir):
    """With --same-init: where the official side saves the weights its first step starts from."""
    return os.path.join(off_dir, "init", "checkpoint_0.pth.tar")


def cmd_train(a):
    train_root, _ = worlds(a)
    tag, off_dir, mad_dir = dirs(a)
    procs = []
    init = init_checkpoint(off_dir) if a.same_init else None
    if not os.path.isfile(os.path.join(off_dir, "done")):
        cmd = nice([sys.executable, os.path.join(HERE, "official_side.py"), "train", "--official", a.official,
                    "--work", off_dir, "--train-root", train_root, "--epochs", str(a.epochs), "--seed", str(a.seed),
                    "--validate-every", str(a.validate_every), "--checkpoint-every", str(a.epochs)] + side_args(a)
                   + (["--save-init", init] if init else []))
        os.makedirs(off_dir, exist_ok=True)
        procs.append(("official", off_dir, cmd))
    if not os.path.isfile(os.path.join(mad_dir, "done")):
        cfg = madiff_config(a, mad_dir + "-config")
        if os.path.isdir(mad_dir):
            shutil.rmtree(mad_dir)
        cmd = nice([a.madiff, "train", "--config", cfg, "--data", train_root, "--out", mad_dir]
                   + (["--init", init] if init else []))
        procs.append(("madiff", mad_dir, cmd))
    running = []
    for name, d, cmd in procs:
        if name == "madiff" and init:
            # madiff starts from the official side's initial weights: wait until they are written.
            wait_for(init, running)
        log("$ " + " ".join(cmd))
        logf = open(d.rstrip("/") + ".log", "w")
        running.append((name, d, subprocess.Popen(cmd, env=dict(os.environ, **ONE_THREAD), stdout=logf, stderr=subprocess.STDOUT)))
    t0 = time.time()
    for name, d, p in running:
        rc = p.wait()
        if rc != 0:
            sys.exit(f"parity: the {name} side failed with status {rc} (log: {d}.log)")
        open(os.path.join(d, "done"), "w").close()
        log(f"{name} side trained ({time.time() - t0:.0f} s since start)")


def wait_for(path, running):
    """Waits until `path` exists; fails if every process in `running` has ended without it."""
    while not os.path.isfile(path):
        if running and all(p.poll() is not None for _, _, p in running):
            sys.exit(f"parity: {path} was not written (logs: " + ", ".join(d + ".log" for _, d, _ in running) + ")")
        if not running:
            sys.exit(f"parity: {path} is missing: rerun the official side (remove its done file)")
        time.sleep(1)


def madiff_eval_methods(a, checkpoint, root, split, seed, methods):
    """`madiff eval --samples 1` of one split: ADE, FDE and clip count of each named method of
    its report (the checkpoint's method, and the baselines it scores beside it)."""
    cmd = nice([a.madiff, "eval", "--checkpoint", checkpoint, "--data", root, "--split", split,
                "--samples", "1", "--seed", str(seed), "--json"])
    log("$ " + " ".join(cmd))
    r = subprocess.run(cmd, env=dict(os.environ, **ONE_THREAD), capture_output=True, text=True)
    if r.returncode != 0:
        sys.exit(f"parity: madiff eval failed: {r.stderr[-2000:]}")
    rep = json.loads(r.stdout)["methods"]
    return {m: {"ade": rep[m]["overall"]["ADE"], "fde": rep[m]["overall"]["FDE"], "clips": rep[m]["n_clips"]}
            for m in methods}


def madiff_eval(a, checkpoint, root, split, seed, out):
    if os.path.isfile(out):
        return json.load(open(out))
    row = madiff_eval_methods(a, checkpoint, root, split, seed, ["madiff"])["madiff"]
    json.dump(row, open(out, "w"))
    return row


def summarise(runs):
    import statistics as st

    ades, fdes = [r["ade"] for r in runs], [r["fde"] for r in runs]
    sd = lambda v: st.stdev(v) if len(v) > 1 else 0.0
    return {"clips": runs[0]["clips"], "seeds": len(runs), "ade_mean": st.mean(ades), "ade_std": sd(ades),
            "fde_mean": st.mean(fdes), "fde_std": sd(fdes), "runs": runs}


def madiff_evals(a, checkpoint, out_dir):
    _, test_root = worlds(a)
    os.makedirs(out_dir, exist_ok=True)
    res = {}
    for split in SPLITS_TEST:
        runs = [madiff_eval(a, checkpoint, test_root, split, s, os.path.join(out_dir, f"{split}-seed{s}.json"))
                for s in range(a.eval_seeds)]
        res[split] = summarise(runs)
    return res


def official_eval(a, checkpoint, work, out):
    if not os.path.isfile(out):
        _, test_root = worlds(a)
        run(nice([sys.executable, os.path.join(HERE, "official_side.py"), "eval", "--official", a.official,
                  "--work", work, "--test-root", test_root, "--checkpoint", checkpoint,
                  "--eval-seeds", str(a.eval_seeds), "--out", out] + side_args(a)),
            env=ONE_THREAD, quiet_to=out + ".log")
    return json.load(open(out))["splits"]


def cmd_eval(a):
    sys.path.insert(0, HERE)
    import checkpoints

    tag, off_dir, mad_dir = dirs(a)
    off_ck = os.path.join(off_dir, "diffip_weights", f"checkpoint_{a.epochs}.pth.tar")
    mad_ck = os.path.join(mad_dir, "last.safetensors")
    ev = os.path.join(a.work, f"eval-{tag}")
    os.makedirs(ev, exist_ok=True)
    # The official checkpoint in madiff's format (the madiff run's experiment as the template),
    # and madiff's in the official one.
    off_as_madiff = os.path.join(ev, "official-checkpoint.safetensors")
    if not os.path.isfile(off_as_madiff):
        checkpoints.official_to_madiff(off_ck, mad_ck, off_as_madiff)
    mad_as_official = os.path.join(ev, "madiff-checkpoint.pth.tar")
    if not os.path.isfile(mad_as_official):
        checkpoints.madiff_to_official(mad_ck, mad_as_official)
    out = {
        "official_by_official": official_eval(a, off_ck, os.path.join(ev, "official-work"), os.path.join(ev, "official_by_official.json")),
        "madiff_by_madiff": madiff_evals(a, mad_ck, os.path.join(ev, "madiff_by_madiff")),
        "official_by_madiff": madiff_evals(a, off_as_madiff, os.path.join(ev, "official_by_madiff")),
        "madiff_by_official": official_eval(a, mad_as_official, os.path.join(ev, "official-work"), os.path.join(ev, "madiff_by_official.json")),
    }
    json.dump(out, open(os.path.join(ev, "eval.json"), "w"), indent=1)


# madiff's GRU Seq2Seq on the same world, features and run settings, under two readings of "its
# recipe": the official MADiff recipe of the runs beside it (AdamW 1e-4 constant, batch 64, the
# same epochs), and the demo's Seq2Seq recipe (configs/demo/base.toml's [optim] with the demo's
# 30 Seq2Seq epochs).
BASELINE_RECIPES = {
    "official-recipe": {},
    "demo-recipe": {"lr": 4e-3, "schedule": "cosine", "warmup_steps": 30, "batch_size": 32, "epochs": 30},
}
BASELINE_NAMES = {"official-recipe": "the official recipe", "demo-recipe": "the demo's recipe"}


def baseline_label(b):
    """A table row's name for one `baseline.json`."""
    return f"madiff Seq2Seq, {BASELINE_NAMES[b['recipe']]} ({b['epochs']} epochs)"


def baseline_dir(a, recipe):
    epochs = BASELINE_RECIPES[recipe].get("epochs", a.epochs)
    tag = f"seq2seq-{recipe}-e{epochs}-s{a.seed}" + ("-true-homographies" if a.true_homographies else "")
    return tag, os.path.join(a.work, tag)


def cmd_baseline(a):
    """Trains madiff's Seq2Seq under each recipe and scores it on both test splits (it is
    deterministic: one evaluation per split)."""
    train_root, test_root = worlds(a)
    for recipe, optim in BASELINE_RECIPES.items():
        tag, d = baseline_dir(a, recipe)
        if not os.path.isfile(os.path.join(d, "done")):
            cfg = madiff_config(a, d + "-config", method="seq2seq", optim=optim)
            if os.path.isdir(d):
                shutil.rmtree(d)
            run(nice([a.madiff, "train", "--config", cfg, "--data", train_root, "--out", d]), env=ONE_THREAD,
                quiet_to=d + ".log")
            open(os.path.join(d, "done"), "w").close()
        res = {}
        for split in SPLITS_TEST:
            out = os.path.join(d, f"eval-{split}.json")
            if not os.path.isfile(out):
                row = madiff_eval_methods(a, os.path.join(d, "last.safetensors"), test_root, split, 0, ["seq2seq", "cvh"])
                json.dump(row, open(out, "w"))
            res[split] = json.load(open(out))
        json.dump({"recipe": recipe, "optim": optim, "epochs": optim.get("epochs", a.epochs), "seed": a.seed,
                   "splits": res}, open(os.path.join(d, "baseline.json"), "w"), indent=1)
        log(f"{tag}: seen ADE {res['test']['seq2seq']['ade']:.4f}, unseen {res['test_unseen']['seq2seq']['ade']:.4f}")


def baselines(a):
    """The Seq2Seq results of this seed that `baseline` wrote, by recipe."""
    out = {}
    for recipe in BASELINE_RECIPES:
        path = os.path.join(baseline_dir(a, recipe)[1], "baseline.json")
        if os.path.isfile(path):
            out[recipe] = json.load(open(path))
    return out


def madiff_rows(mad_dir):
    rows = []
    for line in open(os.path.join(mad_dir, "metrics.jsonl")):
        if line.strip():
            m = json.loads(line)
            rows.append({"epoch": m["epoch"], "loss": m["loss"], "val_ade": m.get("val_ade"), "val_fde": m.get("val_fde"),
                         "clips_per_second": m["clips_per_second"], **m.get("terms", {})})
    return rows


def cmd_report(a):
    tag, off_dir, mad_dir = dirs(a)
    official = json.load(open(os.path.join(off_dir, "official.json")))
    mad = madiff_rows(mad_dir)
    for r in mad:
        r["seconds"] = official["train_clips"] / r["clips_per_second"] if r["clips_per_second"] else None
    ev_path = os.path.join(a.work, f"eval-{tag}", "eval.json")
    ev = json.load(open(ev_path)) if os.path.isfile(ev_path) else None
    summary = {"tag": tag, "width": sizes(a), "epochs": a.epochs, "seed": a.seed,
               "official": official, "madiff": {"rows": mad}, "eval": ev, "baselines": baselines(a)}
    out_dir = os.path.join(REPO, "docs", "official-parity")
    os.makedirs(out_dir, exist_ok=True)
    with open(os.path.join(out_dir, f"{tag}.json"), "w") as f:
        # Paths relative to the repository.
        f.write(json.dumps(summary, indent=1).replace(REPO + "/", ""))
    png = os.path.join(out_dir, f"{tag}.png")
    plot(official["rows"], mad, png, tag)
    table = markdown(summary)
    if not replace_marked(tag, table):
        with open(os.path.join(out_dir, f"{tag}.md"), "w") as f:
            f.write(table)
        log(f"docs/official-parity.md has no markers for {tag}; table written to docs/official-parity/{tag}.md")
    log(f"wrote docs/official-parity/{tag}.json and .png")


def cmd_pool(a):
    """Pools the reports of several seeds (--seeds) at one width and length: the last epoch's
    training loss and validation ADE / FDE, and each side's test scores under its own test loop,
    as mean ± sample std over the seeds; the table goes between the markers
    `parity:pool-<tag>` of docs/official-parity.md."""
    import statistics as st

    seeds = [int(x) for x in a.seeds.split(",")]
    reports = []
    for seed in seeds:
        b = argparse.Namespace(**{**vars(a), "seed": seed})
        tag, _, _ = dirs(b)
        path = os.path.join(REPO, "docs", "official-parity", f"{tag}.json")
        if not os.path.isfile(path):
            sys.exit(f"parity: {path} is missing: run the report stage for seed {seed} first")
        reports.append((seed, json.load(open(path)), baselines(b)))
    ms = lambda v: f"{st.mean(v):.4f} ± {(st.stdev(v) if len(v) > 1 else 0.0):.4f}"
    lines = [f"Mean ± sample std over seeds {', '.join(map(str, seeds))} (one run per seed and side), epoch "
             f"{a.epochs}. Validation: 60 clips, one sample per clip. Test: each side's checkpoint under its "
             "own test loop, each run's value the mean over its sampling seeds.", "",
             "| side | training loss | val ADE | val FDE | seen ADE | seen FDE | unseen ADE | unseen FDE |",
             "|---|---|---|---|---|---|---|---|"]
    for side, key in [("official", "official_by_official"), ("madiff", "madiff_by_madiff")]:
        last = [r[side]["rows"][-1] for _, r, _ in reports]
        if any(l["epoch"] != a.epochs for l in last):
            sys.exit(f"parity: a {side} run did not reach epoch {a.epochs}")
        cells = [ms([l["loss"] for l in last]), ms([l["val_ade"] for l in last]), ms([l["val_fde"] for l in last])]
        if all(r.get("eval") for _, r, _ in reports):
            for sp in SPLITS_TEST:
                for m in ("ade", "fde"):
                    cells.append(ms([r["eval"][key][sp][m + "_mean"] for _, r, _ in reports]))
        else:
            cells += ["–"] * 4
        lines.append(f"| {side} | " + " | ".join(cells) + " |")
    for recipe in BASELINE_RECIPES:
        runs = [b[recipe] for _, _, b in reports if recipe in b]
        if len(runs) == len(reports):
            cells = ["–"] * 3 + [ms([b["splits"][sp]["seq2seq"][m] for b in runs]) for sp in SPLITS_TEST for m in ("ade", "fde")]
            lines.append(f"| {baseline_label(runs[0])} | " + " | ".join(cells) + " |")
    table = "\n".join(lines) + "\n"
    tag = "pool-" + run_tag(a, with_seed=False)
    if not replace_marked(tag, table):
        sys.stdout.write(table)
        log(f"docs/official-parity.md has no markers for {tag}; the table is printed")


def replace_marked(tag, table):
    """Writes `table` between the markers of `tag` in docs/official-parity.md; False when the
    page has no such markers."""
    doc = os.path.join(REPO, "docs", "official-parity.md")
    begin, end = f"<!-- parity:{tag}:begin -->", f"<!-- parity:{tag}:end -->"
    text = open(doc).read() if os.path.isfile(doc) else ""
    if begin not in text or end not in text:
        return False
    pre, rest = text.split(begin, 1)
    _, post = rest.split(end, 1)
    tmp = doc + ".tmp"
    with open(tmp, "w") as f:
        f.write(pre + begin + "\n" + table + end + post)
    os.replace(tmp, doc)
    log(f"{doc}: table {tag} replaced")
    return True


def fmt(v, digits=4):
    if v is None:
        return "–"
    if abs(v) < 1e-3 and v != 0:
        return f"{v:.2e}"
    return f"{v:.{digits}f}"


def markdown(s):
    off, mad = s["official"]["rows"], s["madiff"]["rows"]
    w = s["width"]
    lines = [
        f"Sizes: H = {w['hidden']}, {w['layers']} Mamba blocks, LocEncoder {w['loc_mid']}, PostEncoder "
        f"{w['post_h1']} → {w['post_h2']}; {s['epochs']} epochs, seed {s['seed']}, batch "
        f"{s['official']['batch_size']}, {s['official']['train_clips']} training clips, "
        f"{s['official']['val_clips']} validation clips; one thread each, side by side. Loss terms are "
        "unweighted per-clip means (the loss weighs them 1, 1, 1, 0.2, 0.01)."
        + (" Both sides start from the same initial weights: the official side's draw, which madiff "
           "reads with `madiff train --init`." if s["official"].get("init") else ""),
        "",
        "| epoch | side | loss | latent | prior | decoded | reg | angle | val ADE | val FDE | s/epoch |",
        "|---|---|---|---|---|---|---|---|---|---|---|",
    ]
    n = max(len(off), len(mad))
    validated = [r["epoch"] for r in off if r.get("val_ade") is not None]
    if n > 50 and validated:
        # A long run: the first epochs and every validated one.
        pick = sorted(set([1, 2, 3, 5] + validated + [n]))
    else:
        pick = sorted(set([1, 2, 3, 5] + list(range(10, n + 1, max(1, n // 8))) + [n]))
    for e in pick:
        for side, rows in [("official", off), ("madiff", mad)]:
            r = next((r for r in rows if r["epoch"] == e), None)
            if r is None:
                continue
            cells = [str(e), side, fmt(r["loss"])] + [fmt(r.get(t)) for t in TERMS] + [
                fmt(r.get("val_ade")), fmt(r.get("val_fde")), fmt(r.get("seconds"), 2)]
            lines.append("| " + " | ".join(cells) + " |")
    ev = s.get("eval")
    if ev:
        lines += ["", "Test ADE / FDE (normalised; one sample per clip, mean ± std over "
                  f"{ev['official_by_official']['test']['seeds']} sampling seeds):", "",
                  "| checkpoint | scored by | seen ADE | seen FDE | unseen ADE | unseen FDE |", "|---|---|---|---|---|---|"]
        for key, ck, by in [("official_by_official", "official", "official test loop"),
                            ("official_by_madiff", "official", "`madiff eval`"),
                            ("madiff_by_madiff", "madiff", "`madiff eval`"),
                            ("madiff_by_official", "madiff", "official test loop")]:
            e = ev[key]
            cell = lambda sp, m: f"{e[sp][m + '_mean']:.4f} ± {e[sp][m + '_std']:.4f}"
            lines.append(f"| {ck} | {by} | {cell('test', 'ade')} | {cell('test', 'fde')} | "
                         f"{cell('test_unseen', 'ade')} | {cell('test_unseen', 'fde')} |")
    base = s.get("baselines") or {}
    if base:
        lines += ["", "Baselines on the same clips, scored by `madiff eval` (deterministic: one evaluation):", "",
                  "| predictor | seen ADE | seen FDE | unseen ADE | unseen FDE |", "|---|---|---|---|---|"]
        first = next(iter(base.values()))["splits"]
        row = lambda name, sp: (f"| {name} | {sp['test']['ade']:.4f} | {sp['test']['fde']:.4f} | "
                                f"{sp['test_unseen']['ade']:.4f} | {sp['test_unseen']['fde']:.4f} |")
        lines.append(row("constant velocity (CVH)", {k: v["cvh"] for k, v in first.items()}))
        for b in base.values():
            lines.append(row(baseline_label(b), {k: v["seq2seq"] for k, v in b["splits"].items()}))
    return "\n".join(lines) + "\n"


def plot(off, mad, png, tag):
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    panels = [("loss", "loss (weighted)")] + [(t, t) for t in ["latent", "decoded", "reg", "angle"]] + [("val_ade", "validation ADE")]
    fig, axes = plt.subplots(2, 3, figsize=(12, 6.5))
    for ax, (key, title) in zip(axes.flat, panels):
        for rows, name, style in [(off, "official", "-"), (mad, "madiff", "--")]:
            pts = [(r["epoch"], r[key]) for r in rows if r.get(key) is not None]
            if pts:
                ax.plot([p[0] for p in pts], [p[1] for p in pts], style, marker="o" if key == "val_ade" else None,
                        markersize=3, label=name)
        ax.set_title(title)
        ax.set_xlabel("epoch")
        if key not in ("val_ade",):
            ax.set_yscale("log")
        ax.grid(alpha=0.3)
        ax.legend()
    fig.suptitle(f"official MADiff code vs madiff, same data and recipe ({tag})")
    fig.tight_layout()
    fig.savefig(png, dpi=90)
    plt.close(fig)


def main(argv=None):
    p = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    p.add_argument("stage", choices=["all", "data", "train", "eval", "baseline", "report", "pool"])
    p.add_argument("--official", default=os.path.join(REPO, ".yardstick", "MADiff"), help="checkout of the MADiff code release")
    p.add_argument("--madiff", default=os.path.join(REPO, "target", "debug", "madiff"), help="the madiff binary")
    p.add_argument("--work", default=os.path.join(REPO, ".yardstick", "parity"), help="worlds, runs and evaluations")
    p.add_argument("--width", type=int, choices=sorted(WIDTHS), default=64, help="64 (configs/official-h64.toml) or 512 (configs/official.toml)")
    p.add_argument("--epochs", type=int, default=800)
    p.add_argument("--seed", type=int, default=1)
    p.add_argument("--seeds", default="1,2,3", help="the seeds that `pool` pools")
    p.add_argument("--validate-every", type=int, default=1)
    p.add_argument("--eval-seeds", type=int, default=10)
    p.add_argument("--jobs", type=int, default=1, help="madiff prepare's parallel clips")
    p.add_argument("--true-homographies", action="store_true",
                   help="keep the synthesiser's true homographies instead of SIFT + RANSAC estimates")
    p.add_argument("--same-init", action="store_true",
                   help="start madiff from the official side's initial weights (`madiff train --init` of the "
                        "checkpoint_0.pth.tar the official side saves before its first step)")
    a = p.parse_args(argv)
    a.official, a.madiff, a.work = os.path.abspath(a.official), os.path.abspath(a.madiff), os.path.abspath(a.work)
    os.makedirs(a.work, exist_ok=True)
    if a.stage in ("all", "data"):
        cmd_data(a)
    if a.stage in ("all", "train"):
        cmd_train(a)
    if a.stage in ("all", "eval"):
        cmd_eval(a)
    if a.stage in ("all", "baseline"):
        cmd_baseline(a)
    if a.stage in ("all", "report"):
        cmd_report(a)
    if a.stage == "pool":
        cmd_pool(a)


if __name__ == "__main__":
    main()
