#!/usr/bin/env python3
"""The learning curve of train_ppo.py runs: validation SR under both protocols (the paper's
simulation, exact positioning and 0.2 m; its real robot, drifting odometry and 1 m) against
environment steps, one line per seed, from ppo_seed*.jsonl in the folder; a continuation
run (ppo_continue_seedS_fromT.jsonl, started from seed T's kept checkpoint) is drawn from where
the step seed T's kept checkpoint was taken at.

    python trainer/plot_ppo.py weights/lidar_agent
"""

import glob
import json
import os
import re
import sys

import matplotlib

matplotlib.use("Agg")
import matplotlib.pyplot as plt  # noqa: E402


def load(path: str):
    with open(path) as f:
        recs = [json.loads(line) for line in f if line.strip()]
    steps, total = {0: 0}, 0
    for r in recs:
        if r.get("event") == "iter":
            total += r["steps"]
            steps[r["iter"] + 1] = total
    val = [r for r in recs if r.get("event") == "validation"]
    kept = max((r["iter"] for r in recs if r.get("event") == "best"), default=0)
    return val, steps, steps.get(kept, 0)


def main(folder: str) -> int:
    files = sorted(glob.glob(os.path.join(folder, "ppo_seed*.jsonl")))
    if not files:
        print(f"no ppo_seed*.jsonl in {folder}", file=sys.stderr)
        return 2
    fig, axes = plt.subplots(1, 2, figsize=(11, 4), sharey=True)
    ends = {}
    runs = []
    for path in files:
        seed = re.search(r"seed(\d+)", path).group(1)
        val, steps, kept = load(path)
        ends[seed] = kept
        runs.append((f"seed {seed}", val, steps, 0))
    for path in sorted(glob.glob(os.path.join(folder, "ppo_continue_seed*_from*.jsonl"))):
        seed, base = re.search(r"seed(\d+)_from(\d+)", path).groups()
        val, steps, _ = load(path)
        runs.append((f"seed {seed}, from seed {base}'s kept checkpoint", val, steps, ends.get(base, 0)))
    for name, val, steps, offset in runs:
        x = [(offset + steps.get(r["iter"], 0)) / 1e6 for r in val]
        for ax, key, title in [(axes[0], "paper_sr", "paper's simulation (exact, 0.2 m)"),
                               (axes[1], "real_sr", "real-robot protocol (drift, 1 m)")]:
            ax.plot(x, [r[key] for r in val], marker=".", label=name)
            ax.set_title(title)
            ax.set_xlabel("environment steps (M)")
    axes[0].set_ylabel("validation SR (128 episodes, 16 unseen maps)")
    for ax in axes:
        ax.axhline(0.9, color="grey", lw=0.8, ls="--")
        ax.grid(alpha=0.3)
        ax.legend()
    fig.suptitle("PPO from the DAgger checkpoint (trainer/train_ppo.py)")
    fig.tight_layout()
    out = os.path.join(folder, "ppo_curve.png")
    fig.savefig(out, dpi=110)
    print(out)
    return 0


if __name__ == "__main__":
    sys.exit(main(sys.argv[1] if len(sys.argv) > 1 else "weights/lidar_agent"))
