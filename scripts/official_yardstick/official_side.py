#!/usr/bin/env python3
"""The official MADiff training and test loops on an EgoPAT3D-DT root that madiff wrote.

Imports the official code from a checkout (``--official DIR``, the release commit 94b6580 of
IRMVLab/MADiff) and runs its pieces as ``traineval.py`` wires them for ``--dataset_backend
egopat3d``: ``create_model_and_diffusion`` (the diffusion; the networks too at the official
sizes), the loss-aware schedule sampler, ``get_optimizer``, ``src/EgoPAT3DLoader.py``'s
``build_dataloaders`` and the ``TrainLoop`` of ``netscripts/epoch_feat_egopat.py`` (its training
pass, and its evaluation pass as ``run_val_traj.py`` runs it). No official file is edited or
copied; what differs from a run of ``traineval.py`` on a GPU is substituted from here, and each
substitution is listed in ``SUBSTITUTIONS`` (and in docs/official-parity.md).

Subcommands:

* ``train``: trains for ``--epochs``, validating every ``--validate-every`` epochs with the
  official evaluation pass on the training world's val split; writes per-epoch loss terms, time
  and validation ADE/FDE to ``<work>/official.json`` and the official checkpoint
  ``<work>/diffip_weights/checkpoint_<epochs>.pth.tar``.
* ``eval``: scores a checkpoint (``--checkpoint``) with the official evaluation pass on the test
  world's seen (``test``) and unseen (``test_novel``) splits, once per sampling seed.

Run it with the yardstick's venv (scripts/official_yardstick/README.md).
"""

import argparse
import ast
import contextlib
import inspect
import json
import logging
import os
import random
import sys
import time

import numpy as np

# What this driver changes, relative to `traineval.py` run on a GPU. docs/official-parity.md
# lists the same items.
SUBSTITUTIONS = [
    "device: the CPU; DDP wraps each module without device_ids (PyTorch refuses them for CPU "
    "modules) over a one-process gloo group, as dist_util.setup_dist sets up without CUDA",
    "threads: torch.set_num_threads(--threads)",
    "data roots: DATA.data_path is a staging folder whose EgoPAT3D-postproc/ mirrors the madiff "
    "root (symlinks); GLIP_FEATURE_ROOT and MOTION_FEATURE_ROOT point at folders of symlinks "
    "named as EgoPAT3D._rgb_path_to_feature_name names them, to madiff's glip_feats/ and "
    "motion_feats/ files",
    "frame size: each dataset's intrinsics w, h are set to the frames' size / vis_ratio, so "
    "traj2d / (w·vis_ratio, h·vis_ratio) normalises by the real frame size (the loader assumes "
    "960x540)",
    "num_workers = 0 (the loader's batches are the same; no worker processes)",
    "the dead hoi-forecast networks (model_hoi_ori, model_hoi, obj_head: built by get_network, "
    "never run by the EgoPAT3D loop) are one-parameter Linear(1, 1) modules: they get no "
    "gradient, so AdamW leaves them alone either way",
    "the epoch loop: TrainLoop.run_loop's loop (set train mode, one epoch_pass per epoch) is run "
    "here so that the official evaluation pass can score the val split between epochs",
    "checkpoint cadence: SNAPSHOT_INTERVAL = --checkpoint-every (official 20)",
    "output folders: the TrainLoop's project root (log/, diffip_weights/, collected_pred/) is "
    "the work folder, not the checkout",
    "unseen split: the evaluation pass also scores test_novel (build_dataloaders builds it, "
    "traineval.py scores only test)",
    "initial weights (--save-init, parity.py --same-init): the six modules' state dicts and the "
    "optimizer's state are saved once, in the TrainLoop's checkpoint format, after the TrainLoop "
    "is built and before its first step; this only reads them and draws nothing random",
    "widths other than 512 (--hidden): the modules are built by their constructors with the "
    "sizes given, and the integer literal 512 (the latent width) is replaced by --hidden in "
    "HOIMamba, Mamba.forward and TrainLoop.epoch_pass, compiled from the checkout's own source",
]

