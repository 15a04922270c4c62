"""`TraceRecorder`: one step of the agent at a time in, `trace.safetensors` out.

The one writer of the trace format (weights/README.md, section 4): navpolicy's own fixture
generator (trainer/generate_fixtures.py) records its traces through it too.
"""

from __future__ import annotations

import json
import math
from typing import Dict, List, Optional, Tuple

import numpy as np
import torch
from safetensors.torch import save_file

# name -> (dtype, shape per step); the shapes' letters come from the config:
# P tokens, E embed_dim, A actions, L num_layers, H hidden_size.
FIELDS: Dict[str, Tuple[np.dtype, Tuple[str, ...]]] = {
    "features": (np.dtype(np.float16), ("P", "E")),
    "odometry": (np.dtype(np.float32), ("5",)),
    "episode_start": (np.dtype(np.uint8), ()),
    "goal": (np.dtype(np.float32), ("2",)),
    "prev_action": (np.dtype(np.int64), ()),
    "reset": (np.dtype(np.uint8), ()),
    "odom_input": (np.dtype(np.float32), ("5",)),
    "goal_input": (np.dtype(np.float32), ("3",)),
    "logits": (np.dtype(np.float32), ("A",)),
    "aux_goal": (np.dtype(np.float32), ("2",)),
    "value": (np.dtype(np.float32), ("1",)),
    "hidden": (np.dtype(np.float32), ("L", "H")),
}


class TraceError(ValueError):
    """A step or a trace that does not fit the format; the message names the field."""


def _numpy(x) -> np.ndarray:
    if isinstance(x, torch.Tensor):
        return x.detach().cpu().numpy()
    return np.asarray(x)


class TraceRecorder:
    """Collects the agent's steps and writes them as `trace.safetensors`.

    `config` is the agent's config.json as a dict: it fixes every field's shape and whether
    `value` is recorded (`has_value_head`). `max_steps`, when given, reserves the features
    buffer up front (a paper-size trace is 0.8 GB of features) and bounds the trace.
    """

    def __init__(self, config: dict, max_steps: Optional[int] = None):
        self.config = config
        self.dims = {
            "P": int(config["tokens"]), "E": int(config["embed_dim"]),
            "A": len(config["actions"]), "L": int(config["num_layers"]),
            "H": int(config["hidden_size"]), "1": 1, "2": 2, "3": 3, "5": 5,
        }
        self.has_value = bool(config.get("has_value_head", False))
        self.max_steps = max_steps
        self._features: Optional[np.ndarray] = None
        self._feature_rows: List[np.ndarray] = []
        if max_steps is not None:
            self._features = np.empty((max_steps, self.dims["P"], self.dims["E"]), np.float16)
        self._rows: Dict[str, List[np.ndarray]] = {
            k: [] for k in FIELDS if k != "features" and (k != "value" or self.has_value)}
        self._steps = 0

    def __len__(self) -> int:
        return self._steps

    def shape(self, name: str) -> Tuple[int, ...]:
        """The per-step shape of field `name` for this config."""
        return tuple(self.dims[d] for d in FIELDS[name][1])

    def _field(self, name: str, x) -> np.ndarray:
        dtype, _ = FIELDS[name]
        want = self.shape(name)
        a = _numpy(x)
        # (L, 1, H) from nn.GRU, (1, A) from a batch of one: drop the batch axis.
        if a.shape != want and a.size == math.prod(want) and \
                tuple(d for d in a.shape if d != 1) == tuple(d for d in want if d != 1):
            a = a.reshape(want)
        if a.shape != want:
            raise TraceError(f"step {self._steps}: `{name}` has shape {a.shape}, "
                             f"the config implies {want}")
        if dtype.kind == "f":
            if not np.all(np.isfinite(a)):
                raise TraceError(f"step {self._steps}: `{name}` has NaN or Inf")
            if name == "features" and a.dtype != np.float16:
                # The robot receives f16 features; a model fed the f32 values would not be
                # the one the trace says it is.
                if not np.array_equal(a.astype(np.float16).astype(a.dtype), a):
                    raise TraceError(
                        f"step {self._steps}: `features` are not f16 values; feed your model "
                        "features.half().float() and record those")
        return np.ascontiguousarray(a.astype(dtype, copy=False))

    def step(self, *, features, odometry, goal, prev_action, episode_start, reset, odom_input,
             goal_input, logits, aux_goal, hidden, value=None) -> None:
        """Records one step: the inputs as the model received them and its outputs after it.

        features (P, E), ideally f16 as the robot receives them; odometry (5) relative to the
        episode start, before re-anchoring; goal (2) the episode's static (r, phi);
        prev_action the index fed to the model (A at an episode start and after a reset);
        episode_start, reset booleans (the reset rule fired before this step); odom_input (5),
        goal_input (3) what the encoders received; logits (A), aux_goal (2), value (1) (only
        with a value head) and hidden (L, H), every GRU layer's state after the step.
        """
        t = self._steps
        if self.max_steps is not None and t >= self.max_steps:
            raise TraceError(f"step {t}: the trace is full (max_steps = {self.max_steps})")
        if t == 0 and not bool(episode_start):
            raise TraceError("step 0: `episode_start` must be 1 on the first step")
        if self.has_value and value is None:
            raise TraceError(f"step {t}: `value` is missing (the config has a value head)")
        if not self.has_value and value is not None:
            raise TraceError(f"step {t}: `value` given, but the config has no value head")
        a = int(_numpy(prev_action))
        if not 0 <= a <= self.dims["A"]:
            raise TraceError(f"step {t}: `prev_action` is {a}, outside 0..={self.dims['A']}")
        row = {
            "odometry": self._field("odometry", odometry),
            "episode_start": np.uint8(bool(episode_start)),
            "goal": self._field("goal", goal),
            "prev_action": np.int64(a),
            "reset": np.uint8(bool(reset)),
            "odom_input": self._field("odom_input", odom_input),
            "goal_input": self._field("goal_input", goal_input),
            "logits": self._field("logits", logits),
            "aux_goal": self._field("aux_goal", aux_goal),
            "hidden": self._field("hidden", hidden),
        }
        if self.has_value:
            row["value"] = self._field("value", value)
        f = self._field("features", features)
        # Validated in full before anything is stored: a refused step leaves no trace.
        if self._features is not None:
            self._features[t] = f
        else:
            self._feature_rows.append(f)
        for k, v in row.items():
            self._rows[k].append(v)
        self._steps += 1

    def arrays(self) -> Dict[str, np.ndarray]:
        """The trace so far, field by field, T steps each."""
        if self._steps == 0:
            raise TraceError("no steps recorded")
        if self._features is not None:
            features = self._features[:self._steps]
        else:
            features = np.stack(self._feature_rows)
        out = {"features": features}
        for k, rows in self._rows.items():
            out[k] = np.stack(rows)
        return out

    def save(self, path: str, metadata: Optional[Dict[str, str]] = None) -> None:
        """Writes `trace.safetensors`. The metadata is one key, `config` (the config as JSON),
        unless `metadata` replaces it; keep to one key for reproducible bytes (safetensors
        writes several in hash order)."""
        if metadata is None:
            metadata = {"config": json.dumps(self.config, sort_keys=True)}
        tensors = {k: torch.from_numpy(np.ascontiguousarray(v)) for k, v in self.arrays().items()}
        save_file(tensors, path, metadata=metadata)
