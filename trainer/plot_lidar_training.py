#!/usr/bin/env python3
"""The learning curve of train_lidar.py runs: validation SR / SPL and the imitation loss and
accuracy against wall-clock minutes, from train_log_run*.jsonl in the folder (runs that each
started from the previous one's checkpoint, chained end to end), else train_log.jsonl.

    python trainer/plot_lidar_training.py weights/lidar_agent
"""

import glob
import json
import os
import sys

import matplotlib

matplotlib.use("Agg")
import matplotlib.pyplot as plt  # noqa: E402


def main(folder: str) -> int:
    files = sorted(glob.glob(os.path.join(folder, "train_log_run*.jsonl"))) or \
        [os.path.join(folder, "train_log.jsonl")]
    recs, offset, starts = [], 0.0, []
    for path in files:
        with open(path) as f:
            run = [json.loads(line) for line in f if line.strip()]
        starts.append(offset)
        for r in run:
            r["minutes"] = r.get("minutes", 0.0) + offset
        offset = max(r["minutes"] for r in run)
        recs += run
    it = [r for r in recs if r["event"] == "iter"]
    val = [r for r in recs if r["event"] == "validation"]
    fig, (ax1, ax2) = plt.subplots(1, 2, figsize=(11, 4))
    ax1.plot([r["minutes"] for r in val], [r["sr"] for r in val], "o-", label="validation SR")
    ax1.plot([r["minutes"] for r in val], [r["spl"] for r in val], "s-", label="validation SPL")
    ax1.plot([r["minutes"] for r in it], [r["beta"] for r in it], ":", color="gray",
             label="DAgger beta")
    for x in starts[1:]:
        ax1.axvline(x, color="k", lw=0.5, alpha=0.4)
        ax2.axvline(x, color="k", lw=0.5, alpha=0.4)
    ax1.set_xlabel("minutes (runs chained; vertical lines: restarts)")
    ax1.set_ylim(0, 1.02)
    ax1.grid(alpha=0.3)
    ax1.legend(loc="lower right")
    ax1.set_title("closed loop, unseen validation maps")
    ax2.plot([r["minutes"] for r in it], [r["loss"] for r in it], label="cross-entropy")
    ax2.set_xlabel("minutes")
    ax2.set_ylabel("loss")
    ax3 = ax2.twinx()
    ax3.plot([r["minutes"] for r in it], [r["rollout_agreement"] for r in it], color="C2",
             label="agent = expert on visited states")
    ax3.set_ylim(0, 1)
    ax2.grid(alpha=0.3)
    ax2.set_title("imitation of the expert (DAgger)")
    fig.legend(loc="lower center", ncol=3, fontsize=8)
    fig.tight_layout(rect=(0, 0.08, 1, 1))
    out = os.path.join(folder, "learning_curve.png")
    fig.savefig(out, dpi=90)
    print(out)
    return 0


if __name__ == "__main__":
    sys.exit(main(sys.argv[1]))
