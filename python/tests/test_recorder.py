"""The recorder against the committed fixture traces (weights/fixtures/*/trace.safetensors).

Run with tests/run.sh (the project's venv), not in CI.
"""

from __future__ import annotations

import json
import os
import sys
import tempfile
import unittest

import numpy as np
import torch
from safetensors import safe_open
from safetensors.numpy import load_file

HERE = os.path.dirname(os.path.abspath(__file__))
REPO = os.path.abspath(os.path.join(HERE, "..", ".."))
FIXTURES = os.path.join(REPO, "weights", "fixtures")
sys.path.insert(0, os.path.join(REPO, "trainer"))
from episode import Episode  # noqa: E402
from model import build_agent  # noqa: E402

from navpolicy_trace import FIELDS, TraceError, TraceRecorder  # noqa: E402

NAMES = sorted(d for d in os.listdir(FIXTURES)
               if os.path.isfile(os.path.join(FIXTURES, d, "trace.safetensors")))


def fixture(name):
    d = os.path.join(FIXTURES, name)
    with open(os.path.join(d, "config.json")) as fh:
        cfg = json.load(fh)
    path = os.path.join(d, "trace.safetensors")
    with safe_open(path, "np") as f:
        meta = f.metadata()
    return cfg, path, load_file(path), meta


def saved_bytes(rec, meta):
    with tempfile.TemporaryDirectory() as tmp:
        out = os.path.join(tmp, "trace.safetensors")
        rec.save(out, metadata=meta)
        with open(out, "rb") as fh:
            return fh.read()


class WriterBytes(unittest.TestCase):
    def test_every_fixture_trace_is_rewritten_byte_for_byte(self):
        for name in NAMES:
            with self.subTest(fixture=name):
                cfg, path, trace, meta = fixture(name)
                rec = TraceRecorder(cfg, max_steps=len(trace["logits"]))
                for t in range(len(trace["logits"])):
                    rec.step(**{k: v[t] for k, v in trace.items()})
                with open(path, "rb") as fh:
                    self.assertEqual(saved_bytes(rec, meta), fh.read())


class ReferenceAgent(unittest.TestCase):
    def test_the_reference_agent_recorded_gives_the_committed_trace(self):
        for name in NAMES:
            with self.subTest(fixture=name):
                cfg, path, trace, meta = fixture(name)
                agent = build_agent(cfg)
                state = torch.load(os.path.join(FIXTURES, name, "checkpoint.pt"),
                                   weights_only=True)
                agent.load_state_dict(state)
                rec = TraceRecorder(cfg)
                ep = None
                for t in range(len(trace["logits"])):
                    if trace["episode_start"][t]:
                        r, phi = trace["goal"][t]
                        ep = Episode(r, phi, num_actions=len(cfg["actions"]),
                                     reset_radius=np.float32(cfg["reset_radius"]),
                                     hidden_shape=(cfg["num_layers"], cfg["hidden_size"]))
                    inputs = ep.before_step(trace["odometry"][t])
                    prev = ep.prev_action if inputs.clear else int(trace["prev_action"][t])
                    feats = torch.from_numpy(trace["features"][t])
                    logits, aux, value, h = agent.step(
                        feats.float(), torch.from_numpy(inputs.odom_input), prev,
                        torch.from_numpy(inputs.goal_input), torch.from_numpy(ep.hidden))
                    rec.step(features=feats, odometry=trace["odometry"][t],
                             goal=trace["goal"][t], prev_action=prev,
                             episode_start=trace["episode_start"][t], reset=inputs.reset,
                             odom_input=inputs.odom_input, goal_input=inputs.goal_input,
                             logits=logits, aux_goal=aux, value=value, hidden=h)
                    ep.after_step(h.numpy(), int(trace["prev_action"][t + 1])
                                  if t + 1 < len(trace["logits"]) else 0)
                got = rec.arrays()
                self.assertEqual(sorted(got), sorted(trace))
                for k in ("features", "odometry", "episode_start", "goal", "prev_action",
                          "reset", "odom_input", "goal_input"):
                    np.testing.assert_array_equal(got[k], trace[k], err_msg=k)
                for k in ("logits", "aux_goal", "value", "hidden"):
                    if k in trace:
                        # Bit-exact on the machine that wrote the fixtures; other CPUs' float
                        # kernels round differently (about 1e-6 here).
                        np.testing.assert_allclose(got[k], trace[k], rtol=0, atol=2e-5,
                                                   err_msg=k)


class Refusals(unittest.TestCase):
    def setUp(self):
        self.cfg, _, self.trace, _ = fixture("cap_k4_value")
        self.row = {k: v[0] for k, v in self.trace.items()}

    def test_a_missing_field_is_named(self):
        for field in FIELDS:
            if field == "value":
                continue
            with self.subTest(field=field):
                row = dict(self.row)
                del row[field]
                with self.assertRaisesRegex(TypeError, field):
                    TraceRecorder(self.cfg).step(**row)
        row = dict(self.row)
        del row["value"]
        with self.assertRaisesRegex(TraceError, "`value` is missing"):
            TraceRecorder(self.cfg).step(**row)

    def test_a_wrong_shape_is_named_with_the_shape_the_config_implies(self):
        row = dict(self.row, hidden=np.zeros((2, 41), np.float32))
        with self.assertRaisesRegex(TraceError, r"`hidden` has shape \(2, 41\), the config "
                                                r"implies \(2, 40\)"):
            TraceRecorder(self.cfg).step(**row)

    def test_a_batch_axis_of_one_is_dropped(self):
        rec = TraceRecorder(self.cfg)
        rec.step(**dict(self.row, hidden=torch.from_numpy(self.row["hidden"][:, None, :]),
                        logits=self.row["logits"][None, :]))
        np.testing.assert_array_equal(rec.arrays()["hidden"][0], self.row["hidden"])

    def test_the_first_step_must_start_an_episode(self):
        with self.assertRaisesRegex(TraceError, "episode_start"):
            TraceRecorder(self.cfg).step(**dict(self.row, episode_start=0))

    def test_features_that_are_not_f16_values_are_refused(self):
        f = self.row["features"].astype(np.float32) + np.float32(1e-4)
        with self.assertRaisesRegex(TraceError, "not f16 values"):
            TraceRecorder(self.cfg).step(**dict(self.row, features=f))
        rec = TraceRecorder(self.cfg)
        rec.step(**dict(self.row, features=torch.from_numpy(self.row["features"]).float()))
        self.assertEqual(rec.arrays()["features"].dtype, np.float16)

    def test_non_finite_values_and_out_of_range_actions_are_refused(self):
        bad = self.row["logits"].copy()
        bad[3] = np.nan
        with self.assertRaisesRegex(TraceError, "`logits` has NaN"):
            TraceRecorder(self.cfg).step(**dict(self.row, logits=bad))
        with self.assertRaisesRegex(TraceError, "`prev_action` is 29"):
            TraceRecorder(self.cfg).step(**dict(self.row, prev_action=29))

    def test_the_default_metadata_is_the_config(self):
        rec = TraceRecorder(self.cfg)
        rec.step(**self.row)
        with tempfile.TemporaryDirectory() as tmp:
            out = os.path.join(tmp, "t.safetensors")
            rec.save(out)
            with safe_open(out, "np") as f:
                self.assertEqual(json.loads(f.metadata()["config"]), self.cfg)


if __name__ == "__main__":
    unittest.main()
