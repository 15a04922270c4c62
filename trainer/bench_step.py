#!/usr/bin/env python3
"""Time the PyTorch eager f32 step of a (paper-size by default) agent.

    python bench_step.py --kind cap --queries 4 --heads 4 --steps 200 --threads 1
    python bench_step.py --config weights/fixtures/demo/config.json

Only the model step is timed (projector + encoders + GRU + heads, batch 1, torch.no_grad()),
with random weights and features already on the CPU in f32. Prints one JSON line:
{"config": ..., "median_step_ms": ..., "threads": N, "torch": version, ...}.
"""

from __future__ import annotations

import argparse
import json
import os
import statistics
import sys
import time

import torch

sys.path.insert(0, os.path.dirname(os.path.abspath(__file__)))
from model import build_agent, make_config  # noqa: E402


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(description=__doc__,
                                 formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("--config", help="config.json (overrides the projector options below)")
    ap.add_argument("--kind", default="cap", choices=["cap", "pap", "lpr", "pca", "sap", "lidar"])
    ap.add_argument("--queries", type=int)
    ap.add_argument("--heads", type=int)
    ap.add_argument("--score", choices=["dot", "cosine"])
    ap.add_argument("--dim", type=int)
    ap.add_argument("--components", type=int)
    ap.add_argument("--qk-dim", type=int)
    ap.add_argument("--value-dim", type=int)
    ints = lambda s: [int(x) for x in s.split(",")]  # noqa: E731
    ap.add_argument("--channels", type=ints, help="lidar: comma-separated, one per conv")
    ap.add_argument("--kernels", type=ints)
    ap.add_argument("--strides", type=ints)
    ap.add_argument("--tokens", type=int, help="lidar: beams")
    ap.add_argument("--steps", type=int, default=200, help="timed steps")
    ap.add_argument("--warmup", type=int, default=20)
    ap.add_argument("--threads", type=int, default=1)
    ap.add_argument("--seed", type=int, default=0)
    args = ap.parse_args(argv)

    torch.set_num_threads(args.threads)
    torch.manual_seed(args.seed)
    if args.config:
        with open(args.config) as fh:
            cfg = json.load(fh)
    else:
        names = {"queries": args.queries, "heads": args.heads, "score": args.score,
                 "dim": args.dim, "components": args.components, "qk_dim": args.qk_dim,
                 "value_dim": args.value_dim, "channels": args.channels,
                 "kernels": args.kernels, "strides": args.strides, "tokens": args.tokens}
        allowed = {"cap": ("queries", "heads"), "pap": ("queries", "score"), "lpr": ("dim",),
                   "pca": ("components",), "sap": ("qk_dim", "value_dim"),
                   "lidar": ("channels", "kernels", "strides", "tokens")}[args.kind]
        given = {k: v for k, v in names.items() if v is not None}
        bad = set(given) - set(allowed)
        if bad:
            ap.error(f"--{args.kind} takes no {sorted(bad)}")
        cfg = make_config(args.kind, **given)

    model = build_agent(cfg)
    n_params = sum(p.numel() for p in model.state_dict().values())
    features = torch.randn(cfg["tokens"], cfg["embed_dim"])
    odom = torch.randn(5)
    goal = torch.randn(3)
    hidden = model.initial_hidden()
    prev = 0
    times = []
    with torch.no_grad():
        for i in range(args.warmup + args.steps):
            t0 = time.perf_counter()
            logits, _, _, hidden = model.step(features, odom, prev, goal, hidden)
            dt = time.perf_counter() - t0
            prev = int(logits.argmax())
            if i >= args.warmup:
                times.append(dt)
    cfg_out = {k: v for k, v in cfg.items() if k != "actions"}
    cfg_out["num_actions"] = len(cfg["actions"])
    print(json.dumps({
        "config": cfg_out,
        "median_step_ms": round(statistics.median(times) * 1e3, 3),
        "p10_step_ms": round(sorted(times)[len(times) // 10] * 1e3, 3),
        "p90_step_ms": round(sorted(times)[(9 * len(times)) // 10] * 1e3, 3),
        "steps": args.steps,
        "threads": torch.get_num_threads(),
        "parameters": n_params,
        "torch": torch.__version__,
    }))
    return 0


if __name__ == "__main__":
    sys.exit(main())
