"""Synthetic stand-ins for what the robot sees and how it moves (fixture generation only).

`FeatureWorld` renders ViT-like token features for a camera pose: a shared mean component, a
smooth spatial field over the patch grid that is a function of the world point each patch looks
at (so features drift smoothly as the robot drives and turns), a few outlier channels of large
magnitude, register tokens (the last few) with their own high-norm distribution, and temporally
correlated noise. `Robot` is a unicycle at 3 Hz with first-order velocity response.
"""

from __future__ import annotations

import math
from typing import Tuple

import numpy as np

STEP_HZ = 3.0
DT = 1.0 / STEP_HZ


def register_count(tokens: int) -> int:
    return 4 if tokens - 4 >= 16 else 2


def outlier_count(embed_dim: int) -> int:
    return 2 if embed_dim <= 32 else 3 if embed_dim <= 64 else 4


class FeatureWorld:
    def __init__(self, rng: np.random.Generator, tokens: int, embed_dim: int,
                 latent: int = 24, terms: int = 3):
        self.tokens, self.embed_dim = tokens, embed_dim
        self.registers = register_count(tokens)
        n_patch = tokens - self.registers
        gw = int(math.ceil(math.sqrt(n_patch)))
        gh = int(math.ceil(n_patch / gw))
        cells = [(i, j) for i in range(gh) for j in range(gw)][:n_patch]
        self.grid = (gh, gw)
        self.u = np.array([(j + 0.5) / gw - 0.5 for _, j in cells])  # left -0.5 .. right +0.5
        self.v = np.array([(i + 0.5) / gh - 0.5 for i, _ in cells])  # top -0.5 .. bottom +0.5
        fov = 1.4  # rad, horizontal
        self.ray = -self.u * fov                          # bearing of each patch column
        self.depth = 0.7 * np.exp(2.2 * (0.5 - self.v))   # bottom rows see the floor up close

        m, j = latent, terms
        wavelength = rng.uniform(1.5, 6.0, size=(m, j))
        direction = rng.uniform(0, 2 * math.pi, size=(m, j))
        self.kx = 2 * math.pi / wavelength * np.cos(direction)
        self.ky = 2 * math.pi / wavelength * np.sin(direction)
        self.kv = rng.normal(0, 2.0, size=(m, j))
        self.phase = rng.uniform(0, 2 * math.pi, size=(m, j))
        self.amp = (1.0 / (1.0 + np.arange(m) / 6.0))[:, None] * rng.uniform(0.5, 1.0, (m, j))
        self.amp /= np.sqrt(terms)

        e = embed_dim
        self.mean = rng.normal(0, 0.6, size=e)
        self.w_latent = rng.normal(0, 1.0, size=(m, e)) * math.sqrt(2.0 / m)
        self.w_vertical = rng.normal(0, 0.8, size=e)

        n_out = outlier_count(e)
        self.outliers = rng.choice(e, size=n_out, replace=False)
        self.outlier_base = rng.uniform(25, 90, size=n_out) * rng.choice([-1.0, 1.0], n_out)
        self.outlier_mod = rng.normal(0, 0.15, size=(m, n_out))

        r = self.registers
        self.reg_mean = rng.normal(0, 1.5, size=(r, e))
        for i in range(r):  # registers carry their own, larger artefacts on the outlier channels
            c = self.outliers[i % n_out]
            self.reg_mean[i, c] = rng.uniform(60, 110) * rng.choice([-1.0, 1.0])
        self.w_register = rng.normal(0, 1.0, size=(m, e)) * math.sqrt(0.5 / m)

        self.noise_rho, self.noise_std = 0.75, 0.25
        self.noise = np.zeros((tokens, e))
        self.rng = rng

    def new_episode(self) -> None:
        self.noise = self.rng.normal(0, self.noise_std, size=(self.tokens, self.embed_dim))

    def render(self, pose: Tuple[float, float, float]) -> np.ndarray:
        """Token features (P, E) as float16 for a world pose (x, y, heading)."""
        x, y, heading = pose
        ang = heading + self.ray
        px = x + self.depth * np.cos(ang)  # the world point each patch looks at
        py = y + self.depth * np.sin(ang)
        arg = (self.kx[None] * px[:, None, None] + self.ky[None] * py[:, None, None]
               + self.kv[None] * self.v[:, None, None] + self.phase[None])
        z = (self.amp[None] * np.cos(arg)).sum(-1)  # (patches, M) smooth latent field

        patches = self.mean + z @ self.w_latent + np.outer(2.0 * self.v, self.w_vertical)
        patches[:, self.outliers] = self.outlier_base * (1.0 + z @ self.outlier_mod)

        summary = z.mean(0) @ self.w_register  # registers: global, slowly varying
        registers = self.reg_mean + summary

        eps = self.rng.normal(0, self.noise_std, size=self.noise.shape)
        self.noise = self.noise_rho * self.noise + math.sqrt(1 - self.noise_rho ** 2) * eps
        feats = np.concatenate([patches, registers], 0) + self.noise
        return feats.astype(np.float16)


class Robot:
    """Unicycle with first-order velocity response; odometry relative to the episode start."""

    def __init__(self, rng: np.random.Generator, world_pose):
        self.rng = rng
        self.world0 = tuple(world_pose)
        self.x = self.y = self.theta = 0.0  # in the episode-start frame, theta unwrapped
        self.v = self.w = 0.0

    def world_pose(self):
        x0, y0, t0 = self.world0
        c, s = math.cos(t0), math.sin(t0)
        return (x0 + c * self.x - s * self.y, y0 + s * self.x + c * self.y, t0 + self.theta)

    def odometry(self) -> np.ndarray:
        if self.x == self.y == self.theta == self.v == self.w == 0.0:
            return np.zeros(5, dtype=np.float32)
        v_meas = self.v + self.rng.normal(0, 0.01)
        w_meas = self.w + self.rng.normal(0, 0.02)
        return np.array([self.x, self.y, self.theta, v_meas, w_meas], dtype=np.float32)

    def apply(self, v_cmd: float, w_cmd: float) -> None:
        alpha = 0.65  # fraction of the velocity step reached within one 1/3 s period
        v_new = self.v + alpha * (v_cmd - self.v)
        w_new = self.w + alpha * (w_cmd - self.w)
        v_mid, w_mid = 0.5 * (self.v + v_new), 0.5 * (self.w + w_new)
        th_mid = self.theta + 0.5 * w_mid * DT
        self.x += v_mid * math.cos(th_mid) * DT
        self.y += v_mid * math.sin(th_mid) * DT
        self.theta += w_mid * DT
        self.v, self.w = v_new, w_new
