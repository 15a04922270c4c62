#!/usr/bin/env python3
"""Generate parity fixtures: checkpoint (safetensors + .pt), config.json and trace.safetensors.

    python generate_fixtures.py --set small            # committed, -> weights/fixtures/<name>/
    python generate_fixtures.py --set demo             # committed, -> weights/fixtures/demo/
    python generate_fixtures.py --set committed        # both of the above
    python generate_fixtures.py --set paper --kind cap --steps 2000 --out /tmp/paper_cap

Everything is seeded; a run on the same torch/numpy versions rewrites the same tensors.
The trace format is weights/README.md section 4; the episode rules are section 3 (episode.py).
"""

from __future__ import annotations

import argparse
import json
import math
import os
import sys
import time
from dataclasses import dataclass, field
from typing import Dict, List, Optional

import numpy as np
import torch
from safetensors.torch import save_file

REPO = os.path.abspath(os.path.join(os.path.dirname(os.path.abspath(__file__)), ".."))
sys.path.insert(0, os.path.dirname(os.path.abspath(__file__)))
# The trace writer is the package trainers install (`pip install ./python`): one writer.
sys.path.insert(0, os.path.join(REPO, "python"))
from episode import Episode, distance_to_goal  # noqa: E402
from model import NavigationAgent, STOP_ACTION, build_agent, make_config  # noqa: E402
from navpolicy_trace import TraceRecorder  # noqa: E402
from world import FeatureWorld, Robot  # noqa: E402

DEFAULT_OUT = os.path.join(REPO, "weights", "fixtures")

SMALL_DEFAULTS = dict(visual_dim=64, odom_dim=16, action_embed_dim=8, goal_dim=16,
                      num_layers=2, activation="relu", has_value_head=False, reset_radius=2.0)


@dataclass
class FixtureSpec:
    name: str
    seed: int
    steps: int
    config: dict
    goal_range: tuple = (1.0, 3.6)
    max_episode: int = 24


def small(name, seed, kind, steps=80, **kw) -> FixtureSpec:
    cfg_kw = dict(SMALL_DEFAULTS)
    cfg_kw.update(kw)
    return FixtureSpec(name, seed, steps, make_config(kind, **cfg_kw))


SMALL_SET = [
    small("cap_k2", 101, "cap", queries=2, heads=4, tokens=16, embed_dim=32, hidden_size=48),
    small("cap_k4_value", 102, "cap", queries=4, heads=4, tokens=20, embed_dim=32,
          hidden_size=40, has_value_head=True),
    small("pap_k4_dot", 103, "pap", queries=4, score="dot", tokens=25, embed_dim=32,
          hidden_size=32),
    small("pap_k1_cosine", 104, "pap", queries=1, score="cosine", tokens=36, embed_dim=32,
          hidden_size=32, has_value_head=True, steps=64),
    small("pap_k8", 105, "pap", queries=8, score="dot", tokens=16, embed_dim=32, hidden_size=32),
    small("lpr_d4", 106, "lpr", dim=4, tokens=16, embed_dim=32, hidden_size=48, num_layers=1),
    small("lpr_d8", 107, "lpr", dim=8, tokens=25, embed_dim=32, hidden_size=32, steps=72),
    small("pca_c4", 108, "pca", components=4, tokens=20, embed_dim=48, hidden_size=32,
          activation="identity"),
    small("sap", 109, "sap", qk_dim=16, value_dim=4, tokens=16, embed_dim=32, hidden_size=40,
          activation="gelu"),
    small("cap_k1_tanh", 110, "cap", queries=1, heads=2, tokens=16, embed_dim=32,
          hidden_size=40, visual_dim=96, odom_dim=24, action_embed_dim=12, goal_dim=8,
          activation="tanh", num_layers=2, has_value_head=True, reset_radius=1.5),
]

DEMO = FixtureSpec(
    "demo", 200, 200,
    make_config("pap", queries=4, score="dot", tokens=64, embed_dim=64, visual_dim=256,
                odom_dim=64, action_embed_dim=32, goal_dim=64, hidden_size=128, num_layers=2,
                activation="relu", has_value_head=True, reset_radius=2.0),
    goal_range=(1.0, 8.0), max_episode=70)


