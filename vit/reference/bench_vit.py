#!/usr/bin/env python3
"""One DINOv2 ViT-S/14 or ViT-B/14 forward at 224 x 224 (random weights, batch 1, f32, CPU):
PyTorch eager (timm's DINOv2 ViT) against candle (`policy-tools bench-vit`), in the same run,
same thread count.

    cargo build --release -p host-tools
    .venv/bin/python vit/reference/bench_vit.py --threads 1 [--model vits14] [--bin target/release/policy-tools]

Prints both best-of-rounds medians and the ratio candle / PyTorch (below 1: candle faster). The
sides alternate for --rounds rounds so that load from other processes hits them alike; each
extra --bin (another build of policy-tools) joins the rotation and gets its own ratio.
"""

import argparse
import os
import statistics
import subprocess
import time

import torch
import timm


def torch_median(model, x, iters):
    """(median wall ms, mean process CPU ms) per forward."""
    times = []
    cpu0 = time.process_time()
    with torch.inference_mode():
        for _ in range(iters):
            t0 = time.perf_counter()
            model.forward_features(x)
            times.append((time.perf_counter() - t0) * 1e3)
    return statistics.median(times), (time.process_time() - cpu0) * 1e3 / iters


MODELS = {"vits14": "vit_small_patch14_dinov2", "vitb14": "vit_base_patch14_dinov2"}


def candle_median(binary, encoder, threads, iters, size):
    env = dict(os.environ, RAYON_NUM_THREADS=str(threads))
    out = subprocess.run(
        [binary, "bench-vit", "--encoder", encoder, "--size", str(size), "--iters", str(iters)],
        env=env, check=True, capture_output=True, text=True,
    ).stdout
    vals = dict(line.split()[:2] for line in out.splitlines() if line.startswith("candle_") and "_all" not in line)
    return float(vals["candle_ms_per_forward"]), float(vals["candle_cpu_ms_per_forward"])


def main():
    ap = argparse.ArgumentParser()
    ap.add_argument("--threads", type=int, default=1)
    ap.add_argument("--iters", type=int, default=5)
    ap.add_argument("--rounds", type=int, default=2)
    ap.add_argument("--size", type=int, default=224)
    ap.add_argument("--model", choices=sorted(MODELS), default="vitb14")
    target = os.environ.get("CARGO_TARGET_DIR", "target")
    ap.add_argument("--bin", action="append", help="policy-tools binary; repeat to compare builds")
    args = ap.parse_args()
    bins = args.bin or [os.path.join(target, "release", "policy-tools")]

    torch.set_num_threads(args.threads)
    torch.manual_seed(0)
    model = timm.create_model(MODELS[args.model], pretrained=False, img_size=args.size, num_classes=0).eval()
    x = torch.randn(1, 3, args.size, args.size)
    with torch.inference_mode():
        model.forward_features(x)  # warm-up

    pt, cd = [], {b: [] for b in bins}
    for _ in range(args.rounds):
        pt.append(torch_median(model, x, args.iters))
        for b in bins:
            cd[b].append(candle_median(b, f"dinov2-{args.model}", args.threads, args.iters, args.size))
    pw, pc = min(v[0] for v in pt), min(v[1] for v in pt)
    fmt = lambda vs, i: [round(v[i], 1) for v in vs]
    print(f"threads {args.threads}, {MODELS[args.model]} {args.size}x{args.size}, batch 1, f32, "
          f"{args.rounds} rounds x {args.iters}")
    print(f"pytorch eager: wall {pw:.1f} ms {fmt(pt, 0)}, cpu {pc:.1f} ms {fmt(pt, 1)} (torch {torch.__version__})")
    for b, vs in cd.items():
        cw, cc = min(v[0] for v in vs), min(v[1] for v in vs)
        print(f"candle {b}: wall {cw:.1f} ms {fmt(vs, 0)}, cpu {cc:.1f} ms {fmt(vs, 1)}")
        print(f"  ratio candle/pytorch: wall {cw / pw:.3f}, cpu {cc / pc:.3f}")


if __name__ == "__main__":
    main()
