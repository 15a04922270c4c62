"""Writes the lidar-agent fixture, weights/fixtures/lidar_cnn: a checkpoint of the `lidar`
projector kind and its trace, the way generate_fixtures.py writes the ViT ones (same seeded
init, episodes and file layout), with scans in place of ViT features.

The scans come from a field of round pillars (a stand-in for the sim's worlds, which the
trainer reaches through the binding; a fixture only needs plausible, seeded ranges): beam i at
-pi + (i + 0.5) 2pi / B in the robot frame, no return = the max range, rounded to the link's
millimetres (`model.link_ranges`), then stored as the trace's f16 features. The model steps on
exactly the stored f16 values, so `policy-tools verify` replays what the trainer saw.

    python trainer/generate_lidar_fixture.py
"""

from __future__ import annotations

import argparse
import math
import os
import sys

import numpy as np
import torch

sys.path.insert(0, os.path.dirname(os.path.abspath(__file__)))
from generate_fixtures import DEFAULT_OUT, SMALL_DEFAULTS, FixtureSpec, generate  # noqa: E402
from model import link_ranges, make_config  # noqa: E402

MAX_RANGE = 8.0  # the sim lidar's default (sim/src/config.rs)


class PillarWorld:
    """Round pillars on a jittered 3 m grid over the area the fixture's robots start in."""

    def __init__(self, rng: np.random.Generator, tokens: int, embed_dim: int,
                 spacing: float = 3.0, extent: float = 40.0):
        if embed_dim != 1:
            raise ValueError(f"a lidar scan has embed_dim 1, not {embed_dim}")
        self.beams = tokens
        self.registers = 0
        self.grid = (tokens, 1)
        n = int(2 * extent / spacing)
        centres = (np.stack(np.meshgrid(np.arange(n), np.arange(n)), -1).reshape(-1, 2)
                   * spacing - extent + spacing / 2)
        keep = rng.random(len(centres)) < 0.6
        jitter = rng.uniform(-0.8, 0.8, (len(centres), 2))
        self.centres = (centres + jitter)[keep]
        self.radii = rng.uniform(0.2, 0.6, len(self.centres))

    def new_episode(self) -> None:
        pass  # a static world

    def render(self, pose) -> np.ndarray:
        """The (B, 1) scan at a world pose (x, y, heading), f16."""
        x, y, heading = pose
        angles = heading - math.pi + (np.arange(self.beams) + 0.5) * 2 * math.pi / self.beams
        d = np.stack([np.cos(angles), np.sin(angles)], 1)  # (B, 2)
        rel = self.centres - np.array([x, y])  # (N, 2)
        along = d @ rel.T  # (B, N)
        dist2 = (rel ** 2).sum(1)
        disc = along ** 2 - dist2 + self.radii ** 2
        hit = np.where(disc >= 0, along - np.sqrt(np.maximum(disc, 0)), np.inf)
        hit = np.where(along > 0, np.maximum(hit, 0.0), np.inf)
        ranges = np.minimum(hit.min(1), MAX_RANGE)
        scan = link_ranges(torch.from_numpy(ranges)).numpy()
        return scan.reshape(self.beams, 1).astype(np.float16)


LIDAR = FixtureSpec(
    "lidar_cnn", 111, 80,
    make_config("lidar", tokens=72, channels=[8, 8, 16], kernels=[5, 5, 3], strides=[2, 2, 2],
                **dict(SMALL_DEFAULTS, hidden_size=40, has_value_head=True)))


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(description=__doc__,
                                 formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("--out", default=DEFAULT_OUT, help="parent dir (default weights/fixtures)")
    ap.add_argument("--threads", type=int, default=1)
    args = ap.parse_args(argv)
    torch.set_num_threads(args.threads)
    generate(LIDAR, os.path.join(args.out, LIDAR.name), make_world=PillarWorld)
    return 0


if __name__ == "__main__":
    sys.exit(main())
