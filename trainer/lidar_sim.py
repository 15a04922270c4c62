"""The lidar agent in navsim: the Rust simulator through its Python binding (`sim-py/`,
module `navsim`), the agent's inputs as the deployed controller computes them.

Per agent step the binding hands over, for the episodes still running: the policy's scan (the
sim's lidar reduced to the agent's beams by the nearest return of each group, in whole mm as
the link carries it), the odometry as the link carries it (f32 x, y, theta, v, w relative to
the start), the polar goal from the start pose, and the expert's action when asked for. The
encoder inputs and the reset rule come from `episode.py` (weights/README.md section 3, the
same rules as `policy-core::episode`). Build the binding with

    cd sim-py && maturin develop --release
"""

from __future__ import annotations

import json
from dataclasses import dataclass, field
from typing import Callable, Dict, List, Optional, Sequence, Tuple

import numpy as np
import torch

import navsim
from episode import Episode
from model import NavigationAgent, link_ranges

# The paper's simulation protocol: ground-truth positioning (its odometry is exact), success
# within 0.2 m. navsim's default wheel odometry drifts (2 % scale noise, a 0.005 rad/s yaw
# bias): over the expert's own episodes that puts the odometric goal more than 0.2 m from the
# true one in 57 % of them, so no agent that finds the goal by odometry could stop within
# 0.2 m of it that often. The evaluation reports both.
PAPER_SIM = {"odometry": {"scale_std": 0.0, "yaw_bias": 0.0}}


@dataclass
class StepRecord:
    """What the agent saw and did at one step (the trace and the training data)."""
    ranges: np.ndarray      # f32 (B,) link ranges (m)
    odometry: np.ndarray    # f32 (5,) raw odometry, relative to the start
    odom_input: np.ndarray  # f32 (5,)
    goal_input: np.ndarray  # f32 (3,)
    prev_action: int        # fed to the model (A after a clear)
    clear: bool             # start or reset: hidden := 0 before this step
    reset: bool
    action: int             # the action taken
    greedy: int             # the agent's argmax
    expert: int             # -1 when not asked for
    hidden_in: Optional[np.ndarray] = None  # f32 (L, H) the state fed to the step
    logits: Optional[np.ndarray] = None


@dataclass
class EpisodeLog:
    goal: Tuple[float, float]
    steps: List[StepRecord] = field(default_factory=list)
    outcome: Optional[dict] = None


class AgentDriver:
    """The binding's policy callback: per-episode `Episode` state, one batched forward.

    `beta` is the probability of executing the expert's action instead of the agent's
    (DAgger's mixture); `sample` draws the agent's action from its softmax instead of argmax,
    the logits divided by `temperature` (PPO's behaviour policy).
    """

    def __init__(self, agent: NavigationAgent, n: int, *, beta: float = 0.0,
                 sample: bool = False, rng: Optional[np.random.Generator] = None,
                 keep_logits: bool = False, keep_hidden: bool = False,
                 temperature: float = 1.0):
        self.agent = agent
        self.temperature = temperature
        self.keep_hidden = keep_hidden
        self.cfg = agent.config
        self.beams = self.cfg["tokens"]
        self.beta = beta
        self.sample = sample
        self.rng = rng or np.random.default_rng(0)
        self.keep_logits = keep_logits
        self.episodes: List[Optional[Episode]] = [None] * n
        self.logs: List[Optional[EpisodeLog]] = [None] * n

    def __call__(self, slots: Sequence[int], ranges: bytes, odometry: bytes, goal: bytes,
                 expert: Optional[Sequence[int]]) -> List[int]:
        n = len(slots)
        ranges = np.frombuffer(ranges, dtype="<f4").reshape(n, self.beams)
        odometry = np.frombuffer(odometry, dtype="<f4").reshape(n, 5)
        goal = np.frombuffer(goal, dtype="<f4").reshape(n, 2)
        inputs, hidden, prev = [], [], []
        for j, k in enumerate(slots):
            ep = self.episodes[k]
            if ep is None:
                ep = Episode(goal[j, 0], goal[j, 1], num_actions=self.agent.num_actions,
                             reset_radius=self.cfg["reset_radius"],
                             hidden_shape=(self.agent.num_layers, self.agent.hidden_size))
                self.episodes[k] = ep
                self.logs[k] = EpisodeLog((float(goal[j, 0]), float(goal[j, 1])))
            s = ep.before_step(odometry[j])
            inputs.append(s)
            hidden.append(ep.hidden)
            prev.append(ep.prev_action)
        features = link_ranges(torch.from_numpy(ranges.copy())).unsqueeze(-1)
        with torch.no_grad():
            logits, _, _, new_hidden = self.agent(
                features,
                torch.from_numpy(np.stack([s.odom_input for s in inputs])),
                torch.tensor(prev, dtype=torch.int64),
                torch.from_numpy(np.stack([s.goal_input for s in inputs])),
                torch.from_numpy(np.stack(hidden, axis=1)),
            )
        greedy = logits.argmax(-1).numpy()
        if self.sample:
            probs = torch.softmax(logits / self.temperature, -1).numpy().astype(np.float64)
            drawn = [int(self.rng.choice(len(p), p=p / p.sum())) for p in probs]
        else:
            drawn = [int(a) for a in greedy]
        actions = []
        for j, k in enumerate(slots):
            e = -1 if expert is None else int(expert[j])
            a = drawn[j]
            if e >= 0 and self.beta > 0.0 and self.rng.random() < self.beta:
                a = e
            self.episodes[k].after_step(new_hidden[:, j].numpy(), a)
            s = inputs[j]
            self.logs[k].steps.append(StepRecord(
                ranges=features[j, :, 0].numpy().copy(), odometry=odometry[j].copy(),
                odom_input=s.odom_input, goal_input=s.goal_input, prev_action=prev[j],
                clear=s.clear, reset=s.reset, action=a, greedy=int(greedy[j]), expert=e,
                hidden_in=hidden[j] if self.keep_hidden else None,
                logits=logits[j].numpy().copy() if self.keep_logits else None))
            actions.append(a)
        return actions


def run_episodes(worlds: "navsim.Worlds", episodes: Sequence[Tuple[int, int, int]],
                 agent: NavigationAgent, *, expert: bool = False, beta: float = 0.0,
                 sample: bool = False, rng: Optional[np.random.Generator] = None,
                 keep_logits: bool = False, keep_hidden: bool = False,
                 temperature: float = 1.0) -> List[EpisodeLog]:
    """Runs `episodes` ((world, seed, index) each) in lock-step with `agent` driving."""
    driver = AgentDriver(agent, len(episodes), beta=beta, sample=sample, rng=rng,
                         keep_logits=keep_logits, keep_hidden=keep_hidden,
                         temperature=temperature)
    outcomes = json.loads(worlds.run(list(episodes), driver, agent.config["tokens"], expert))
    logs = []
    for k, o in enumerate(outcomes):
        log = driver.logs[k] or EpisodeLog((0.0, 0.0))
        log.outcome = o
        logs.append(log)
    return logs


class ExpertDriver:
    """The sim's expert in the loop (the reference row of the evaluation)."""

    def __call__(self, slots, ranges, odometry, goal, expert):
        return list(expert)


def run_expert(worlds: "navsim.Worlds", episodes, beams: int) -> List[dict]:
    return json.loads(worlds.run(list(episodes), ExpertDriver(), beams, True))