# The checkout's files this driver imports.
NEEDED = [
    "basic_utils.py",
    "diffuseq/gaussian_diffusion.py",
    "diffuseq/step_sample.py",
    "diffuseq/transformer_model.py",
    "diffuseq/pre_encoder.py",
    "diffuseq/pose_encoder.py",
    "diffuseq/utils/nn.py",
    "diffuseq/utils/dist_util.py",
    "mambapy/mamba.py",
    "mambapy/pscan.py",
    "netscripts/epoch_feat_egopat.py",
    "netscripts/get_optimizer.py",
    "netscripts/modelio.py",
    "netscripts/epoch_utils.py",
    "options/netsopts.py",
    "src/EgoPAT3DLoader.py",
    "src/utils.py",
    "src/config.py",
    "configs/egopat3d.yml",
]

# The official split table's scenes (src/EgoPAT3DLoader.py); the staging tree has a folder for
# each, so that a scene without clips lists as empty instead of failing os.listdir.
SCENES = [str(s) for s in list(range(1, 8)) + list(range(9, 16))]

# The official diffusion arguments of traineval.py.
MODEL_DIFF_ARGS = {
    "diffusion_steps": 1000,
    "noise_schedule": "sqrt",
    "learn_sigma": False,
    "timestep_respacing": "",
    "predict_xstart": True,
    "rescale_timesteps": True,
    "sigma_small": False,
    "rescale_learned_sigmas": False,
    "use_kl": False,
}


def fail(msg):
    sys.stderr.write(f"official_side: {msg}\n")
    sys.exit(2)


def check_checkout(official):
    missing = [p for p in NEEDED if not os.path.isfile(os.path.join(official, p))]
    if missing:
        fail(
            f"--official {official}: not a checkout of the MADiff code release: missing "
            + ", ".join(missing)
            + " (scripts/official_yardstick/README.md says how to check it out)"
        )


def substitute_literal(module, qualname, old, new, expected):
    """Recompiles `qualname` (a class, or Class.method) of `module` from the module's own source
    with every integer literal `old` replaced by `new`; `expected` is how many there must be."""
    if old == new:
        return
    path = inspect.getsourcefile(module)
    with open(path) as f:
        tree = ast.parse(f.read(), filename=path)
    parts = qualname.split(".")
    node = next(n for n in tree.body if isinstance(n, ast.ClassDef) and n.name == parts[0])
    if len(parts) == 2:
        node = next(n for n in node.body if isinstance(n, ast.FunctionDef) and n.name == parts[1])
    count = 0
    for sub in ast.walk(node):
        if isinstance(sub, ast.Constant) and type(sub.value) is int and sub.value == old:
            sub.value = new
            count += 1
    if count != expected:
        fail(f"{path}: {qualname} has {count} literals {old}, expected {expected}: another version of the code?")
    code = compile(ast.Module(body=[node], type_ignores=[]), path, "exec")
    if len(parts) == 1:
        exec(code, module.__dict__)  # rebinds module.<class>
    else:
        ns = {}
        exec(code, module.__dict__, ns)
        setattr(getattr(module, parts[0]), parts[1], ns[parts[1]])


