#!/usr/bin/env python3
"""PPO fine-tuning of the lidar agent in navsim, from the DAgger checkpoint.

    python trainer/train_ppo.py --init weights/fixtures/lidar_agent/checkpoint.safetensors \
        --out RUN --iterations 240 --seed 27

Each iteration runs `--batch-episodes` episodes on the training maps in lock-step through the
binding (`navsim.Worlds.run`: sim's supervised loop, so the supervisor's safety stop acts
during training as on the robot), the agent sampling its action from its softmax. The reward
is the paper's, per step from the binding (`sim-batch`'s `REWARD_*`: 2.5 on success, the
geodesic progress, 0.01 slack, 0.1 per collision). The update is PPO's clipped objective
with GAE over each episode (the step limit counts as the episode's end), on windows of
episode segments from the stored hidden state (as `train_lidar.py` trains), a few epochs
per batch, plus the value head's and the auxiliary head's losses (the paper supervises the
goal head during RL too). The behaviour policy is the softmax of the logits divided by
`--temperature`, and PPO's ratio and entropy are of that same distribution: the DAgger
checkpoint's softmax is wide (its labels were smoothed onto neighbouring turn rates), and
sampling it as it is stops early in most episodes, where the deployed argmax succeeds. The first `--value-warmup` iterations train only the value and
auxiliary heads: the DAgger checkpoint's value head learnt another return.

Odometry as a robot has it: every iteration draws its episodes' odometry from a pool of
configurations made once from the seed: the paper's exact positioning, navsim's default
drift (2 % scale noise per tick, 0.005 rad/s yaw bias), and drifts drawn around it.
Validation runs both protocols of the evaluation on maps used neither here nor there: the
paper's simulation (exact positioning, 0.2 m) and its real robot (navsim's drifting
odometry, 1 m); the kept checkpoint is the best mean of the two.

Everything is scheduled by iteration (the learning rate falls linearly to a tenth over
`--iterations`), so the same seed on the same machine gives the same run.
"""

from __future__ import annotations

import argparse
import json
import os
import sys
import time
from typing import List

import numpy as np
import torch
import torch.nn.functional as F

sys.path.insert(0, os.path.dirname(os.path.abspath(__file__)))
import navsim  # noqa: E402
from lidar_sim import PAPER_SIM, EpisodeLog, run_episodes  # noqa: E402
from model import NavigationAgent  # noqa: E402
from train_lidar import (TRAIN_EPISODE_SEED, VALIDATION_MAP_SEED, Segment,  # noqa: E402
                         save_checkpoint, sequence_forward, summarize, windows_of)

# navsim's default wheel odometry (sim/src/config.rs OdometryConfig::default).
DEFAULT_DRIFT = {"scale_std": 0.02, "yaw_bias": 0.005}
# The paper's real-robot protocol: drifting odometry, success within 1 m.
REAL_ROBOT = {"episode": {"success_radius": 1.0}}


def odometry_pool(rng: np.random.Generator, size: int) -> List[dict]:
    """The training episodes' odometry: exact, the default drift, and `size - 2` drawn around
    it (scale noise 1-3 %, yaw bias 0-0.01 rad/s of either sign)."""
    pool = [{"scale_std": 0.0, "yaw_bias": 0.0}, dict(DEFAULT_DRIFT)]
    while len(pool) < size:
        pool.append({"scale_std": round(float(rng.uniform(0.01, 0.03)), 4),
                     "yaw_bias": round(float(rng.uniform(0.0, 0.01) * rng.choice([-1, 1])), 5)})
    return pool


def episode_segments(log: EpisodeLog, window: int) -> List[Segment]:
    """train_lidar's windows of `log`, labelled with the action taken (the returns are
    `annotate`'s, later)."""
    out = windows_of(log, window, np.zeros(len(log.steps), np.float32))
    for seg in out:
        steps = log.steps[seg.start:seg.start + len(seg)]
        seg.label = np.array([s.action for s in steps], dtype=np.int64)
    return out


def pad(batch: List[Segment], field: str) -> torch.Tensor:
    t_max = max(len(s) for s in batch)
    out = np.zeros((t_max, len(batch)), dtype=np.float32)
    for j, s in enumerate(batch):
        out[:len(s), j] = getattr(s, field)
    return torch.from_numpy(out)