def paper_spec(args) -> FixtureSpec:
    kind = args.kind
    proj = {}
    if kind == "cap":
        proj = dict(queries=args.queries or 4, heads=args.heads or 4)
    elif kind == "pap":
        proj = dict(queries=args.queries or 4, score=args.score or "dot")
    elif kind == "lpr":
        proj = dict(dim=args.dim or 4)
    elif kind == "pca":
        proj = dict(components=args.components or 8)
    elif kind == "sap":
        proj = dict(qk_dim=args.qk_dim or 64, value_dim=args.value_dim or 4)
    cfg = make_config(kind, **proj)  # paper sizes are the defaults of make_config
    return FixtureSpec(f"paper_{kind}", args.seed, args.steps, cfg, goal_range=(1.0, 8.0),
                       max_episode=90)


# --------------------------------------------------------------------------------------------
# Realistic initialisation: PyTorch default init, then data-dependent rescaling (LSUV-like) so
# that attention is neither flat nor one-hot, the GRU state is non-trivial and logits spread.
# --------------------------------------------------------------------------------------------


def calibration_frames(world: FeatureWorld, rng: np.random.Generator, n: int) -> torch.Tensor:
    robot = Robot(rng, (rng.uniform(-20, 20), rng.uniform(-20, 20), rng.uniform(-math.pi, math.pi)))
    world.new_episode()
    frames = []
    for _ in range(n):
        frames.append(world.render(robot.world_pose()))
        robot.apply(rng.choice([0.0, 0.2, 0.4, 0.7]), float(rng.integers(-3, 4)))
    return torch.from_numpy(np.stack(frames)).float()


def _scale_(t: torch.Tensor, factor: float) -> None:
    with torch.no_grad():
        t.mul_(factor)


def _centered_tokens(frames: torch.Tensor, rng: np.random.Generator, k: int) -> torch.Tensor:
    flat = frames.reshape(-1, frames.shape[-1])
    centered = flat - flat.mean(0)
    idx = rng.choice(flat.shape[0], size=k, replace=False)
    return centered[torch.from_numpy(idx)]