class Official:
    """The official modules, imported from the checkout with the substitutions applied."""

    def __init__(self, args):
        check_checkout(args.official)
        sys.path.insert(0, os.path.abspath(args.official))
        import torch

        self.torch = torch
        torch.set_num_threads(args.threads)
        from basic_utils import create_model_and_diffusion
        from diffuseq import pre_encoder, pose_encoder, step_sample, transformer_model
        from diffuseq.utils import dist_util
        from mambapy import mamba
        from netscripts import epoch_feat_egopat, epoch_utils, get_optimizer
        from options import netsopts
        from src import EgoPAT3DLoader, config

        self.create_model_and_diffusion = create_model_and_diffusion
        self.pre_encoder, self.pose_encoder = pre_encoder, pose_encoder
        self.step_sample, self.transformer_model = step_sample, transformer_model
        self.dist_util, self.epoch, self.get_optimizer = dist_util, epoch_feat_egopat, get_optimizer
        self.netsopts, self.loader, self.config = netsopts, EgoPAT3DLoader, config
        self.hidden = args.hidden
        if args.hidden != 512:
            substitute_literal(transformer_model, "HOIMamba", 512, args.hidden, 5)
            substitute_literal(mamba, "Mamba.forward", 512, args.hidden, 1)
            substitute_literal(epoch_feat_egopat, "TrainLoop.epoch_pass", 512, args.hidden, 1)
        # DDP without device_ids: PyTorch accepts no device_ids for CPU modules.
        from torch.nn.parallel.distributed import DistributedDataParallel as DDP

        def to_ddp(module):
            return DDP(module, broadcast_buffers=False, bucket_cap_mb=128, find_unused_parameters=True)

        epoch_feat_egopat.TrainLoop._to_ddp = staticmethod(to_ddp)
        # The TrainLoop's project root (log/, diffip_weights/, collected_pred/) is the work folder.
        os.makedirs(os.path.join(args.work, "netscripts"), exist_ok=True)
        epoch_feat_egopat.__file__ = os.path.join(os.path.abspath(args.work), "netscripts", "epoch_feat_egopat.py")
        epoch_feat_egopat.SNAPSHOT_INTERVAL = args.checkpoint_every
        # Per-epoch meters: every AverageMeters the loop creates is kept.
        self.meters = []
        outer = self

        class RecordedMeters(epoch_utils.AverageMeters):
            def __init__(self):
                super().__init__()
                outer.meters.append(self)

        epoch_feat_egopat.AverageMeters = RecordedMeters
        dist_util.setup_dist()

    def modules(self, args):
        """The seven networks and the diffusion, as create_model_and_diffusion builds them (at
        the official sizes) or by the same constructors with the given sizes."""
        pre, den, diffusion, post, motion, loc, glip = self.create_model_and_diffusion(**MODEL_DIFF_ARGS)
        h = args.hidden
        official = (h, args.layers, args.loc_mid, args.post_h1, args.post_h2) == (512, 6, 256, 256, 64)
        if not official:
            pe, ps, tm = self.pre_encoder, self.pose_encoder, self.transformer_model
            pre = pe.PreEncoder(input_dims=2 * h, output_dims=h, encoder_hidden_dims=64)
            post = ps.PostEncoder(input_dims=h, output_dims=2, encoder_hidden_dims1=args.post_h1, encoder_hidden_dims2=args.post_h2)
            motion = pe.MotionEncoder(input_dims=3 * 3, output_dims=h, encoder_hidden_dims=64)
            loc = pe.LocEncoder(2, hidden_features=args.loc_mid, out_features=h)
            glip = pe.GLIPEncoder(input_dims_conv=256, output_dims_conv=h, input_dims=7 * 12, output_dims=1)
            den = tm.HOIMamba(d_model=2 * h, n_layers=args.layers, output_dims=h, hidden_t_dim=h)
        return dict(pre_encoder=pre, model_denoise=den, diffusion=diffusion, post_encoder=post,
                    motion_encoder=motion, loc_encoder=loc, glip_encoder=glip)

    def dead(self):
        """Stand-ins for the hoi-forecast networks the EgoPAT3D loop never runs."""
        return self.torch.nn.Linear(1, 1)

    def cfg(self, data_path, batch_size=None):
        with open(os.path.join(self.official_dir, "configs", "egopat3d.yml")) as f:
            import yaml

            cfg = self.config.ConfigNode(yaml.safe_load(f))
        cfg.DATA.update(data_path=data_path)
        cfg.update(num_workers=0)
        if batch_size is not None:
            cfg.TRAIN.update(batch_size=batch_size)
        return cfg

    def loaders(self, data_path, frame_size, phase, batch_size=None):
        """build_dataloaders(cfg, phase) with each dataset's intrinsics set to the frame size."""
        ds_cls = self.loader.EgoPAT3D
        orig_init = ds_cls.__init__

        def init(ds, *a, **k):
            orig_init(ds, *a, **k)
            ds.intrinsics = dict(ds.intrinsics, w=frame_size[0] / ds.vis_ratio, h=frame_size[1] / ds.vis_ratio)

        ds_cls.__init__ = init
        try:
            with contextlib.redirect_stdout(sys.stderr):
                return self.loader.build_dataloaders(self.cfg(data_path, batch_size), phase=phase)
        finally:
            ds_cls.__init__ = orig_init


