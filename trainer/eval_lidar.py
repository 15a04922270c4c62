#!/usr/bin/env python3
"""Closed-loop evaluation of the lidar agent on maps never used in training.

    python trainer/eval_lidar.py \
        --checkpoint weights/lidar_agent --out /tmp/lidar_eval

runs, on the episodes `policy-tools sim --seed 900000 --generate 50 --episodes 500` runs
(world i % 50, task and noise from sim::run's substreams of the seed): (a) the PyTorch f32 agent
through the binding, (b) the quantised blob through the deployed path (sim::run, what
`policy-tools sim --blob` runs: host link, firmware-bridge's controller with the supervisor,
policy-core), (c) (b) with 5 % of the link's packets dropped and 5 % corrupted, and the sim's
expert; and the per-step action agreement of (a) and policy-core on (a)'s states
(navsim.replay_blob, previous action teacher-forced). Writes a.json, b.json, c.json,
expert.json, agreement.json and table.md into --out.
"""

from __future__ import annotations

import argparse
import json
import math
import os
import sys
from typing import Dict, List

import numpy as np
import torch
from safetensors.torch import load_file

sys.path.insert(0, os.path.dirname(os.path.abspath(__file__)))

EVAL_SEED = 900_000
EVAL_MAPS = 50


def load_agent(folder: str):
    from model import NavigationAgent
    with open(os.path.join(folder, "config.json")) as f:
        cfg = json.load(f)
    agent = NavigationAgent(cfg)
    agent.load_state_dict(load_file(os.path.join(folder, "checkpoint.safetensors")))
    return agent.eval()


def estimate(values) -> str:
    v = np.asarray(values, dtype=np.float64)
    half = 1.96 * v.std(ddof=1) / math.sqrt(len(v)) if len(v) > 1 else 0.0
    return f"{v.mean():.3f} ± {half:.3f}"


def at_rest(r: dict) -> bool:
    """Success where the robot comes to rest after its stop (the issue-27 measure; sim's
    `success_at_rest`). Reports from before sim had the field count the stop decision."""
    return r.get("success_at_rest", r["success"])


def spl_at_rest(r: dict) -> float:
    """SPL with success at rest (the path length is the one up to the stop decision: the
    coast adds the few centimetres `rest_distance` differs by)."""
    if not at_rest(r):
        return 0.0
    return r["geodesic"] / max(r["path_length"], r["geodesic"])


def row(name: str, results: List[dict]) -> str:
    return (f"| {name} | {len(results)} | {estimate([at_rest(r) for r in results])} | "
            f"{estimate([r['success'] for r in results])} | "
            f"{estimate([spl_at_rest(r) for r in results])} | {estimate([r['sct'] for r in results])} | "
            f"{np.mean([r['contacts'] for r in results]):.3f} | "
            f"{np.mean([r['contacts'] > 0 for r in results]):.3f} |")


def results_of(path: str) -> List[dict]:
    with open(path) as f:
        data = json.load(f)
    if isinstance(data, dict):  # a policy-tools sim report
        return data["episodes"]
    return data


def failures(name: str, results: List[dict]) -> str:
    """How the failed episodes (at rest) ended: at the step limit, or stopped outside the
    radius; and how far the robot coasted after its stop."""
    failed = [r for r in results if not at_rest(r)]
    cut = [r for r in failed if not r["stopped"]]
    short = [r.get("rest_distance", r["final_distance"]) for r in failed if r["stopped"]]
    near = sum(d < 0.5 for d in short)
    median = f", median {np.median(short):.2f} m, {near} within 0.5 m" if short else ""
    coast = [r["rest_distance"] - r["final_distance"] for r in results
             if r["stopped"] and "rest_distance" in r]
    moved = (f"; rest minus stop-decision distance: median {np.median(coast) * 100:+.1f} cm, "
             f"range {min(coast) * 100:+.1f} to {max(coast) * 100:+.1f} cm") if coast else ""
    return (f"{name} failures at rest: {len(failed)}; at the step limit {len(cut)}; stopped "
            f"outside the success radius {len(short)}{median}{moved}")


