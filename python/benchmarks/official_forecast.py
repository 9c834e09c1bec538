#!/usr/bin/env python3
"""Times the official MADiff PyTorch forecast of one clip on the CPU: the official modules at
their release sizes (``basic_utils.create_model_and_diffusion``, freshly initialised), one clip
of ``--len`` frames (the first 60 % observed) as a batch of ``--samples`` copies (the official
test loop draws one sample per batch item), encoded by ``TrainLoop._encode_batch_features``,
sampled by ``diffusion.p_sample_loop`` with the release's gap (333: 4 steps) and the test
loop's arguments, decoded by the post-encoder.

Run with the official yardstick's venv (scripts/official_yardstick/README.md):

    .yardstick/venv/bin/python python/benchmarks/official_forecast.py --official .yardstick/MADiff

Prints one JSON line: the best and median wall time of ``--iters`` timed runs after a warm-up.
The official files are imported, never copied or edited.
"""

import argparse
import json
import os
import statistics
import sys
import time
import types

REPO = os.path.dirname(os.path.dirname(os.path.dirname(os.path.abspath(__file__))))


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    ap.add_argument("--official", required=True, help="checkout of the MADiff code release")
    ap.add_argument("--samples", type=int, default=10)
    ap.add_argument("--len", type=int, default=40)
    ap.add_argument("--iters", type=int, default=5)
    ap.add_argument("--threads", type=int, default=os.cpu_count())
    a = ap.parse_args()
    sys.path.insert(0, os.path.abspath(a.official))
    sys.path.insert(0, os.path.join(REPO, "scripts", "official_yardstick"))
    import torch

    torch.set_num_threads(a.threads)
    torch.manual_seed(0)
    from basic_utils import create_model_and_diffusion
    from netscripts import epoch_feat_egopat as ep
    from official_side import MODEL_DIFF_ARGS

    pre, den, diffusion, post, motion, loc, glip = create_model_and_diffusion(**MODEL_DIFF_ARGS)
    for m in (pre, den, post, motion, loc, glip):
        m.eval()
    loop = types.SimpleNamespace(pre_encoder=pre, motion_encoder=motion, loc_encoder=loc, glip_encoder=glip)
    loop._get_loc_features = ep.TrainLoop._get_loc_features.__get__(loop)
    encode = ep.TrainLoop._encode_batch_features.__get__(loop)

    k, length = a.samples, a.len
    g = torch.Generator().manual_seed(1)
    traj = (torch.rand(1, length, 2, generator=g) * 0.2).expand(k, -1, -1).contiguous()
    feats = torch.randn(1, length, 256, 7, 12, generator=g).expand(k, -1, -1, -1, -1).contiguous()
    motion_raw = (torch.eye(3) + 0.05 * torch.randn(1, length, 3, 3, generator=g)).expand(k, -1, -1, -1).contiguous()
    nframes = torch.full((k,), length, dtype=torch.long)

    def forecast() -> torch.Tensor:
        with torch.no_grad():
            x, motion_enc, m_ou, m_o, m_u, last_obs = encode(traj, feats, motion_raw, nframes)
            n_obs = last_obs + 1
            for b in range(k):
                x[b, int(n_obs[b]) : int(nframes[b]), :] = torch.randn(int(nframes[b] - n_obs[b]), x.shape[2])
            samples = diffusion.p_sample_loop(
                model_denoise=den,
                shape=tuple(x.shape),
                noise=[x, x],
                motion_feat_encoded=motion_enc,
                clip_denoised=False,
                model_kwargs={},
                clamp_step=0,
                clamp_first=True,
                x_start=[x, x],
                gap=ep.DIFFUSION_SAMPLE_GAP,
                device=torch.device("cpu"),
                valid_mask=[m_ou, m_o, m_u],
            )
            return post(samples[-1])

    out = forecast()  # warm-up
    times = []
    for _ in range(a.iters):
        t0 = time.perf_counter()
        forecast()
        times.append(time.perf_counter() - t0)
    print(json.dumps({
        "what": "official PyTorch forecast (encoders, p_sample_loop gap 333, post-encoder)",
        "torch": torch.__version__,
        "threads": torch.get_num_threads(),
        "samples": k,
        "len": length,
        "output_shape": list(out.shape),
        "best_ms": min(times) * 1e3,
        "median_ms": statistics.median(times) * 1e3,
    }))


if __name__ == "__main__":
    main()