def stage(madiff_root, official_mod, work, name):
    """A data_path whose EgoPAT3D-postproc/ holds madiff's clips, and the two feature folders of
    symlinks under the names the official loader asks for, which the loader is pointed at.
    Returns (data_path, frame size, glip dir, motion dir)."""
    root = os.path.abspath(madiff_root)
    manifest = os.path.join(root, "synth_manifest.json")
    frame_size = (960, 540)
    if os.path.isfile(manifest):
        with open(manifest) as f:
            frame_size = tuple(json.load(f)["frame_size"])
    base = os.path.abspath(os.path.join(work, "staged", name))
    post = os.path.join(base, "EgoPAT3D-postproc")
    glip_dir, motion_dir = os.path.join(base, "glip_feats"), os.path.join(base, "motion_feats")
    for d in ["video_clips_hand", "odometry"]:
        os.makedirs(os.path.join(post, d), exist_ok=True)
    os.makedirs(glip_dir, exist_ok=True)
    os.makedirs(motion_dir, exist_ok=True)
    traj_src = os.path.join(root, "trajectory_repair")
    if not os.path.isdir(traj_src):
        fail(f"{root}: no trajectory_repair/ (not an EgoPAT3D-DT root written by madiff synth)")
    name_of = official_mod.loader.EgoPAT3D._rgb_path_to_feature_name
    missing = []
    for scene in SCENES:
        os.makedirs(os.path.join(post, "trajectory_repair", scene), exist_ok=True)
    for scene in sorted(os.listdir(traj_src)):
        for record in sorted(os.listdir(os.path.join(traj_src, scene))):
            dst_dir = os.path.join(post, "trajectory_repair", scene, record)
            os.makedirs(dst_dir, exist_ok=True)
            for f in sorted(os.listdir(os.path.join(traj_src, scene, record))):
                if not f.endswith(".pkl"):
                    continue
                link(os.path.join(traj_src, scene, record, f), os.path.join(dst_dir, f))
                clip = f[:-4]
                rgb_path = os.path.join(post, "video_clips_hand", scene, record, clip + ".mp4")
                feature_name = name_of(None, rgb_path)
                ours = f"video_clips_hand__{scene}__{record}__{clip}.npy"
                for src_dir, dst_dir2, dst_name in [
                    (os.path.join(root, "glip_feats"), glip_dir, feature_name),
                    (os.path.join(root, "motion_feats"), motion_dir, feature_name.replace("mjy3", "mjy")),
                ]:
                    src = os.path.join(src_dir, ours)
                    if not os.path.isfile(src):
                        missing.append(src)
                        continue
                    link(src, os.path.join(dst_dir2, dst_name))
    if missing:
        fail(
            f"{len(missing)} feature files missing, e.g. {missing[0]}: run `madiff prepare --homographies` "
            "and `madiff prepare --features handfeat` on every split first"
        )
    official_mod.loader.GLIP_FEATURE_ROOT = glip_dir
    official_mod.loader.MOTION_FEATURE_ROOT = motion_dir
    return base, frame_size, glip_dir, motion_dir


def link(src, dst):
    if os.path.islink(dst) and os.readlink(dst) == src:
        return
    if os.path.lexists(dst):
        os.remove(dst)
    os.symlink(src, dst)


def seed_all(torch, seed):
    torch.manual_seed(seed)
    np.random.seed(seed)
    random.seed(seed)


def evaluate(off, mods, loader, seed, resume=None, log=None):
    """The official evaluation pass (TrainLoop in evaluate mode, as run_val_traj.py runs it) over
    `loader`: per-clip ADE and FDE of one sample."""
    torch = off.torch
    seed_all(torch, seed)
    ctx = contextlib.redirect_stdout(log) if log else contextlib.nullcontext()
    with ctx:
        loop = off.epoch.TrainLoop(
            epochs=1, loader=loader, evaluate=True, use_cuda=True, optimizer=None, scheduler=None,
            model_hoi_ori=off.dead(), model_hoi=off.dead(), obj_head=off.dead(),
            pre_encoder=mods["pre_encoder"], model_denoise=mods["model_denoise"], diffusion=mods["diffusion"],
            post_encoder=mods["post_encoder"], motion_encoder=mods["motion_encoder"],
            loc_encoder=mods["loc_encoder"], glip_encoder=mods["glip_encoder"],
            schedule_sampler=None, resume=resume,
        )
        if resume is not None:
            check_loaded(torch, loop, resume[0])
        loop._set_model_mode(train=False)
        t0 = time.time()
        loop.epoch_pass(epoch=0, phase="traj", train=False)
        secs = time.time() - t0
    for h in list(loop.logger.handlers):
        loop.logger.removeHandler(h)
        h.close()
    ade, fde = np.array(loop.ade_list, dtype=np.float64), np.array(loop.fde_list, dtype=np.float64)
    return {"ade": float(ade.mean()), "fde": float(fde.mean()), "clips": int(len(ade)), "seconds": secs}