@torch.no_grad()
def realistic_init(model: NavigationAgent, cfg: dict, frames: torch.Tensor,
                   rng: np.random.Generator) -> Dict[str, float]:
    p = model.projector
    kind = cfg["projector"]["kind"]
    e = cfg["embed_dim"]
    stats = {}
    target_score_std = 1.5

    if kind == "cap":
        att = p.attention
        heads, hd = att.num_heads, e // att.num_heads
        p.queries.copy_(_centered_tokens(frames, rng, p.queries.shape[0]) / math.sqrt(e))
        torch.nn.init.normal_(att.in_proj_bias, std=0.05)  # MHA zero-inits its biases
        torch.nn.init.normal_(att.out_proj.bias, std=0.05)
        w, b = att.in_proj_weight, att.in_proj_bias
        q = p.queries @ w[:e].t() + b[:e]
        k = frames @ w[e:2 * e].t() + b[e:2 * e]
        s = torch.einsum("khd,nphd->nhkp", q.reshape(-1, heads, hd),
                         k.reshape(*k.shape[:2], heads, hd)) / math.sqrt(hd)
        factor = target_score_std / s.std(-1).mean().item()
        _scale_(w[:e], factor)
        _scale_(b[:e], factor)
        stats["score_scale"] = factor
    elif kind == "pap" and p.score == "dot":
        p.queries.copy_(_centered_tokens(frames, rng, p.queries.shape[0]) / math.sqrt(e))
        q = p.query_proj(p.queries)
        k = p.key_proj(frames)
        s = torch.einsum("ke,npe->nkp", q, k) / math.sqrt(e)
        factor = target_score_std / s.std(-1).mean().item()
        _scale_(p.query_proj.weight, factor)
        _scale_(p.query_proj.bias, factor)
        stats["score_scale"] = factor
    elif kind == "pap":
        qs = _centered_tokens(frames, rng, p.queries.shape[0])
        qs = qs + 0.3 * qs.norm(dim=-1, keepdim=True) / math.sqrt(e) * torch.randn_like(qs)
        p.queries.copy_(qs / qs.norm(dim=-1, keepdim=True) * math.sqrt(e) * 0.1)
        qn = p.queries / p.queries.norm(dim=-1, keepdim=True)
        kn = frames / frames.norm(dim=-1, keepdim=True)
        cos = torch.einsum("ke,npe->nkp", qn, kn)
        scale = min(max(target_score_std / cos.std(-1).mean().item(), 1.0), 100.0)
        p.logit_scale.fill_(scale)
        stats["logit_scale"] = scale
    elif kind == "sap":
        q, k = p.query(frames), p.key(frames)
        s = q @ k.transpose(1, 2) / math.sqrt(p.qk_dim)
        factor = target_score_std / s.std(-1).mean().item()
        _scale_(p.query.weight, factor)
        _scale_(p.query.bias, factor)
        stats["score_scale"] = factor
    elif kind == "pca":
        flat = frames.reshape(-1, e).double()
        mean = flat.mean(0)
        _, _, vh = torch.linalg.svd(flat - mean, full_matrices=False)
        comps = vh[: p.components.shape[0]]
        signs = torch.sign(comps.gather(1, comps.abs().argmax(1, keepdim=True)))
        p.mean.copy_(mean.float())
        p.components.copy_((comps * signs).float())

    # fc: unit-scale visual vector
    f = p(frames)
    factor = 1.0 / (f - p.fc.bias).std().item()
    _scale_(p.fc.weight, factor)
    stats["fc_scale"] = factor
    f = p(frames)

    # GRU input weights: pre-activations of about unit scale
    n = frames.shape[0]
    a = model.num_actions
    odom = torch.from_numpy(np.stack([
        rng.uniform(-3, 6, n), rng.uniform(-3, 3, n), rng.uniform(-math.pi, math.pi, n),
        rng.uniform(0, 0.7, n), rng.uniform(-3, 3, n)], 1)).float()
    prev = torch.from_numpy(rng.integers(0, a + 1, n)).long()
    goal_phi = rng.uniform(-math.pi, math.pi, n)
    goal = torch.from_numpy(np.stack([rng.uniform(1, 8, n), np.cos(goal_phi),
                                      np.sin(goal_phi)], 1)).float()
    x = torch.cat([f, model.odom_encoder(odom), model.action_embedding(prev),
                   model.goal_encoder(goal)], -1)
    pre = x @ model.memory.weight_ih_l0.t()
    factor = 0.8 / pre.std().item()
    _scale_(model.memory.weight_ih_l0, factor)
    stats["w_ih_scale"] = factor

    # run the sequence to get realistic hidden states, then scale the heads
    h = model.initial_hidden(1)
    tops = []
    for t in range(n):
        _, h = model.memory(x[t:t + 1].unsqueeze(0), h)
        tops.append(h[-1, 0].clone())
    tops = torch.stack(tops)
    stats["hidden_std"] = tops.std().item()
    # The policy head reads the time-varying part of the state: centre the logits over the
    # sequence (through the bias) so that the argmax follows the inputs instead of being fixed
    # by the constant part of h.
    centred = tops - tops.mean(0)
    logits = centred @ model.policy_head.weight.t()
    factor = 2.0 / logits.std(-1).mean().item()
    _scale_(model.policy_head.weight, factor)
    model.policy_head.bias.copy_(-(tops.mean(0) @ model.policy_head.weight.t())
                                 + 0.3 * torch.randn(model.num_actions))
    stats["policy_scale"] = factor
    aux = model.aux_head(tops)
    _scale_(model.aux_head.weight, 2.0 / (aux - model.aux_head.bias).std().item())
    if model.value_head is not None:
        v = model.value_head(tops)
        _scale_(model.value_head.weight, 1.0 / max((v - model.value_head.bias).std().item(), 1e-6))
    return stats


