#!/usr/bin/env python3
"""How far navsim's wheel odometry drifts over the expert's own episodes: the distance between
where the odometry says the robot ended (relative to the start) and where it truly ended, per
episode, under a sim config (default: navsim's own, drifting odometry). The lidar agent's
README quotes its share above 0.2 m, the success radius.

    python trainer/odometry_drift.py --episodes 40
"""

import argparse
import json
import math
import os
import sys

import numpy as np

sys.path.insert(0, os.path.dirname(os.path.abspath(__file__)))
import navsim  # noqa: E402


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    ap.add_argument("--episodes", type=int, default=40)
    ap.add_argument("--seed", type=int, default=900_000)
    ap.add_argument("--maps", type=int, default=10)
    ap.add_argument("--sim-config", default="{}")
    args = ap.parse_args(argv)
    worlds = navsim.Worlds([args.seed + k for k in range(args.maps)], args.sim_config)
    last = {}

    def follow_expert(slots, ranges, odometry, goal, expert):
        o = np.frombuffer(odometry, dtype="<f4").reshape(len(slots), 5)
        for j, k in enumerate(slots):
            last[k] = o[j].copy()
        return list(expert)

    episodes = [(i % args.maps, args.seed, i) for i in range(args.episodes)]
    out = json.loads(worlds.run(episodes, follow_expert, 72, True))
    errors = []
    for k, o in enumerate(out):
        p = np.array(o["poses"])  # true poses before each step
        x0, y0, t0 = p[0]
        c, s = math.cos(t0), math.sin(t0)
        dx, dy = p[-1, 0] - x0, p[-1, 1] - y0
        truth = (c * dx + s * dy, -s * dx + c * dy)
        errors.append(math.hypot(truth[0] - last[k][0], truth[1] - last[k][1]))
    e = np.array(errors)
    print(json.dumps({"episodes": len(e), "median_m": round(float(np.median(e)), 3),
                      "p90_m": round(float(np.percentile(e, 90)), 3),
                      "share_above_0.2_m": round(float(np.mean(e > 0.2)), 3)}))
    return 0


if __name__ == "__main__":
    sys.exit(main())