def check_loaded(torch, loop, path):
    """The release loads checkpoints with strict=False; make sure every tensor did arrive."""
    ck = torch.load(path, map_location="cpu", weights_only=False)
    for m in ["pre_encoder", "model_denoise", "post_encoder", "motion_encoder", "loc_encoder", "glip_encoder"]:
        have = getattr(loop, m).state_dict()
        want = {k if k.startswith("module.") else "module." + k: v for k, v in ck[f"{m}_state_dict"].items()}
        if set(have) != set(want):
            fail(f"{path}: {m}: tensors {sorted(set(have) ^ set(want))[:5]} are in only one of the checkpoint and the network")
        bad = [k for k in have if not torch.equal(have[k].cpu(), want[k].to(have[k].dtype))]
        if bad:
            fail(f"{path}: {m}: {bad[:5]} were not loaded")


def train(args):
    off = Official(args)
    off.official_dir = args.official
    torch = off.torch
    seed_all(torch, args.seed)
    train_path, frame_size, _, _ = stage(args.train_root, off, args.work, "train")
    mods = off.modules(args)
    seed_all(torch, args.seed)
    train_loader, val_loader = off.loaders(train_path, frame_size, "trainval", args.batch_size)
    parser = argparse.ArgumentParser()
    off.netsopts.add_train_opts(parser)
    opt_args = parser.parse_args(["--epochs", str(args.epochs), "--lr", str(args.lr), "--manual_seed", str(args.seed)])
    schedule_sampler = off.step_sample.create_named_schedule_sampler("lossaware", mods["diffusion"])
    dead = dict(model_hoi=off.dead(), obj_head=off.dead())
    optimizer, scheduler = off.get_optimizer.get_optimizer(
        opt_args, pre_encoder=mods["pre_encoder"], model_denoise=mods["model_denoise"],
        post_encoder=mods["post_encoder"], loc_encoder=mods["loc_encoder"], glip_encoder=mods["glip_encoder"],
        train_loader=train_loader, model_hoi=dead["model_hoi"], motion_encoder=mods["motion_encoder"],
        obj_head=dead["obj_head"],
    )
    log = open(os.path.join(args.work, "official-stdout.log"), "a")
    with contextlib.redirect_stdout(log):
        loop = off.epoch.TrainLoop(
            epochs=args.epochs, loader=train_loader, evaluate=False, use_cuda=True, optimizer=optimizer,
            scheduler=scheduler, model_hoi_ori=off.dead(), model_hoi=dead["model_hoi"], obj_head=dead["obj_head"],
            pre_encoder=mods["pre_encoder"], model_denoise=mods["model_denoise"], diffusion=mods["diffusion"],
            post_encoder=mods["post_encoder"], motion_encoder=mods["motion_encoder"],
            loc_encoder=mods["loc_encoder"], glip_encoder=mods["glip_encoder"],
            schedule_sampler=schedule_sampler, resume=None,
        )
    if args.save_init:
        save_initial(torch, loop, optimizer, args.save_init)
    terms = StepTerms(off, loop, mods)
    params = sum(p.numel() for k, m in mods.items() if k != "diffusion" for p in m.parameters())
    out = {
        "side": "official",
        "init": os.path.abspath(args.save_init) if args.save_init else None,
        "sizes": {"hidden": args.hidden, "n_layers": args.layers, "loc_mid": args.loc_mid,
                  "post_h1": args.post_h1, "post_h2": args.post_h2},
        "parameters": params,
        "seed": args.seed, "epochs": args.epochs, "lr": args.lr, "batch_size": train_loader.batch_size,
        "train_clips": len(train_loader.dataset), "val_clips": len(val_loader.dataset),
        "threads": args.threads, "torch": torch.__version__, "frame_size": list(frame_size),
        "substitutions": SUBSTITUTIONS, "rows": [],
    }
    json_path = os.path.join(args.work, "official.json")
    for epoch in range(args.epochs):
        loop._set_model_mode(train=True)
        off.meters.clear()
        terms.reset()
        t0 = time.time()
        with contextlib.redirect_stdout(log):
            loop.epoch_pass(phase="train", epoch=epoch, train=True)
        secs = time.time() - t0
        meters = next(m for m in off.meters if "total_loss" in m.average_meters).average_meters
        row = {"epoch": epoch + 1, "seconds": secs, "loss": meters["total_loss"].avg, **terms.means()}
        if args.validate_every and ((epoch + 1) % args.validate_every == 0 or epoch + 1 == args.epochs):
            v = evaluate(off, mods, val_loader, seed=args.seed * 1000 + epoch + 1, log=log)
            row.update(val_ade=v["ade"], val_fde=v["fde"])
        out["rows"].append(row)
        write_json(json_path, out)
        sys.stderr.write(
            f"official epoch {epoch + 1}/{args.epochs}: loss {row['loss']:.5f} ({secs:.1f} s)"
            + (f", val ADE {row['val_ade']:.4f}" if "val_ade" in row else "") + "\n"
        )
    ck = os.path.join(args.work, "diffip_weights", f"checkpoint_{args.epochs}.pth.tar")
    out["checkpoint"] = ck if os.path.isfile(ck) else None
    write_json(json_path, out)