# --------------------------------------------------------------------------------------------
# Closed-loop episodes.
# --------------------------------------------------------------------------------------------


def action_index(i_v: int, w: int) -> int:
    return 7 * i_v + (w + 3)


def goal_seeking_action(odo: np.ndarray, gx: float, gy: float, rng) -> int:
    """A crude go-to-goal controller, used to bias the otherwise untrained policy."""
    dx, dy = gx - float(odo[0]), gy - float(odo[1])
    dist = math.hypot(dx, dy)
    bearing = math.atan2(dy, dx) - float(odo[2])
    bearing = math.atan2(math.sin(bearing), math.cos(bearing))
    w = int(np.clip(round(2.0 * bearing + rng.normal(0, 0.5)), -3, 3))
    if abs(bearing) > 1.2:
        i_v = 0 if rng.random() < 0.5 else 1
    elif dist < 1.0:
        i_v = 1
    else:
        i_v = 3 if rng.random() < 0.7 else 2
    return action_index(i_v, w)


@dataclass
class EpisodeRecord:
    rows: Dict[str, List[np.ndarray]] = field(default_factory=dict)
    reset_step: Optional[int] = None
    started_inside: bool = False
    success: bool = False
    min_margin: float = float("inf")

    def add(self, **kw):
        for k, v in kw.items():
            self.rows.setdefault(k, []).append(v)

    def __len__(self):
        return len(self.rows.get("odometry", []))


def run_episode(model: NavigationAgent, cfg: dict, world: FeatureWorld,
                rng: np.random.Generator, goal_r: float, goal_phi: float, max_len: int,
                mix=(0.4, 0.5, 0.1)) -> EpisodeRecord:
    a = model.num_actions
    actions = cfg["actions"]
    radius = np.float32(cfg["reset_radius"])
    ep = Episode(goal_r, goal_phi, num_actions=a, reset_radius=radius,
                 hidden_shape=(cfg["num_layers"], cfg["hidden_size"]))
    robot = Robot(rng, (rng.uniform(-20, 20), rng.uniform(-20, 20),
                        rng.uniform(-math.pi, math.pi)))
    world.new_episode()
    rec = EpisodeRecord()
    for k in range(max_len):
        odo = robot.odometry()
        checked = not ep.reset_done  # the rule looks at the distance on this step
        inputs = ep.before_step(odo)
        dist = float(distance_to_goal(odo, ep.gx, ep.gy))
        if checked:
            rec.min_margin = min(rec.min_margin, abs(dist - float(radius)))
        if k == 0 and ep.reset_done:
            rec.started_inside = True
        if inputs.reset:
            rec.reset_step = k
        feats = world.render(robot.world_pose())
        logits, aux, value, h = model.step(
            torch.from_numpy(feats).float(), torch.from_numpy(inputs.odom_input),
            ep.prev_action, torch.from_numpy(inputs.goal_input), torch.from_numpy(ep.hidden))
        rec.add(features=feats, odometry=odo, episode_start=np.uint8(k == 0),
                goal=np.array([goal_r, goal_phi], dtype=np.float32),
                prev_action=np.int64(ep.prev_action), reset=np.uint8(inputs.reset),
                odom_input=inputs.odom_input, goal_input=inputs.goal_input,
                logits=logits.numpy().copy(), aux_goal=aux.numpy().copy(),
                hidden=h.numpy().copy())
        if value is not None:
            rec.add(value=value.numpy().copy())

        greedy = int(torch.argmax(logits))
        if dist < 0.5:
            action, rec.success = STOP_ACTION, True
        else:
            u = rng.random()
            if u < mix[0]:
                action = greedy
            elif u < mix[0] + mix[1]:
                action = goal_seeking_action(odo, float(ep.gx), float(ep.gy), rng)
            else:
                action = int(rng.integers(0, a))
        ep.after_step(h.numpy(), action)
        if rec.success:
            break
        robot.apply(*actions[action])
    return rec


