"""Episode rules of weights/README.md section 3, in f32.

Shared meaning with `policy-core::episode`: what the encoders receive (odometry re-anchored to the
current origin, the goal in polar/unit-vector form), when the one-per-episode reset fires, and that
a start or a reset clears the hidden state and the previous action.

Arithmetic is float32 throughout (numpy scalars). Transcendentals and square roots are evaluated
in f64 and rounded once to f32, i.e. the correctly rounded f32 value a good `sinf`/`sqrtf` returns.
Products are formed and summed left to right, as written in the contract.
"""

from __future__ import annotations

import math
from dataclasses import dataclass
from typing import Optional

import numpy as np

f32 = np.float32


def _sin(x) -> np.float32:
    return f32(math.sin(float(x)))


def _cos(x) -> np.float32:
    return f32(math.cos(float(x)))


def _atan2(y, x) -> np.float32:
    return f32(math.atan2(float(y), float(x)))


def _sqrt(x) -> np.float32:
    return f32(math.sqrt(float(x)))


def goal_point(r, phi):
    """The goal point `(r cos phi, r sin phi)` in the episode-start frame, f32."""
    r, phi = f32(r), f32(phi)
    return r * _cos(phi), r * _sin(phi)


def distance_to_goal(odometry, gx, gy) -> np.float32:
    dx = f32(gx) - f32(odometry[0])
    dy = f32(gy) - f32(odometry[1])
    return _sqrt(dx * dx + dy * dy)


@dataclass
class StepInputs:
    odom_input: np.ndarray  # f32 (5,)
    goal_input: np.ndarray  # f32 (3,)
    reset: bool             # the reset rule fired before this step
    clear: bool             # hidden := 0 and prev := A before this step (start or reset)


class Episode:
    """One episode: origin, goal input, the reset rule; owns the hidden state and prev action.

    Usage per step: `inputs = ep.before_step(odometry)`, run the model on `inputs` with
    `ep.hidden` and `ep.prev_action`, then `ep.after_step(new_hidden, action_taken)`.
    """

    def __init__(self, goal_r, goal_phi, *, num_actions: int, reset_radius,
                 hidden_shape: tuple):
        self.r, self.phi = f32(goal_r), f32(goal_phi)
        self.gx, self.gy = goal_point(self.r, self.phi)
        self.num_actions = num_actions
        self.reset_radius = f32(reset_radius)
        self.hidden_shape = tuple(hidden_shape)
        self.origin = (f32(0.0), f32(0.0), f32(0.0))
        self.goal_input = np.array([self.r, _cos(self.phi), _sin(self.phi)], dtype=np.float32)
        self.reset_done = False
        self.started = False
        self.hidden = np.zeros(self.hidden_shape, dtype=np.float32)
        self.prev_action = num_actions

    def _clear(self) -> None:
        self.hidden = np.zeros(self.hidden_shape, dtype=np.float32)
        self.prev_action = self.num_actions

    def _reanchor(self, odometry) -> None:
        x, y, theta = f32(odometry[0]), f32(odometry[1]), f32(odometry[2])
        self.origin = (x, y, theta)
        c, s = _cos(theta), _sin(theta)
        dgx, dgy = self.gx - x, self.gy - y
        rx = c * dgx + s * dgy
        ry = -s * dgx + c * dgy
        rho = _sqrt(rx * rx + ry * ry)
        if rho == f32(0.0):
            self.goal_input = np.array([0.0, 1.0, 0.0], dtype=np.float32)
        else:
            self.goal_input = np.array([rho, rx / rho, ry / rho], dtype=np.float32)

    def odom_input(self, odometry) -> np.ndarray:
        x, y, theta = f32(odometry[0]), f32(odometry[1]), f32(odometry[2])
        x0, y0, t0 = self.origin
        dx, dy = x - x0, y - y0
        c, s = _cos(t0), _sin(t0)
        dtheta = theta - t0
        return np.array([
            c * dx + s * dy,
            -s * dx + c * dy,
            _atan2(_sin(dtheta), _cos(dtheta)),
            f32(odometry[3]),
            f32(odometry[4]),
        ], dtype=np.float32)

    def before_step(self, odometry) -> StepInputs:
        odometry = np.asarray(odometry, dtype=np.float32)
        reset = False
        clear = False
        if not self.started:
            # The start pose is the origin; odometry is relative to it, so it reads (0, 0, 0) here.
            self.started = True
            self.origin = (odometry[0], odometry[1], odometry[2])
            clear = True
            self._clear()
            if distance_to_goal(odometry, self.gx, self.gy) < self.reset_radius:
                self.reset_done = True  # starting inside the radius counts as already reset
        elif not self.reset_done and \
                distance_to_goal(odometry, self.gx, self.gy) < self.reset_radius:
            self.reset_done = True
            reset = clear = True
            self._clear()
            self._reanchor(odometry)
        return StepInputs(self.odom_input(odometry), self.goal_input.copy(), reset, clear)

    def after_step(self, new_hidden, action_taken: int) -> None:
        self.hidden = np.asarray(new_hidden, dtype=np.float32)
        self.prev_action = int(action_taken)


@dataclass
class ReplayedInputs:
    odom_input: np.ndarray   # f32 (T, 5)
    goal_input: np.ndarray   # f32 (T, 3)
    reset: np.ndarray        # u8 (T,)
    clear: np.ndarray        # bool (T,), start or reset


def replay_inputs(odometry: np.ndarray, episode_start: np.ndarray, goal: np.ndarray,
                  *, num_actions: int, reset_radius) -> ReplayedInputs:
    """Recompute the encoder inputs and reset flags of a whole trace from its raw odometry."""
    t_len = odometry.shape[0]
    odom_in = np.zeros((t_len, 5), dtype=np.float32)
    goal_in = np.zeros((t_len, 3), dtype=np.float32)
    reset = np.zeros(t_len, dtype=np.uint8)
    clear = np.zeros(t_len, dtype=bool)
    ep: Optional[Episode] = None
    for t in range(t_len):
        if episode_start[t] or ep is None:
            ep = Episode(goal[t, 0], goal[t, 1], num_actions=num_actions,
                         reset_radius=reset_radius, hidden_shape=(1,))
        s = ep.before_step(odometry[t])
        odom_in[t], goal_in[t], reset[t], clear[t] = s.odom_input, s.goal_input, s.reset, s.clear
    return ReplayedInputs(odom_in, goal_in, reset, clear)