def save_initial(torch, loop, optimizer, path):
    """The weights the first step starts from, as the official TrainLoop saves a checkpoint
    (epoch 0, the six modules' state dicts as DDP names them, the optimizer's state), written
    through a temporary file so that a reader never sees half of it. Nothing random is drawn."""
    ck = {"epoch": 0}
    for m in ["pre_encoder", "model_denoise", "post_encoder", "motion_encoder", "loc_encoder", "glip_encoder"]:
        ck[f"{m}_state_dict"] = getattr(loop, m).state_dict()
    ck["optimizer"] = optimizer.state_dict()
    os.makedirs(os.path.dirname(os.path.abspath(path)), exist_ok=True)
    tmp = path + ".tmp"
    torch.save(ck, tmp)
    os.replace(tmp, path)
    sys.stderr.write(f"official initial weights: {path}\n")


class StepTerms:
    """Per-step means of every loss term the official step computes, read from the step itself:
    `training_losses`' dict (mse_r, tT_loss_r), the decoder's two outputs (the prediction and the
    'vanilla' decoding of the clean latent) and the loop's own meters. Unweighted per-sample
    terms, averaged over the batch, then over the epoch's steps."""

    def __init__(self, off, loop, mods):
        self.torch = off.torch
        self.rows = []
        self.cur = {}
        diffusion = loop.diffusion
        orig_losses = diffusion.training_losses

        def training_losses(*a, **k):
            out = orig_losses(*a, **k)
            lv = out["loss_feat_level"]
            self.cur["latent"] = float(lv["mse_r"].detach().mean())
            self.cur["prior"] = float(lv["tT_loss_r"].detach().mean())
            return out

        diffusion.training_losses = training_losses
        orig_encode = loop._encode_batch_features

        def encode(traj_gt, glip, motion, nframes):
            out = orig_encode(traj_gt, glip, motion, nframes)
            self.cur["gt"], self.cur["mask_ou"], self.cur["mask_u"] = traj_gt, out[2], out[4]
            self.cur["decoded_outputs"] = []
            return out

        loop._encode_batch_features = encode

        def hook(_m, _i, output):
            if self.cur.get("decoded_outputs") is not None:
                self.cur["decoded_outputs"].append(output.detach())

        loop.post_encoder.register_forward_hook(hook)
        orig_step = loop.optimizer.step

        def step(*a, **k):
            self.finish_step()
            return orig_step(*a, **k)

        loop.optimizer.step = step

    def finish_step(self):
        c, torch = self.cur, self.torch
        outs = c.get("decoded_outputs") or []
        if len(outs) >= 2 and "latent" in c:
            pred, vanilla = outs[0], outs[1]
            m = c["mask_ou"].unsqueeze(-1)
            gt = c["gt"]
            sq = lambda p: (((p * m) - (gt * m)) ** 2).sum(-1).sum(-1)
            dp = pred[:, 1:] - pred[:, :-1]
            dg = gt[:, 1:] - gt[:, :-1]
            cos = torch.nn.functional.cosine_similarity(dp, dg, dim=-1)
            ang = ((1 - cos) * c["mask_u"][:, :-1]).sum(-1)
            self.rows.append({"latent": c["latent"], "prior": c["prior"], "decoded": float(sq(pred).mean()),
                              "reg": float(sq(vanilla).mean()), "angle": float(ang.mean())})
        self.cur = {}

    def reset(self):
        self.rows, self.cur = [], {}

    def means(self):
        if not self.rows:
            return {}
        return {k: float(np.mean([r[k] for r in self.rows])) for k in self.rows[0]}