def sample_goal(rng, goal_range, radius, want_inside: bool):
    lo, hi = goal_range
    if want_inside:
        r = rng.uniform(max(0.6, lo), float(radius) - 0.3)
    else:
        r = rng.uniform(max(lo, float(radius) + 0.5), hi)
    return np.float32(r), np.float32(rng.uniform(-math.pi, math.pi))


def generate(spec: FixtureSpec, out_dir: str, log=print, make_world=FeatureWorld) -> dict:
    """Writes the fixture; `make_world(rng, tokens, embed_dim)` renders the observations (the
    ViT-like FeatureWorld, or generate_lidar_fixture.py's scans)."""
    torch.manual_seed(spec.seed)
    rng = np.random.default_rng(spec.seed)
    cfg = spec.config
    t0 = time.time()
    model = build_agent(cfg)
    world = make_world(rng, cfg["tokens"], cfg["embed_dim"])
    init_stats = realistic_init(model, cfg, calibration_frames(world, rng, 48), rng)
    model.eval()

    episodes: List[EpisodeRecord] = []
    recorder = TraceRecorder(cfg, max_steps=spec.steps)
    total = 0
    retries = 0
    idx = 0
    while total < spec.steps:
        # every fourth episode past the first starts inside the radius (counts as already reset)
        want_inside = idx % 4 == 3
        while True:
            r, phi = sample_goal(rng, spec.goal_range, cfg["reset_radius"], want_inside)
            rec = run_episode(model, cfg, world, rng, float(r), float(phi), spec.max_episode)
            # no near-tie of the distance test, so f32 rounding cannot flip a reset
            if rec.min_margin > 2e-3:
                break
            retries += 1
        # An accepted episode goes to the recorder step by step, the last one cut at T; the
        # features go straight into its (T, P, E) buffer: at paper size it is 0.8 GB.
        n = min(len(rec), spec.steps - total)
        for k in range(n):
            recorder.step(**{name: rows[k] for name, rows in rec.rows.items()})
        rec.rows.pop("features")
        episodes.append(rec)
        total += len(rec)
        idx += 1

    trace = recorder.arrays()
    t_len = spec.steps
    assert all(v.shape[0] == t_len for v in trace.values())

    os.makedirs(out_dir, exist_ok=True)
    for stale in os.listdir(out_dir):
        if stale not in ("checkpoint.safetensors", "checkpoint.pt", "config.json",
                         "trace.safetensors"):
            raise SystemExit(f"{out_dir}: unexpected file {stale!r}; refusing to mix outputs")
    state = {k: v.detach().clone().contiguous() for k, v in model.state_dict().items()}
    save_file(state, os.path.join(out_dir, "checkpoint.safetensors"), metadata={"format": "pt"})
    torch.save(model.state_dict(), os.path.join(out_dir, "checkpoint.pt"))
    with open(os.path.join(out_dir, "config.json"), "w") as fh:
        json.dump(cfg, fh, indent=2)
        fh.write("\n")

    # summary
    lengths = [min(len(e), max(0, t_len - sum(len(x) for x in episodes[:i])))
               for i, e in enumerate(episodes)]
    n_eps = int(trace["episode_start"].sum())
    n_resets = int(trace["reset"].sum())
    argmax = trace["logits"].argmax(1)
    counts = np.bincount(argmax, minlength=len(cfg["actions"]))
    top2 = np.sort(trace["logits"], 1)[:, -2:]
    follows = [trace["prev_action"][t] == argmax[t - 1] for t in range(1, t_len)
               if not trace["episode_start"][t] and not trace["reset"][t]]
    summary = {
        "fixture": spec.name, "seed": spec.seed, "steps": t_len,
        "tokens": cfg["tokens"], "embed_dim": cfg["embed_dim"],
        "hidden_size": cfg["hidden_size"], "visual_dim": cfg["visual_dim"],
        "num_layers": cfg["num_layers"], "projector": cfg["projector"],
        "activation": cfg["activation"], "has_value_head": cfg["has_value_head"],
        "reset_radius": cfg["reset_radius"],
        "registers": world.registers, "grid": list(world.grid),
        "episodes": n_eps, "resets": n_resets,
        "started_inside": int(sum(e.started_inside for e, n in zip(episodes, lengths) if n)),
        "successes": int(sum(e.success for e, n in zip(episodes, lengths) if n)),
        "episode_lengths": [int(n) for n in lengths if n],
        "retried_episodes": retries,
        "argmax_distinct": int((counts > 0).sum()),
        "argmax_top_share": float(counts.max() / t_len),
        "argmax_counts": {int(i): int(c) for i, c in enumerate(counts) if c},
        "min_top2_gap": float((top2[:, 1] - top2[:, 0]).min()),
        "prev_action_is_previous_argmax": float(np.mean(follows)) if follows else None,
        "hidden_std": float(trace["hidden"].std()),
        "hidden_absmax": float(np.abs(trace["hidden"]).max()),
        "logit_std_over_actions": float(trace["logits"].std(1).mean()),
        "feature_absmax": float(max(np.abs(f.astype(np.float32)).max()
                                    for f in trace["features"])),
        "init": {k: round(v, 5) for k, v in init_stats.items()},
    }
    # One metadata key: safetensors writes several keys in hash order, which would make the
    # file bytes differ between otherwise identical runs. "generator" is the script's path when
    # the committed fixtures were made (it lived in host-tools/ then): kept, so that a fixture
    # made again is byte-identical to the committed one.
    meta = {"fixture": json.dumps({
        "generator": "host-tools/trainer_ref/generate_fixtures.py", "name": spec.name,
        "seed": spec.seed, "episodes": n_eps, "resets": n_resets,
        "registers": world.registers}, sort_keys=True)}
    recorder.save(os.path.join(out_dir, "trace.safetensors"), metadata=meta)
    summary["seconds"] = round(time.time() - t0, 2)
    summary["bytes"] = {f: os.path.getsize(os.path.join(out_dir, f))
                        for f in sorted(os.listdir(out_dir))}
    log(json.dumps(summary))
    return summary


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(description=__doc__,
                                 formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("--set", required=True, choices=["small", "demo", "committed", "paper"])
    ap.add_argument("--out", help="output dir (default weights/fixtures; required for paper)")
    ap.add_argument("--only", action="append", help="generate only the named fixture(s)")
    ap.add_argument("--threads", type=int, default=1)
    ap.add_argument("--summary", help="also write the per-fixture summaries (JSON) here")
    g = ap.add_argument_group("paper set")
    g.add_argument("--kind", default="cap", choices=["cap", "pap", "lpr", "pca", "sap"])
    g.add_argument("--steps", type=int, default=2000)
    g.add_argument("--seed", type=int, default=1000)
    g.add_argument("--queries", type=int)
    g.add_argument("--heads", type=int)
    g.add_argument("--score", choices=["dot", "cosine"])
    g.add_argument("--dim", type=int)
    g.add_argument("--components", type=int)
    g.add_argument("--qk-dim", type=int)
    g.add_argument("--value-dim", type=int)
    args = ap.parse_args(argv)
    torch.set_num_threads(args.threads)

    summaries = []
    if args.set == "paper":
        if not args.out:
            ap.error("--set paper needs --out (the paper-size set is not committed)")
        if os.path.abspath(args.out).startswith(DEFAULT_OUT):
            ap.error("--set paper must not be written into weights/fixtures")
        summaries.append(generate(paper_spec(args), args.out))
    else:
        specs = {"small": SMALL_SET, "demo": [DEMO], "committed": SMALL_SET + [DEMO]}[args.set]
        if args.only:
            unknown = set(args.only) - {s.name for s in specs}
            if unknown:
                ap.error(f"unknown fixture(s) {sorted(unknown)}")
            specs = [s for s in specs if s.name in args.only]
        out = args.out or DEFAULT_OUT
        for spec in specs:
            summaries.append(generate(spec, os.path.join(out, spec.name)))
    if args.summary:
        with open(args.summary, "w") as fh:
            json.dump(summaries, fh, indent=1)
    return 0


if __name__ == "__main__":
    sys.exit(main())
