#!/usr/bin/env python3
"""Train the privileged lidar agent in navsim: imitation of the sim's expert with DAgger.

    cd sim-py && maturin develop --release   # the binding, once
    python trainer/train_lidar.py --out weights/lidar_agent

Each iteration runs a batch of episodes on training maps in lock-step; the executed action is
the expert's with probability beta (decaying to 0 over the first iterations) and the agent's
argmax otherwise, and every visited state is labelled with the expert's action (DAgger). The
episodes go to a buffer; the agent is trained on it over windows of episode segments (a
segment starts at the episode start or at the reset near the goal, where the hidden state is
zero; later windows start from the hidden state stored at collection):

- cross-entropy against the expert's action, smoothed onto the neighbouring turn rates at the
  same speed (`--neighbour-share`; the stop action keeps a hard label, weighted
  `--stop-weight`), steps in the last metre to the goal weighted `--near-goal-weight`;
- the auxiliary head regresses where the goal is in the robot frame by odometry
  (`aux_target`: direction, and a length that resolves the last metre), weighted the same way:
  deciding the stop needs the distance to a few centimetres;
- the value head regresses the discounted return of the paper's reward (0.1 x).

The simulation protocol is the paper's (ground-truth positioning, `lidar_sim.PAPER_SIM`);
`--train-success-radius` narrows the training episodes' success radius, and with it the
expert's stop radius (3/4 of it), so that the agent learns to stop with a margin inside the
protocol's 0.2 m. Validation runs the agent alone, under the protocol, on maps used neither
here nor in the evaluation. Map seeds: training 1..maps, validation 800000.., the
evaluation's 900000.. (README).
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
from safetensors.torch import save_file

sys.path.insert(0, os.path.dirname(os.path.abspath(__file__)))
import navsim  # noqa: E402
from lidar_sim import PAPER_SIM, EpisodeLog, run_episodes  # noqa: E402
from model import NavigationAgent, make_config  # noqa: E402

VALIDATION_MAP_SEED = 800_000
TRAIN_EPISODE_SEED = 1_000_000
GAMMA = 0.99
# Label smoothing: the expert's turn choice flips between neighbouring turn rates on small
# changes of the state; this share of the label goes to each neighbour at the same speed.
NEIGHBOUR_SHARE = 0.1
# The auxiliary target (the goal in the robot frame, from the odometry; `aux_target`) resolves
# distances of the order of this length.
AUX_NEAR_M = 0.5
# Steps closer than this to the goal (by odometry) weigh `--near-goal-weight` times in the
# imitation loss: the last metre decides success (stop within 0.2 m, not at 0.4 m).
NEAR_GOAL_M = 1.0


def agent_config(args) -> dict:
    return make_config("lidar", tokens=args.beams, visual_dim=args.visual_dim,
                       odom_dim=args.odom_dim, action_embed_dim=args.action_embed_dim,
                       goal_dim=args.goal_dim, hidden_size=args.hidden, num_layers=2,
                       activation="relu", has_value_head=True, reset_radius=2.0,
                       channels=args.channels, kernels=args.kernels, strides=args.strides)


class Segment:
    """Consecutive steps of one episode segment and the hidden state they start from: zero at
    a segment start, else the state the agent had there when the episode was collected (the
    stored-state form of truncated backpropagation through time)."""

    def __init__(self, steps, returns, h0, goal):
        self.h0 = np.asarray(h0, dtype=np.float32)
        self.ranges = np.stack([s.ranges for s in steps]).astype(np.float32)
        self.odom = np.stack([s.odom_input for s in steps]).astype(np.float32)
        self.goal = np.stack([s.goal_input for s in steps]).astype(np.float32)
        self.prev = np.array([s.prev_action for s in steps], dtype=np.int64)
        self.label = np.array([s.expert for s in steps], dtype=np.int64)
        self.ret = np.asarray(returns, dtype=np.float32)
        d = np.stack([goal_in_robot_frame(s.odometry, goal) for s in steps])
        self.aux = aux_target(d)
        self.near = (np.linalg.norm(d, axis=-1) < NEAR_GOAL_M).astype(np.float32)

    def __len__(self):
        return len(self.label)


def goal_in_robot_frame(odometry, goal) -> np.ndarray:
    """Where the goal is from the robot, as its odometry says (x forward, y left, m). `goal`
    is the polar goal (r, phi) from the start, `odometry` x, y, theta relative to the start."""
    r, phi = goal
    dx = r * np.cos(phi) - odometry[0]
    dy = r * np.sin(phi) - odometry[1]
    c, s = np.cos(odometry[2]), np.sin(odometry[2])
    return np.array([c * dx + s * dy, -s * dx + c * dy], dtype=np.float32)


def aux_target(d: np.ndarray) -> np.ndarray:
    """The auxiliary head's target for the goal vector `d` (..., 2): its direction, with a
    length d / (d + AUX_NEAR_M) that saturates far away and resolves the last metre finely,
    where the agent must tell 0.15 m (stop) from 0.4 m (not yet)."""
    n = np.linalg.norm(d, axis=-1, keepdims=True)
    return (d / (n + AUX_NEAR_M)).astype(np.float32)


def soft_targets(num_actions: int, stop: int, share: float) -> torch.Tensor:
    """(A, A): row a is the training target for expert action a: 1 - (its neighbours' shares)
    on a, `share` on each neighbouring turn rate at the same speed (7 turn rates per speed,
    PAPER_ACTIONS' order); the stop action neither gives nor takes any."""
    t = torch.zeros(num_actions, num_actions)
    for a in range(num_actions):
        if a == stop:
            t[a, a] = 1.0
            continue
        row, col = divmod(a, 7)
        near = [row * 7 + c for c in (col - 1, col + 1) if 0 <= c < 7 and row * 7 + c != stop]
        for n in near:
            t[a, n] = share
        t[a, a] = 1.0 - share * len(near)
    return t


def windows_of(log: EpisodeLog, window: int, returns) -> List[Segment]:
    """Windows of `log` of at most `window` steps, cut at the episode start and the reset near
    the goal (where the hidden state is zero; later windows start from the stored state), with
    `returns` (one per step) as their targets; `start` is the window's first step in the
    episode. train_ppo.py windows its episodes with this too."""
    cuts = [t for t, s in enumerate(log.steps) if s.clear] + [len(log.steps)]
    out = []
    for a, b in zip(cuts, cuts[1:]):
        for w in range(a, b, window):
            e = min(b, w + window)
            h0 = np.zeros_like(log.steps[w].hidden_in) if w == a else log.steps[w].hidden_in
            seg = Segment(log.steps[w:e], returns[w:e], h0, log.goal)
            seg.start = w
            out.append(seg)
    return out


def segments_of(log: EpisodeLog, window: int) -> List[Segment]:
    rewards = np.asarray(log.outcome["rewards"], dtype=np.float64)
    ret = np.zeros_like(rewards)
    acc = 0.0
    for t in range(len(rewards) - 1, -1, -1):
        acc = rewards[t] + GAMMA * acc
        ret[t] = acc
    return windows_of(log, window, ret)


def sequence_forward(agent: NavigationAgent, batch: List[Segment]):
    """Logits and values of padded segments (T, N, .), one GRU call; mask (T, N)."""
    t_max = max(len(s) for s in batch)
    n = len(batch)
    b = agent.config["tokens"]
    ranges = np.zeros((t_max, n, b), dtype=np.float32)
    odom = np.zeros((t_max, n, 5), dtype=np.float32)
    goal = np.zeros((t_max, n, 3), dtype=np.float32)
    prev = np.full((t_max, n), agent.no_action, dtype=np.int64)
    label = np.zeros((t_max, n), dtype=np.int64)
    ret = np.zeros((t_max, n), dtype=np.float32)
    aux = np.zeros((t_max, n, 2), dtype=np.float32)
    near = np.zeros((t_max, n), dtype=np.float32)
    mask = np.zeros((t_max, n), dtype=np.float32)
    for j, s in enumerate(batch):
        t = len(s)
        ranges[:t, j], odom[:t, j], goal[:t, j] = s.ranges, s.odom, s.goal
        prev[:t, j], label[:t, j], ret[:t, j], mask[:t, j] = s.prev, s.label, s.ret, 1.0
        aux[:t, j], near[:t, j] = s.aux, s.near
    feats = torch.from_numpy(ranges).reshape(t_max * n, b, 1)
    x = torch.cat([
        agent.projector(feats).reshape(t_max, n, -1),
        agent.odom_encoder(torch.from_numpy(odom)),
        agent.action_embedding(torch.from_numpy(prev)),
        agent.goal_encoder(torch.from_numpy(goal)),
    ], dim=-1)
    h0 = torch.from_numpy(np.stack([s.h0 for s in batch], axis=1))
    out, _ = agent.memory(x, h0)
    logits = agent.policy_head(out)
    value = agent.value_head(out)[..., 0]
    return (logits, value, agent.aux_head(out), torch.from_numpy(label), torch.from_numpy(ret),
            torch.from_numpy(aux), torch.from_numpy(near), torch.from_numpy(mask))


def check_sequence_matches_step(agent: NavigationAgent, seg: Segment) -> float:
    """The one-call training forward equals NavigationAgent's step by step (max |d logit|)."""
    with torch.no_grad():
        logits = sequence_forward(agent, [seg])[0]
        h = torch.from_numpy(seg.h0)
        worst = 0.0
        for t in range(len(seg)):
            lg, _, _, h = agent.step(torch.from_numpy(seg.ranges[t]).unsqueeze(-1),
                                     torch.from_numpy(seg.odom[t]), int(seg.prev[t]),
                                     torch.from_numpy(seg.goal[t]), h)
            worst = max(worst, float((lg - logits[t, 0]).abs().max()))
    return worst


def summarize(logs: List[EpisodeLog]) -> dict:
    r = [log.outcome["result"] for log in logs]
    return {
        "episodes": len(r),
        "sr": float(np.mean([x["success"] for x in r])),
        "spl": float(np.mean([x["spl"] for x in r])),
        "sct": float(np.mean([x["sct"] for x in r])),
        "contacts": float(np.mean([x["contacts"] for x in r])),
        "steps": float(np.mean([x["steps"] for x in r])),
    }


def save_checkpoint(agent: NavigationAgent, cfg: dict, out: str) -> None:
    os.makedirs(out, exist_ok=True)
    state = {k: v.detach().contiguous().clone() for k, v in agent.state_dict().items()}
    save_file(state, os.path.join(out, "checkpoint.safetensors"), metadata={"format": "pt"})
    with open(os.path.join(out, "config.json"), "w") as f:
        json.dump(cfg, f, indent=1)
        f.write("\n")


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    ap.add_argument("--out", required=True)
    ap.add_argument("--minutes", type=float, default=60.0, help="wall-clock budget")
    ap.add_argument("--seed", type=int, default=16)
    ap.add_argument("--maps", type=int, default=300, help="training maps gen1..genN")
    ap.add_argument("--batch-episodes", type=int, default=32)
    ap.add_argument("--updates", type=int, default=12, help="gradient steps per iteration")
    ap.add_argument("--minibatch", type=int, default=32, help="segments per gradient step")
    ap.add_argument("--buffer", type=int, default=6000, help="episodes kept")
    ap.add_argument("--beta-iters", type=int, default=30,
                    help="beta decays linearly from 1 to 0 over this many iterations")
    ap.add_argument("--max-steps", type=int, default=150,
                    help="the step limit of training episodes (the evaluation keeps the sim's)")
    ap.add_argument("--window", type=int, default=48, help="BPTT window (steps)")
    ap.add_argument("--lr", type=float, default=1e-3)
    ap.add_argument("--stop-weight", type=float, default=2.0)
    ap.add_argument("--validate-every", type=float, default=4.0, help="minutes")
    ap.add_argument("--validation-episodes", type=int, default=64)
    ap.add_argument("--beams", type=int, default=72)
    ap.add_argument("--hidden", type=int, default=128)
    ap.add_argument("--visual-dim", type=int, default=128)
    ap.add_argument("--odom-dim", type=int, default=32)
    ap.add_argument("--action-embed-dim", type=int, default=16)
    ap.add_argument("--goal-dim", type=int, default=32)
    ap.add_argument("--channels", type=int, nargs="+", default=[16, 32, 32])
    ap.add_argument("--kernels", type=int, nargs="+", default=[5, 5, 3])
    ap.add_argument("--strides", type=int, nargs="+", default=[2, 2, 2])
    ap.add_argument("--threads", type=int, default=2)
    ap.add_argument("--aux-weight", type=float, default=1.0,
                    help="weight of the auxiliary loss (the goal in the robot frame)")
    ap.add_argument("--near-goal-weight", type=float, default=3.0)
    ap.add_argument("--train-success-radius", type=float,
                    help="the training episodes' success radius (m), which the expert's stop "
                    "radius (3/4 of it) follows: below the protocol's 0.2 m the agent learns to "
                    "stop with a margin; validation keeps the protocol's")
    ap.add_argument("--neighbour-share", type=float, default=NEIGHBOUR_SHARE)
    ap.add_argument("--sim-config", default=json.dumps(PAPER_SIM),
                    help="navsim SimConfig JSON (default: the paper's ground-truth positioning)")
    ap.add_argument("--init", help="a checkpoint.safetensors to start from")
    args = ap.parse_args(argv)

    torch.set_num_threads(args.threads)
    torch.manual_seed(args.seed)
    rng = np.random.default_rng(args.seed)
    cfg = agent_config(args)
    agent = NavigationAgent(cfg)
    if args.init:
        from safetensors.torch import load_file
        agent.load_state_dict(load_file(args.init))
    os.makedirs(args.out, exist_ok=True)
    log_path = os.path.join(args.out, "train_log.jsonl")
    logf = open(log_path, "w")

    def log(rec):
        rec["minutes"] = round((time.time() - t0) / 60.0, 3)
        logf.write(json.dumps(rec) + "\n")
        logf.flush()
        print(json.dumps(rec), flush=True)

    t0 = time.time()
    sim_config = json.loads(args.sim_config)
    train_config = dict(sim_config)
    train_config["episode"] = {**sim_config.get("episode", {}), "max_steps": args.max_steps}
    if args.train_success_radius is not None:
        train_config["episode"]["success_radius"] = args.train_success_radius
    train_worlds = navsim.Worlds(list(range(1, args.maps + 1)), json.dumps(train_config))
    val_worlds = navsim.Worlds(list(range(VALIDATION_MAP_SEED, VALIDATION_MAP_SEED + 16)),
                               json.dumps(sim_config))
    val_episodes = [(i % 16, VALIDATION_MAP_SEED, i) for i in range(args.validation_episodes)]
    params = sum(p.numel() for p in agent.parameters())
    log({"event": "start", "params": params, "config": cfg, "args": vars(args),
         "world_seconds": round(time.time() - t0, 1)})

    opt = torch.optim.Adam(agent.parameters(), lr=args.lr)
    weight = torch.ones(agent.num_actions)
    weight[3] = args.stop_weight
    targets = soft_targets(agent.num_actions, 3, args.neighbour_share)
    buffer: List[List[Segment]] = []
    budget = args.minutes * 60.0
    best_sr = -1.0
    it = 0
    last_val = -1e9
    checked = False
    while time.time() - t0 < budget:
        beta = max(0.0, 1.0 - it / args.beta_iters)
        tc = time.time()
        episodes = [(int(rng.integers(len(train_worlds))), TRAIN_EPISODE_SEED + it, j)
                    for j in range(args.batch_episodes)]
        agent.eval()
        logs = run_episodes(train_worlds, episodes, agent, expert=True, beta=beta, rng=rng,
                            keep_hidden=True)
        collect_s = time.time() - tc
        steps = sum(len(l.steps) for l in logs)
        agree = np.mean([s.greedy == s.expert for l in logs for s in l.steps])
        for l in logs:
            buffer.append(segments_of(l, args.window))
        del buffer[:-args.buffer]
        if not checked:
            seg = max((s for ep in buffer for s in ep), key=lambda s: float(np.abs(s.h0).sum()))
            worst = check_sequence_matches_step(agent, seg)
            log({"event": "check", "sequence_vs_step_max_abs_logit": worst, "steps": len(seg)})
            assert worst < 1e-4, worst
            checked = True

        tt = time.time()
        # The learning rate falls linearly with the budget spent, to a tenth at the end.
        for g in opt.param_groups:
            g["lr"] = args.lr * (1.0 - 0.9 * min(1.0, (time.time() - t0) / budget))
        agent.train()
        flat = [s for ep in buffer for s in ep]
        losses, accs, aux_losses = [], [], []
        for _ in range(args.updates):
            pick = rng.choice(len(flat), size=min(args.minibatch, len(flat)), replace=False)
            logits, value, aux, label, ret, aux_goal, near, mask = sequence_forward(
                agent, [flat[i] for i in pick])
            m = mask.reshape(-1)
            step_w = m * (1.0 + (args.near_goal_weight - 1.0) * near.reshape(-1))
            flat_label = label.reshape(-1)
            logp = F.log_softmax(logits.reshape(-1, agent.num_actions), dim=-1)
            ce = -(targets[flat_label] * logp).sum(-1) * weight[flat_label]
            loss_pi = (ce * step_w).sum() / step_w.sum()
            loss_v = (((value - ret) ** 2).reshape(-1) * m).sum() / m.sum()
            # Weighted like the imitation loss: the last metre is where the agent must know
            # the distance to a few centimetres (the stop), far away the direction will do.
            loss_aux = (((aux - aux_goal) ** 2).sum(-1).reshape(-1) * step_w).sum() / step_w.sum()
            loss = loss_pi + 0.1 * loss_v + args.aux_weight * loss_aux
            opt.zero_grad()
            loss.backward()
            torch.nn.utils.clip_grad_norm_(agent.parameters(), 1.0)
            opt.step()
            losses.append(loss_pi.item())
            aux_losses.append(loss_aux.item())
            accs.append(float(((logits.argmax(-1) == label).float().reshape(-1) * m).sum()
                              / m.sum()))
        train_s = time.time() - tt
        rec = {"event": "iter", "iter": it, "beta": round(beta, 3), "steps": steps,
               "collect_s": round(collect_s, 1), "train_s": round(train_s, 1),
               "buffer_episodes": len(buffer), "rollout_agreement": round(float(agree), 4),
               "loss": round(float(np.mean(losses)), 4),
               "aux_loss": round(float(np.mean(aux_losses)), 5), "acc": round(float(np.mean(accs)), 4)}
        rec.update({"rollout_" + k: v for k, v in summarize(logs).items() if k != "episodes"})
        log(rec)
        it += 1

        if time.time() - last_val > args.validate_every * 60.0 or time.time() - t0 >= budget:
            last_val = time.time()
            agent.eval()
            v = summarize(run_episodes(val_worlds, val_episodes, agent))
            log({"event": "validation", "iter": it, **v})
            save_checkpoint(agent, cfg, os.path.join(args.out, "last"))
            if v["sr"] >= best_sr:
                best_sr = v["sr"]
                save_checkpoint(agent, cfg, args.out)
                log({"event": "best", "iter": it, "sr": v["sr"]})
    log({"event": "end", "iterations": it, "best_validation_sr": best_sr})
    return 0


if __name__ == "__main__":
    sys.exit(main())