def eval_cmd(args):
    off = Official(args)
    off.official_dir = args.official
    test_path, frame_size, _, _ = stage(args.test_root, off, args.work, "test")
    seen, unseen = off.loaders(test_path, frame_size, "test")
    log = open(os.path.join(args.work, "official-stdout.log"), "a")
    out = {"side": "official", "checkpoint": args.checkpoint, "samples_per_clip": 1, "splits": {}}
    mods = off.modules(args)
    for name, loader in [("test", seen), ("test_unseen", unseen)]:
        runs = []
        for s in range(args.eval_seeds):
            runs.append(evaluate(off, mods, loader, seed=s, resume=[os.path.abspath(args.checkpoint)], log=log))
        ades, fdes = [r["ade"] for r in runs], [r["fde"] for r in runs]
        out["splits"][name] = {
            "clips": runs[0]["clips"], "seeds": args.eval_seeds,
            "ade_mean": float(np.mean(ades)), "ade_std": float(np.std(ades, ddof=1)) if len(ades) > 1 else 0.0,
            "fde_mean": float(np.mean(fdes)), "fde_std": float(np.std(fdes, ddof=1)) if len(fdes) > 1 else 0.0,
            "runs": runs,
        }
        sys.stderr.write(f"official {name}: ADE {np.mean(ades):.4f} ± {out['splits'][name]['ade_std']:.4f} over {len(ades)} seeds\n")
    write_json(args.out, out)


def write_json(path, obj):
    tmp = path + ".tmp"
    with open(tmp, "w") as f:
        json.dump(obj, f, indent=1)
    os.replace(tmp, path)


def main(argv=None):
    p = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    sub = p.add_subparsers(dest="cmd", required=True)
    for name in ["train", "eval"]:
        s = sub.add_parser(name)
        s.add_argument("--official", required=True, help="checkout of the MADiff code release")
        s.add_argument("--work", required=True, help="folder for staging, checkpoints and logs")
        s.add_argument("--hidden", type=int, default=512, help="latent width H (official 512)")
        s.add_argument("--layers", type=int, default=6, help="Mamba blocks (official 6)")
        s.add_argument("--loc-mid", type=int, default=256, help="LocEncoder hidden width (official 256)")
        s.add_argument("--post-h1", type=int, default=256, help="PostEncoder first width (official 256)")
        s.add_argument("--post-h2", type=int, default=64, help="PostEncoder second width (official 64)")
        s.add_argument("--threads", type=int, default=1)
        s.add_argument("--checkpoint-every", type=int, default=20)
    t = sub.choices["train"]
    t.add_argument("--train-root", required=True, help="madiff root of the training world (train, val)")
    t.add_argument("--epochs", type=int, default=800)
    t.add_argument("--lr", type=float, default=1e-4)
    t.add_argument("--batch-size", type=int, default=64)
    t.add_argument("--seed", type=int, default=1)
    t.add_argument("--validate-every", type=int, default=1)
    t.add_argument("--save-init", help="write the initial weights (before the first step) to this checkpoint_0.pth.tar")
    e = sub.choices["eval"]
    e.add_argument("--test-root", required=True, help="madiff root of the held-out world (test, test_unseen)")
    e.add_argument("--checkpoint", required=True, help="checkpoint_N.pth.tar")
    e.add_argument("--eval-seeds", type=int, default=10)
    e.add_argument("--out", required=True)
    args = p.parse_args(argv)
    os.makedirs(args.work, exist_ok=True)
    logging.getLogger("main").propagate = False
    if args.cmd == "train":
        train(args)
    else:
        eval_cmd(args)


if __name__ == "__main__":
    main()