@torch.no_grad()
def annotate(agent: NavigationAgent, episodes: List[List[Segment]], logs: List[EpisodeLog],
             gamma: float, lam: float, temperature: float, chunk: int = 64) -> None:
    """Sets each window's `old_logp` (of the action taken) and `value` under the collecting
    policy, then GAE's `adv` and the value target `ret` per episode."""
    flat = [s for ep in episodes for s in ep]
    for i in range(0, len(flat), chunk):
        batch = flat[i:i + chunk]
        logits, value, *_ = sequence_forward(agent, batch)
        logp = F.log_softmax(logits / temperature, dim=-1)
        for j, s in enumerate(batch):
            n = len(s)
            act = torch.from_numpy(s.label)
            s.old_logp = logp[:n, j].gather(-1, act[:, None])[:, 0].numpy().copy()
            s.value = value[:n, j].numpy().copy()
    for segs, log in zip(episodes, logs):
        rewards = np.asarray(log.outcome["rewards"], dtype=np.float64)
        values = np.concatenate([s.value for s in segs]).astype(np.float64)
        adv = np.zeros_like(rewards)
        acc = 0.0
        for t in range(len(rewards) - 1, -1, -1):
            nxt = values[t + 1] if t + 1 < len(rewards) else 0.0
            acc = rewards[t] + gamma * nxt - values[t] + gamma * lam * acc
            adv[t] = acc
        ret = adv + values
        for s in segs:
            s.adv = adv[s.start:s.start + len(s)].astype(np.float32)
            s.ret = ret[s.start:s.start + len(s)].astype(np.float32)