def table(folder: str, agreement: str) -> str:
    lines = ["| agent | episodes | SR at rest | SR at the stop decision | SPL at rest | SCT | "
             "contacts / episode | episodes with contact |",
             "| --- | --- | --- | --- | --- | --- | --- | --- |"]
    for name, file in [("(a) PyTorch f32 agent, binding", "a.json"),
                       ("(b) blob: policy-core + firmware-bridge, supervisor on", "b.json"),
                       ("(c) (b) with 5 % link drop and 5 % corruption", "c.json"),
                       ("expert (privileged, reference)", "expert.json")]:
        p = os.path.join(folder, file)
        if os.path.exists(p):
            lines.append(row(name, results_of(p)))
    lines.append("")
    lines.append(f"Per-step action agreement (a) vs policy-core on (a)'s states: {agreement}")
    for name, file in [("(b)", "b.json"), ("(c)", "c.json")]:
        p = os.path.join(folder, file)
        if os.path.exists(p):
            lines.append(failures(name, results_of(p)))
    return "\n".join(lines)


def write_trace(logs, agent, path: str) -> int:
    """(a)'s states in the verify trace format (weights/README.md section 4), features f16."""
    from safetensors.torch import save_file
    steps = [(log, k, s) for log in logs for k, s in enumerate(log.steps)]
    t = len(steps)
    b = agent.config["tokens"]
    feats = np.zeros((t, b, 1), dtype=np.float16)
    tensors: Dict[str, np.ndarray] = {
        "odometry": np.zeros((t, 5), np.float32), "episode_start": np.zeros(t, np.uint8),
        "goal": np.zeros((t, 2), np.float32), "prev_action": np.zeros(t, np.int64),
        "reset": np.zeros(t, np.uint8), "odom_input": np.zeros((t, 5), np.float32),
        "goal_input": np.zeros((t, 3), np.float32),
    }
    for i, (log, k, s) in enumerate(steps):
        feats[i, :, 0] = s.ranges
        tensors["odometry"][i] = s.odometry
        tensors["episode_start"][i] = k == 0
        tensors["goal"][i] = log.goal
        tensors["prev_action"][i] = s.prev_action
        tensors["reset"][i] = s.reset
        tensors["odom_input"][i] = s.odom_input
        tensors["goal_input"][i] = s.goal_input
    # The trainer's outputs on the f16 features the trace carries, hidden teacher-forced per
    # episode segment as verify replays it.
    logits = np.zeros((t, agent.num_actions), np.float32)
    aux = np.zeros((t, 2), np.float32)
    value = np.zeros((t, 1), np.float32)
    hidden = np.zeros((t, agent.num_layers, agent.hidden_size), np.float32)
    h = agent.initial_hidden()
    with torch.no_grad():
        for i, (log, k, s) in enumerate(steps):
            if s.clear:
                h = agent.initial_hidden()
            lg, ax, v, h = agent.step(torch.from_numpy(feats[i].astype(np.float32)),
                                      torch.from_numpy(s.odom_input), s.prev_action,
                                      torch.from_numpy(s.goal_input), h)
            logits[i], aux[i], hidden[i] = lg.numpy(), ax.numpy(), h.numpy()
            if v is not None:
                value[i] = v.numpy()
    tensors.update(logits=logits, aux_goal=aux, hidden=hidden)
    if agent.value_head is not None:
        tensors["value"] = value
    out = {k: torch.from_numpy(np.ascontiguousarray(v)) for k, v in tensors.items()}
    out["features"] = torch.from_numpy(feats)
    save_file(out, path, metadata={"source": "eval_lidar.py (a)"})
    return t


