#!/usr/bin/env python3
"""Save a contract-layout fixture checkpoint the way a habitat-baselines-style trainer would.

    python habitat_layout.py            # -> weights/habitat/ from weights/fixtures/cap_k4_value/

The tensors are the committed fixture's, unchanged in value; only their names, the row order of
the previous-action embedding and the file's wrapping differ, so `policy-tools quantize
--names weights/names/habitat_baselines.toml` of any file here must write the same blob bytes
as `quantize` of the fixture's own checkpoint (host-tools/tests/trainer_layouts.rs).

Files written (all seeded; rerunning rewrites the same tensors):

- `checkpoint.pth`: `torch.save` of `{"state_dict", "optim_state", "lr_sched_state", "config",
  "extra_state"}`, the dict habitat-baselines' `PPOTrainer.save_checkpoint` writes
  (habitat-baselines/habitat_baselines/rl/ppo/ppo_trainer.py), with an Adam state of one seeded
  step and a plain-dict config (habitat's is an OmegaConf object; navpolicy never reads it);
- `checkpoint_ddp.pth`: `{"model_state_dict", "config"}` with DDP's `module.` before every
  name (a `DistributedDataParallel` wrapper saved without unwrapping);
- `checkpoint_ppo.pth`: `{"state_dict", "config"}` of the PPO agent itself, whose names carry
  `actor_critic.` (older habitat-baselines saved `self.agent.state_dict()`);
- `checkpoint.safetensors`: the habitat names in safetensors, with one metadata key.
"""

from __future__ import annotations

import argparse
import json
import os
from typing import Dict

import torch
from safetensors.torch import load_file, save_file

REPO = os.path.abspath(os.path.join(os.path.dirname(os.path.abspath(__file__)), ".."))
SOURCE = os.path.join(REPO, "weights", "fixtures", "cap_k4_value")
OUT = os.path.join(REPO, "weights", "habitat")
SEED = 1701

# Contract module -> the module of a habitat-baselines-style actor-critic. The first four are
# habitat-baselines' own names (see weights/names/habitat_baselines.toml for the files); the
# others are modules habitat's PointNav net does not have, named the way such a team adds them.
MODULES = [
    ("memory.", "net.state_encoder.rnn."),
    ("action_embedding.", "net.prev_action_embedding."),
    ("policy_head.", "action_distribution.linear."),
    ("value_head.", "critic.fc."),
    ("projector.", "net.visual_encoder."),
    ("odom_encoder.", "net.odom_embedding."),
    ("goal_encoder.", "net.goal_embedding."),
    ("aux_head.", "aux_goal_head.fc."),
]


def habitat_name(name: str) -> str:
    for ours, theirs in MODULES:
        if name.startswith(ours):
            return theirs + name[len(ours):]
    raise SystemExit(f"{name}: no habitat module for it")


def habitat_state_dict(contract: Dict[str, torch.Tensor]) -> Dict[str, torch.Tensor]:
    out = {}
    for name, t in contract.items():
        if name == "action_embedding.weight":
            # habitat embeds `prev_action + 1` and uses row 0 for "no previous action"
            # (PointNavResNetNet.forward); the contract keeps that row last.
            t = torch.cat([t[-1:], t[:-1]])
        out[habitat_name(name)] = t.clone().contiguous()
    return out


def adam_state(params: Dict[str, torch.Tensor]) -> dict:
    """An Adam state after one seeded step on copies of the parameters (values unchanged)."""
    torch.manual_seed(SEED)
    copies = [p.clone().requires_grad_(True) for p in params.values()]
    opt = torch.optim.Adam(copies, lr=2.5e-4, eps=1e-5)
    for p in copies:
        p.grad = torch.randn_like(p)
    opt.step()
    return opt.state_dict()


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(description=__doc__,
                                 formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("--source", default=SOURCE, help="contract-layout fixture directory")
    ap.add_argument("--out", default=OUT)
    args = ap.parse_args(argv)

    contract = load_file(os.path.join(args.source, "checkpoint.safetensors"))
    with open(os.path.join(args.source, "config.json")) as fh:
        config = json.load(fh)
    state = habitat_state_dict(dict(sorted(contract.items())))
    trainer_config = {"habitat_baselines": {"trainer_name": "ppo", "rl": {"ppo": {
        "lr": 2.5e-4, "eps": 1e-5, "clip_param": 0.2}}}, "navpolicy": config}
    os.makedirs(args.out, exist_ok=True)

    torch.save({
        "state_dict": state,
        "optim_state": adam_state(state),
        "lr_sched_state": {"base_lrs": [2.5e-4], "last_epoch": 1, "_step_count": 2},
        "config": trainer_config,
        "extra_state": {"step": 1024, "num_steps_done": 65536, "window_episode_stats": None},
    }, os.path.join(args.out, "checkpoint.pth"))
    torch.save({"model_state_dict": {"module." + k: v for k, v in state.items()},
                "config": trainer_config}, os.path.join(args.out, "checkpoint_ddp.pth"))
    torch.save({"state_dict": {"actor_critic." + k: v for k, v in state.items()},
                "config": trainer_config}, os.path.join(args.out, "checkpoint_ppo.pth"))
    save_file(state, os.path.join(args.out, "checkpoint.safetensors"),
              metadata={"trainer": json.dumps(trainer_config, sort_keys=True)})
    print(f"wrote {len(state)} tensors in habitat layout to {args.out}")
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