def ppo_update(agent, opt, flat: List[Segment], args, rng, policy_on: bool) -> dict:
    advs = np.concatenate([s.adv for s in flat])
    mean, std = float(advs.mean()), float(advs.std() + 1e-8)
    stats = {"pg": [], "v": [], "aux": [], "ent": [], "kl": [], "clip": []}
    for _ in range(args.epochs):
        order = rng.permutation(len(flat))
        for i in range(0, len(order), args.minibatch):
            batch = [flat[k] for k in order[i:i + args.minibatch]]
            logits, value, aux, label, ret, aux_goal, near, mask = sequence_forward(agent, batch)
            adv = (pad(batch, "adv") - mean) / std
            old = pad(batch, "old_logp")
            logp_all = F.log_softmax(logits / args.temperature, dim=-1)
            logp = logp_all.gather(-1, label[..., None])[..., 0]
            ratio = torch.exp(logp - old)
            pg = -torch.min(ratio * adv, ratio.clamp(1 - args.clip, 1 + args.clip) * adv)
            ent = -(logp_all.exp() * logp_all).sum(-1)
            m = mask
            n = m.sum()
            loss_pg = (pg * m).sum() / n
            loss_ent = (ent * m).sum() / n
            loss_v = (((value - ret) ** 2) * m).sum() / n
            w = m * (1.0 + (args.near_goal_weight - 1.0) * near)
            loss_aux = (((aux - aux_goal) ** 2).sum(-1) * w).sum() / w.sum()
            loss = args.value_coef * loss_v
            if policy_on:
                loss = loss + args.aux_weight * loss_aux + loss_pg - args.entropy * loss_ent
            opt.zero_grad()
            loss.backward()
            if not policy_on:
                # The warm-up fits the value head alone: the value loss through the shared
                # GRU would move the policy before the value can be trusted.
                for name, p in agent.named_parameters():
                    if not name.startswith("value_head.") and p.grad is not None:
                        p.grad = None
            torch.nn.utils.clip_grad_norm_(agent.parameters(), args.max_grad_norm)
            opt.step()
            with torch.no_grad():
                stats["pg"].append(loss_pg.item())
                stats["v"].append(loss_v.item())
                stats["aux"].append(loss_aux.item())
                stats["ent"].append(loss_ent.item())
                stats["kl"].append(float(((old - logp) * m).sum() / n))
                stats["clip"].append(float((((ratio - 1).abs() > args.clip).float() * m).sum() / n))
    return {k: round(float(np.mean(v)), 5) for k, v in stats.items()}


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    ap.add_argument("--out", required=True)
    ap.add_argument("--init", required=True, help="the DAgger checkpoint.safetensors")
    ap.add_argument("--config", help="its config.json (default: beside --init)")
    ap.add_argument("--iterations", type=int, default=300)
    ap.add_argument("--seed", type=int, default=27)
    ap.add_argument("--maps", type=int, default=300, help="training maps gen1..genN")
    ap.add_argument("--batch-episodes", type=int, default=64)
    ap.add_argument("--max-steps", type=int, default=200,
                    help="the step limit of training episodes (the evaluation keeps the sim's)")
    ap.add_argument("--odometry-pool", type=int, default=8)
    ap.add_argument("--window", type=int, default=32, help="BPTT window (steps)")
    ap.add_argument("--epochs", type=int, default=2)
    ap.add_argument("--minibatch", type=int, default=32, help="windows per gradient step")
    ap.add_argument("--lr", type=float, default=1e-4)
    ap.add_argument("--gamma", type=float, default=0.99)
    ap.add_argument("--lam", type=float, default=0.95)
    ap.add_argument("--clip", type=float, default=0.2)
    ap.add_argument("--entropy", type=float, default=0.003)
    ap.add_argument("--value-coef", type=float, default=0.5)
    ap.add_argument("--aux-weight", type=float, default=1.0)
    ap.add_argument("--near-goal-weight", type=float, default=5.0)
    ap.add_argument("--max-grad-norm", type=float, default=0.5)
    ap.add_argument("--value-warmup", type=int, default=5,
                    help="iterations that train only the value head")
    ap.add_argument("--validate-every", type=int, default=10, help="iterations")
    ap.add_argument("--validation-episodes", type=int, default=128)
    ap.add_argument("--temperature", type=float, default=0.5,
                    help="the behaviour policy's softmax temperature")
    ap.add_argument("--threads", type=int, default=2, help="torch threads for the update")
    ap.add_argument("--collect-threads", type=int, default=1,
                    help="torch threads while the episodes run (batch-of-64 steps: one thread is "
                    "faster, and 2.7x faster beside other work on this 2-core machine)")
    args = ap.parse_args(argv)

    torch.set_num_threads(args.threads)
    torch.manual_seed(args.seed)
    rng = np.random.default_rng(args.seed)
    cfg_path = args.config or os.path.join(os.path.dirname(args.init), "config.json")
    with open(cfg_path) as f:
        cfg = json.load(f)
    agent = NavigationAgent(cfg)
    from safetensors.torch import load_file
    agent.load_state_dict(load_file(args.init))
    os.makedirs(args.out, exist_ok=True)
    logf = open(os.path.join(args.out, "train_log.jsonl"), "w")
    t0 = time.time()

    def log(rec):
        # Wall time is logged, never used to decide anything.
        rec["minutes"] = round((time.time() - t0) / 60.0, 3)
        logf.write(json.dumps(rec) + "\n")
        logf.flush()
        print(json.dumps(rec), flush=True)

    pool = odometry_pool(rng, args.odometry_pool)
    maps = list(range(1, args.maps + 1))
    train_worlds = []
    for odo in pool:
        c = {"odometry": odo, "episode": {"max_steps": args.max_steps}}
        train_worlds.append(navsim.Worlds(maps, json.dumps(c)))
    val_maps = list(range(VALIDATION_MAP_SEED, VALIDATION_MAP_SEED + 16))
    val = {"paper": navsim.Worlds(val_maps, json.dumps(PAPER_SIM)),
           "real": navsim.Worlds(val_maps, json.dumps(REAL_ROBOT))}
    val_episodes = [(i % 16, VALIDATION_MAP_SEED, i) for i in range(args.validation_episodes)]
    log({"event": "start", "params": sum(p.numel() for p in agent.parameters()),
         "args": vars(args), "odometry_pool": pool})

    def validate(it: int) -> float:
        agent.eval()
        torch.set_num_threads(args.collect_threads)
        rec = {"event": "validation", "iter": it}
        for name, worlds in val.items():
            for k, v in summarize(run_episodes(worlds, val_episodes, agent)).items():
                rec[f"{name}_{k}"] = v
        log(rec)
        torch.set_num_threads(args.threads)
        return 0.5 * (rec["paper_sr"] + rec["real_sr"])

    opt = torch.optim.Adam(agent.parameters(), lr=args.lr)
    best = validate(0)
    save_checkpoint(agent, cfg, args.out)
    log({"event": "best", "iter": 0, "score": best})
    for it in range(args.iterations):
        tc = time.time()
        k = int(rng.integers(len(pool)))
        episodes = [(int(rng.integers(len(maps))), TRAIN_EPISODE_SEED + it, j)
                    for j in range(args.batch_episodes)]
        agent.eval()
        torch.set_num_threads(args.collect_threads)
        logs = run_episodes(train_worlds[k], episodes, agent, sample=True, rng=rng,
                            keep_hidden=True, temperature=args.temperature)
        torch.set_num_threads(args.threads)
        collect_s = time.time() - tc
        tt = time.time()
        segs = [episode_segments(lg, args.window) for lg in logs]
        annotate(agent, segs, logs, args.gamma, args.lam, args.temperature)
        for g in opt.param_groups:
            g["lr"] = args.lr * (1.0 - 0.9 * it / max(1, args.iterations - 1))
        agent.train()
        stats = ppo_update(agent, opt, [s for ep in segs for s in ep], args, rng,
                           policy_on=it >= args.value_warmup)
        rec = {"event": "iter", "iter": it, "odometry": k,
               "steps": sum(len(lg.steps) for lg in logs),
               "collect_s": round(collect_s, 1), "train_s": round(time.time() - tt, 1),
               "return": round(float(np.mean([sum(lg.outcome["rewards"]) for lg in logs])), 3),
               **stats}
        rec.update({"rollout_" + k2: v for k2, v in summarize(logs).items() if k2 != "episodes"})
        log(rec)
        done = it + 1
        if done % args.validate_every == 0 or done == args.iterations:
            score = validate(done)
            save_checkpoint(agent, cfg, os.path.join(args.out, "last"))
            if score >= best:
                best = score
                save_checkpoint(agent, cfg, args.out)
                log({"event": "best", "iter": done, "score": score})
    log({"event": "end", "iterations": args.iterations, "best_score": best})
    return 0


if __name__ == "__main__":
    sys.exit(main())