def deployed(worlds, blob: bytes, args) -> None:
    """(b) and (c): the blob through sim::run's deployed path."""
    for name, drop, corrupt, png in [("b", 0.0, 0.0, args.png), ("c", 0.05, 0.05, None)]:
        if png:
            os.makedirs(png, exist_ok=True)
        report = worlds.run_deployed(blob, args.seed, args.episodes, drop, corrupt,
                                     png, 12 if png else 0)
        with open(os.path.join(args.out, f"{name}.json"), "w") as f:
            f.write(report)
        print(f"({name}) done", flush=True)


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    ap.add_argument("--checkpoint", help="folder with checkpoint.safetensors + config.json")
    ap.add_argument("--out", required=True)
    ap.add_argument("--episodes", type=int, default=500)
    ap.add_argument("--seed", type=int, default=EVAL_SEED)
    ap.add_argument("--maps", type=int, default=EVAL_MAPS)
    ap.add_argument("--batch", type=int, default=100, help="episodes in lock-step")
    ap.add_argument("--blob", help="the quantised checkpoint, for (b), (c) and the agreement")
    ap.add_argument("--png", help="a folder for pictures of (b)'s first episodes")
    ap.add_argument("--fixture", help="write a verify fixture trace of (a)'s first episodes "
                    "with a reset here (trace.safetensors)")
    ap.add_argument("--fixture-steps", type=int, default=400)
    ap.add_argument("--part", choices=["all", "a", "deployed"], default="all",
                    help="a: (a), the agreement, the fixture and the expert; deployed: (b), (c)")
    ap.add_argument("--table", action="store_true", help="print the table from --out")
    ap.add_argument("--agreement", default="n/a")
    ap.add_argument("--sim-config", help="navsim SimConfig JSON (default: the paper's "
                    "ground-truth positioning, lidar_sim.PAPER_SIM; '{}' is navsim's default "
                    "drifting wheel odometry)")
    args = ap.parse_args(argv)
    if args.table:
        print(table(args.out, args.agreement))
        return 0

    import navsim
    from lidar_sim import PAPER_SIM, run_episodes, run_expert
    torch.set_num_threads(1)
    os.makedirs(args.out, exist_ok=True)
    agent = load_agent(args.checkpoint)
    sim_config = args.sim_config if args.sim_config is not None else json.dumps(PAPER_SIM)
    worlds = navsim.Worlds([args.seed + k for k in range(args.maps)], sim_config)
    with open(os.path.join(args.out, "sim_config.json"), "w") as f:
        f.write(worlds.config_json() + "\n")
    episodes = [(i % args.maps, args.seed, i) for i in range(args.episodes)]
    if args.part == "deployed":
        with open(args.blob, "rb") as f:
            deployed(worlds, f.read(), args)
        return 0
    logs = []
    for a in range(0, len(episodes), args.batch):
        logs += run_episodes(worlds, episodes[a:a + args.batch], agent)
        print(f"(a) {len(logs)} episodes", flush=True)
    with open(os.path.join(args.out, "a.json"), "w") as f:
        json.dump([log.outcome["result"] for log in logs], f)
    with open(os.path.join(args.out, "a_outcomes.json"), "w") as f:
        json.dump([log.outcome for log in logs], f)
    agreement = "n/a"
    if args.blob:
        with open(args.blob, "rb") as f:
            blob = f.read()
        steps = [(k == 0, log.goal, s) for log in logs for k, s in enumerate(log.steps)]
        core = navsim.replay_blob(
            blob,
            np.stack([s.ranges for _, _, s in steps]).astype("<f4").tobytes(),
            np.stack([s.odometry for _, _, s in steps]).astype("<f4").tobytes(),
            np.array([g for _, g, _ in steps], dtype="<f4").tobytes(),
            [st for st, _, _ in steps], [s.prev_action for _, _, s in steps])
        same = sum(int(c == s.greedy) for c, (_, _, s) in zip(core, steps))
        agreement = f"{same} / {len(steps)} = {100.0 * same / len(steps):.2f} %"
        with open(os.path.join(args.out, "agreement.json"), "w") as f:
            json.dump({"steps": len(steps), "equal": same}, f)
        print(f"agreement {agreement}", flush=True)
        if args.part == "all":
            deployed(worlds, blob, args)
    if args.fixture:
        chosen, total = [], 0
        for log in logs:
            if any(s.reset for s in log.steps) and total + len(log.steps) <= args.fixture_steps:
                chosen.append(log)
                total += len(log.steps)
        n = write_trace(chosen, agent, os.path.join(args.fixture, "trace.safetensors"))
        print(f"fixture trace: {len(chosen)} episodes, {n} steps", flush=True)
    expert = []
    for a in range(0, len(episodes), args.batch):
        expert += [o["result"] for o in run_expert(worlds, episodes[a:a + args.batch],
                                                   agent.config["tokens"])]
    with open(os.path.join(args.out, "expert.json"), "w") as f:
        json.dump(expert, f)
    text = table(args.out, agreement)
    with open(os.path.join(args.out, "table.md"), "w") as f:
        f.write(text + "\n")
    print(text)
    return 0


if __name__ == "__main__":
    sys.exit(main())
