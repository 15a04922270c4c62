#!/usr/bin/env python3
"""Self-check of fixtures: schema, episode rules, PyTorch replay and an independent f64 reference.

    python check_trace.py                      # every fixture under weights/fixtures/
    python check_trace.py /tmp/paper_cap       # one or more fixture directories

Per fixture:
1. schema: checkpoint names/shapes are exactly those of weights/README.md section 2 (written out
   again here, not taken from model.py); trace names/dtypes/shapes are those of section 4;
   checkpoint.pt holds the same tensors as checkpoint.safetensors, bit for bit;
2. episode rules: episode.py recomputes odom_input, goal_input and reset from the raw odometry
   bit-exactly, and an independent f64 implementation agrees to 1e-5; prev_action is A exactly
   on starts and resets;
3. replay: model.py, loaded from checkpoint.safetensors and from checkpoint.pt, re-run over the
   trace (prev_action teacher-forced, state cleared on starts/resets) reproduces logits, aux_goal,
   value and hidden (bit-exact expected on the CPU and torch that wrote the fixture; asserted
   to 1e-6, or --replay-tol: elsewhere the f32 sums round apart, up to 4.4e-05 on Zen 3);
4. reference: a hand-written numpy f64 implementation of the contract's formulas (CAP with
   explicit per-head attention, the lidar CNN's circular convs, the GRU with r, z, n gates)
   agrees with the trace to 1e-4.
Exit status 1 if any fixture fails.
"""

from __future__ import annotations

import os

os.environ.setdefault("OPENBLAS_NUM_THREADS", "1")
os.environ.setdefault("OMP_NUM_THREADS", "1")
os.environ.setdefault("MKL_NUM_THREADS", "1")

import argparse  # noqa: E402
import glob  # noqa: E402
import json  # noqa: E402
import math  # noqa: E402
import sys  # noqa: E402
import time  # noqa: E402

import numpy as np  # noqa: E402
import torch  # noqa: E402
from safetensors.numpy import load_file as load_numpy  # noqa: E402
from safetensors.torch import load_file as load_torch  # noqa: E402

sys.path.insert(0, os.path.dirname(os.path.abspath(__file__)))
from episode import replay_inputs  # noqa: E402
from model import build_agent  # noqa: E402

REPO = os.path.abspath(os.path.join(os.path.dirname(os.path.abspath(__file__)), ".."))

REPLAY_TOL = 1e-6
REFERENCE_TOL = 1e-4
EPISODE_TOL = 1e-5


class CheckFailed(Exception):
    pass


def require(cond, msg):
    if not cond:
        raise CheckFailed(msg)


# --------------------------------------------------------------------------------------------
# 1. schema (transcribed from weights/README.md sections 2 and 4)
# --------------------------------------------------------------------------------------------


def expected_checkpoint(cfg: dict) -> dict:
    p = cfg["projector"]
    e, t, v = cfg["embed_dim"], cfg["tokens"], cfg["visual_dim"]
    a, h, layers = len(cfg["actions"]), cfg["hidden_size"], cfg["num_layers"]
    mem_in = v + cfg["odom_dim"] + cfg["action_embed_dim"] + cfg["goal_dim"]
    names = {
        "odom_encoder.0.weight": (cfg["odom_dim"], 5), "odom_encoder.0.bias": (cfg["odom_dim"],),
        "action_embedding.weight": (a + 1, cfg["action_embed_dim"]),
        "goal_encoder.0.weight": (cfg["goal_dim"], 3), "goal_encoder.0.bias": (cfg["goal_dim"],),
        "policy_head.weight": (a, h), "policy_head.bias": (a,),
        "aux_head.weight": (2, h), "aux_head.bias": (2,),
    }
    for k in range(layers):
        names[f"memory.weight_ih_l{k}"] = (3 * h, mem_in if k == 0 else h)
        names[f"memory.weight_hh_l{k}"] = (3 * h, h)
        names[f"memory.bias_ih_l{k}"] = (3 * h,)
        names[f"memory.bias_hh_l{k}"] = (3 * h,)
    if cfg["has_value_head"]:
        names["value_head.weight"] = (1, h)
        names["value_head.bias"] = (1,)
    kind = p["kind"]
    if kind == "cap":
        k = p["queries"]
        names.update({
            "projector.queries": (k, e),
            "projector.attention.in_proj_weight": (3 * e, e),
            "projector.attention.in_proj_bias": (3 * e,),
            "projector.attention.out_proj.weight": (e, e),
            "projector.attention.out_proj.bias": (e,),
            "projector.fc.weight": (v, k * e), "projector.fc.bias": (v,),
        })
    elif kind == "pap":
        k = p["queries"]
        names.update({"projector.queries": (k, e),
                      "projector.fc.weight": (v, k * t), "projector.fc.bias": (v,)})
        if p.get("score", "dot") == "dot":
            names.update({"projector.query_proj.weight": (e, e), "projector.query_proj.bias": (e,),
                          "projector.key_proj.weight": (e, e), "projector.key_proj.bias": (e,)})
        else:
            names["projector.logit_scale"] = ()
    elif kind == "lpr":
        d = p["dim"]
        names.update({"projector.reduce.weight": (d, e), "projector.reduce.bias": (d,),
                      "projector.fc.weight": (v, t * d), "projector.fc.bias": (v,)})
    elif kind == "pca":
        c = p["components"]
        names.update({"projector.mean": (e,), "projector.components": (c, e),
                      "projector.fc.weight": (v, t * c), "projector.fc.bias": (v,)})
    elif kind == "sap":
        d, dv = p["qk_dim"], p["value_dim"]
        names.update({"projector.query.weight": (d, e), "projector.query.bias": (d,),
                      "projector.key.weight": (d, e), "projector.key.bias": (d,),
                      "projector.value.weight": (dv, e), "projector.value.bias": (dv,),
                      "projector.fc.weight": (v, t * dv), "projector.fc.bias": (v,)})
    elif kind == "lidar":
        # One circularly padded conv per layer over the beams (E = 1 channel in), then fc over
        # the last conv's output flattened: its length by the README's formula, per layer.
        c_in, length = 1, t
        for i, (c, k, s) in enumerate(zip(p["channels"], p["kernels"], p["strides"])):
            names[f"projector.convs.{i}.weight"] = (c, c_in, k)
            names[f"projector.convs.{i}.bias"] = (c,)
            c_in, length = c, (length + 2 * (k // 2) - k) // s + 1
        names.update({"projector.fc.weight": (v, c_in * length), "projector.fc.bias": (v,)})
    else:
        raise CheckFailed(f"config.projector.kind: unknown {kind!r}")
    return names


def expected_trace(cfg: dict, t_len: int) -> dict:
    p, e = cfg["tokens"], cfg["embed_dim"]
    a, h, layers = len(cfg["actions"]), cfg["hidden_size"], cfg["num_layers"]
    names = {
        "features": (np.float16, (t_len, p, e)),
        "odometry": (np.float32, (t_len, 5)),
        "episode_start": (np.uint8, (t_len,)),
        "goal": (np.float32, (t_len, 2)),
        "prev_action": (np.int64, (t_len,)),
        "reset": (np.uint8, (t_len,)),
        "odom_input": (np.float32, (t_len, 5)),
        "goal_input": (np.float32, (t_len, 3)),
        "logits": (np.float32, (t_len, a)),
        "aux_goal": (np.float32, (t_len, 2)),
        "hidden": (np.float32, (t_len, layers, h)),
    }
    if cfg["has_value_head"]:
        names["value"] = (np.float32, (t_len, 1))
    return names


def check_schema(cfg, sd_st, sd_pt, trace):
    exp = expected_checkpoint(cfg)
    for label, sd in (("checkpoint.safetensors", sd_st), ("checkpoint.pt", sd_pt)):
        missing, extra = set(exp) - set(sd), set(sd) - set(exp)
        require(not missing and not extra,
                f"{label}: missing {sorted(missing)}, unexpected {sorted(extra)}")
        for name, shape in exp.items():
            require(tuple(sd[name].shape) == shape,
                    f"{label}: {name} has shape {tuple(sd[name].shape)}, expected {shape}")
            require(sd[name].dtype == torch.float32, f"{label}: {name} is {sd[name].dtype}")
    for name in exp:
        require(torch.equal(sd_st[name], sd_pt[name]),
                f"checkpoint.pt and checkpoint.safetensors differ in {name}")
    t_len = trace["odometry"].shape[0]
    exp_t = expected_trace(cfg, t_len)
    missing, extra = set(exp_t) - set(trace), set(trace) - set(exp_t)
    require(not missing and not extra,
            f"trace: missing {sorted(missing)}, unexpected {sorted(extra)}")
    for name, (dtype, shape) in exp_t.items():
        require(trace[name].dtype == dtype, f"trace: {name} is {trace[name].dtype}, not {dtype}")
        require(trace[name].shape == shape, f"trace: {name} has shape {trace[name].shape}, "
                                            f"expected {shape}")
    require(trace["episode_start"][0] == 1, "trace: episode_start[0] must be 1")
    return t_len


# --------------------------------------------------------------------------------------------
# 2. episode rules, independently in f64
# --------------------------------------------------------------------------------------------


def episode_reference_f64(trace, radius):
    odo = trace["odometry"].astype(np.float64)
    goal = trace["goal"].astype(np.float64)
    t_len = odo.shape[0]
    odom_in, goal_in = np.zeros((t_len, 5)), np.zeros((t_len, 3))
    reset = np.zeros(t_len, dtype=np.uint8)
    origin, done, g_in, gpt = None, False, None, None
    for t in range(t_len):
        x, y, th = odo[t, :3]
        if trace["episode_start"][t]:
            r, phi = goal[t]
            gpt = (r * math.cos(phi), r * math.sin(phi))
            origin = (x, y, th)
            g_in = (r, math.cos(phi), math.sin(phi))
            done = math.hypot(gpt[0] - x, gpt[1] - y) < radius
        elif not done and math.hypot(gpt[0] - x, gpt[1] - y) < radius:
            done = True
            reset[t] = 1
            origin = (x, y, th)
            c, s = math.cos(th), math.sin(th)
            dx, dy = gpt[0] - x, gpt[1] - y
            rx, ry = c * dx + s * dy, -s * dx + c * dy
            rho = math.hypot(rx, ry)
            g_in = (0.0, 1.0, 0.0) if rho == 0 else (rho, rx / rho, ry / rho)
        x0, y0, t0 = origin
        dx, dy = x - x0, y - y0
        c, s = math.cos(t0), math.sin(t0)
        d = th - t0
        odom_in[t] = (c * dx + s * dy, -s * dx + c * dy, math.atan2(math.sin(d), math.cos(d)),
                      odo[t, 3], odo[t, 4])
        goal_in[t] = g_in
    return odom_in, goal_in, reset


def check_episodes(cfg, trace):
    a = len(cfg["actions"])
    rep = replay_inputs(trace["odometry"], trace["episode_start"], trace["goal"],
                        num_actions=a, reset_radius=cfg["reset_radius"])
    for name, mine in (("odom_input", rep.odom_input), ("goal_input", rep.goal_input),
                       ("reset", rep.reset)):
        bad = np.nonzero(np.any(mine.reshape(len(mine), -1) !=
                                trace[name].reshape(len(mine), -1), axis=1))[0]
        require(bad.size == 0, f"episode.py: {name} differs from the trace at steps {bad[:8]}")
    o64, g64, r64 = episode_reference_f64(trace, cfg["reset_radius"])
    require(np.array_equal(r64, trace["reset"]), "f64 episode rules: reset flags differ")
    d_odom = float(np.abs(o64 - trace["odom_input"]).max())
    d_goal = float(np.abs(g64 - trace["goal_input"]).max())
    require(d_odom < EPISODE_TOL and d_goal < EPISODE_TOL,
            f"f64 episode rules: odom_input {d_odom:.2e}, goal_input {d_goal:.2e}")
    clear = (trace["episode_start"] == 1) | (trace["reset"] == 1)
    pa = trace["prev_action"]
    require(np.all(pa[clear] == a), "prev_action must be A on starts and resets")
    require(np.all((pa[~clear] >= 0) & (pa[~clear] < a)), "prev_action out of range")
    require(not np.any(trace["reset"] & trace["episode_start"]), "reset on an episode start")
    return {"episodes": int(trace["episode_start"].sum()), "resets": int(trace["reset"].sum()),
            "f64_odom_input_maxdiff": d_odom, "f64_goal_input_maxdiff": d_goal}, clear


# --------------------------------------------------------------------------------------------
# 3. PyTorch replay
# --------------------------------------------------------------------------------------------


OUTPUTS = ("logits", "aux_goal", "value", "hidden")


def replay_torch(cfg, state, trace, clear):
    model = build_agent(cfg)
    model.load_state_dict(state, strict=True)
    model.eval()
    t_len = trace["odometry"].shape[0]
    out = {k: [] for k in OUTPUTS}
    hidden = model.initial_hidden()
    feats = torch.from_numpy(trace["features"])
    for t in range(t_len):
        if clear[t]:
            hidden = model.initial_hidden()
        logits, aux, value, hidden = model.step(
            feats[t].float(), torch.from_numpy(trace["odom_input"][t]),
            int(trace["prev_action"][t]), torch.from_numpy(trace["goal_input"][t]), hidden)
        out["logits"].append(logits.numpy())
        out["aux_goal"].append(aux.numpy())
        out["hidden"].append(hidden.numpy())
        if value is not None:
            out["value"].append(value.numpy())
    return {k: np.stack(v) for k, v in out.items() if v}


def compare(outputs, trace):
    res = {}
    for k, v in outputs.items():
        ref = trace[k]
        res[k] = {"max_abs": float(np.abs(v.astype(np.float64) - ref).max()),
                  "bit_exact": bool(np.array_equal(v.astype(np.float32), ref))}
    return res


# --------------------------------------------------------------------------------------------
# 4. numpy f64 reference of the contract formulas
# --------------------------------------------------------------------------------------------


def softmax(x, axis=-1):
    m = x.max(axis=axis, keepdims=True)
    e = np.exp(x - m)
    return e / e.sum(axis=axis, keepdims=True)


def sigmoid(x):
    return 1.0 / (1.0 + np.exp(-x))


_erf = np.frompyfunc(math.erf, 1, 1)


def act_fn(name):
    return {
        "relu": lambda x: np.maximum(x, 0.0),
        "tanh": np.tanh,
        "gelu": lambda x: 0.5 * x * (1.0 + _erf(x / math.sqrt(2.0)).astype(np.float64)),
        "identity": lambda x: x,
    }[name]


class ReferenceF64:
    """The contract's formulas on f64 copies of the checkpoint; no torch."""

    def __init__(self, cfg, state):
        self.cfg = cfg
        self.w = {k: v.detach().double().numpy() for k, v in state.items()}
        self.act = act_fn(cfg["activation"])

    def projector(self, f):
        w, p = self.w, self.cfg["projector"]
        kind = p["kind"]
        e = self.cfg["embed_dim"]
        if kind == "cap":
            heads, hd = p["heads"], e // p["heads"]
            wi, bi = w["projector.attention.in_proj_weight"], w["projector.attention.in_proj_bias"]
            q = w["projector.queries"] @ wi[:e].T + bi[:e]           # (K, E)
            k = f @ wi[e:2 * e].T + bi[e:2 * e]                       # (P, E)
            v = f @ wi[2 * e:].T + bi[2 * e:]                         # (P, E)
            heads_out = []
            for h in range(heads):
                sl = slice(h * hd, (h + 1) * hd)
                a = softmax(q[:, sl] @ k[:, sl].T / math.sqrt(hd))    # (K, P) over tokens
                heads_out.append(a @ v[:, sl])                        # (K, hd)
            o = np.concatenate(heads_out, 1)                          # (K, E)
            o = o @ w["projector.attention.out_proj.weight"].T + w["projector.attention.out_proj.bias"]
            flat = o.reshape(-1)                                      # query-major
        elif kind == "pap":
            qs = w["projector.queries"]
            if p.get("score", "dot") == "dot":
                q = qs @ w["projector.query_proj.weight"].T + w["projector.query_proj.bias"]
                k = f @ w["projector.key_proj.weight"].T + w["projector.key_proj.bias"]
                s = q @ k.T / math.sqrt(e)
            else:
                qn = np.maximum(np.linalg.norm(qs, axis=1), 1e-8)
                fn = np.maximum(np.linalg.norm(f, axis=1), 1e-8)
                s = w["projector.logit_scale"] * (qs @ f.T) / (qn[:, None] * fn[None, :])
            flat = softmax(s, 1).reshape(-1)                          # [a_1 .. a_K]
        elif kind == "lpr":
            flat = (f @ w["projector.reduce.weight"].T + w["projector.reduce.bias"]).reshape(-1)
        elif kind == "pca":
            flat = ((f - w["projector.mean"]) @ w["projector.components"].T).reshape(-1)
        elif kind == "sap":
            q = f @ w["projector.query.weight"].T + w["projector.query.bias"]
            k = f @ w["projector.key.weight"].T + w["projector.key.bias"]
            v = f @ w["projector.value.weight"].T + w["projector.value.bias"]
            flat = (softmax(q @ k.T / math.sqrt(p["qk_dim"]), 1) @ v).reshape(-1)
        elif kind == "lidar":
            x = f.T                                                   # (1, B)
            for i, (k, s) in enumerate(zip(p["kernels"], p["strides"])):
                wc, pad = w[f"projector.convs.{i}.weight"], k // 2    # (C, C_in, k)
                xp = np.concatenate([x[:, x.shape[1] - pad:], x, x[:, :pad]], 1)
                n = (xp.shape[1] - k) // s + 1
                y = sum(wc[:, :, j] @ xp[:, j:j + s * (n - 1) + 1:s] for j in range(k))
                x = self.act(y + w[f"projector.convs.{i}.bias"][:, None])
            flat = x.reshape(-1)                                      # channel-major
        return w["projector.fc.weight"] @ flat + w["projector.fc.bias"]

    def step(self, f, odom, prev, goal, hidden):
        w, cfg = self.w, self.cfg
        x = np.concatenate([
            self.projector(f),
            self.act(w["odom_encoder.0.weight"] @ odom + w["odom_encoder.0.bias"]),
            w["action_embedding.weight"][prev],
            self.act(w["goal_encoder.0.weight"] @ goal + w["goal_encoder.0.bias"]),
        ])
        hs = cfg["hidden_size"]
        new = np.zeros_like(hidden)
        for layer in range(cfg["num_layers"]):
            h = hidden[layer]
            gi = w[f"memory.weight_ih_l{layer}"] @ x + w[f"memory.bias_ih_l{layer}"]
            gh = w[f"memory.weight_hh_l{layer}"] @ h + w[f"memory.bias_hh_l{layer}"]
            r = sigmoid(gi[:hs] + gh[:hs])
            z = sigmoid(gi[hs:2 * hs] + gh[hs:2 * hs])
            n = np.tanh(gi[2 * hs:] + r * gh[2 * hs:])  # b_hn inside the product
            new[layer] = (1.0 - z) * n + z * h
            x = new[layer]
        top = new[-1]
        logits = w["policy_head.weight"] @ top + w["policy_head.bias"]
        aux = w["aux_head.weight"] @ top + w["aux_head.bias"]
        value = (w["value_head.weight"] @ top + w["value_head.bias"]
                 if cfg["has_value_head"] else None)
        return logits, aux, value, new


def replay_reference(cfg, state, trace, clear, max_steps=None):
    ref = ReferenceF64(cfg, state)
    t_len = trace["odometry"].shape[0] if max_steps is None else \
        min(max_steps, trace["odometry"].shape[0])
    shape = (cfg["num_layers"], cfg["hidden_size"])
    hidden = np.zeros(shape)
    out = {k: [] for k in OUTPUTS}
    for t in range(t_len):
        if clear[t]:
            hidden = np.zeros(shape)
        logits, aux, value, hidden = ref.step(
            trace["features"][t].astype(np.float64), trace["odom_input"][t].astype(np.float64),
            int(trace["prev_action"][t]), trace["goal_input"][t].astype(np.float64), hidden)
        out["logits"].append(logits)
        out["aux_goal"].append(aux)
        out["hidden"].append(hidden.copy())
        if value is not None:
            out["value"].append(value)
    outs = {k: np.stack(v) for k, v in out.items() if v}
    return {k: float(np.abs(v - trace[k][:t_len]).max()) for k, v in outs.items()}, t_len


def check_fixture(path, max_reference_steps=None, replay_tol=REPLAY_TOL):
    t0 = time.time()
    with open(os.path.join(path, "config.json")) as fh:
        cfg = json.load(fh)
    files = sorted(os.listdir(path))
    require(files == ["checkpoint.pt", "checkpoint.safetensors", "config.json",
                      "trace.safetensors"], f"unexpected files in the fixture dir: {files}")
    sd_st = load_torch(os.path.join(path, "checkpoint.safetensors"))
    sd_pt = torch.load(os.path.join(path, "checkpoint.pt"), map_location="cpu",
                       weights_only=True)
    trace = load_numpy(os.path.join(path, "trace.safetensors"))
    t_len = check_schema(cfg, sd_st, sd_pt, trace)
    report = {"fixture": path, "steps": t_len}
    ep, clear = check_episodes(cfg, trace)
    report.update(ep)
    for label, sd in (("replay_safetensors", sd_st), ("replay_pt", sd_pt)):
        res = compare(replay_torch(cfg, sd, trace, clear), trace)
        report[label] = res
        worst = max(r["max_abs"] for r in res.values())
        require(worst <= replay_tol, f"{label}: max abs diff {worst:.3e} > {replay_tol}")
    diffs, n = replay_reference(cfg, sd_st, trace, clear, max_reference_steps)
    report["reference_f64"] = {"steps": n, **diffs}
    worst = max(diffs.values())
    require(worst < REFERENCE_TOL, f"f64 reference: max abs diff {worst:.3e} >= {REFERENCE_TOL}")
    report["seconds"] = round(time.time() - t0, 1)
    return report


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(description=__doc__,
                                 formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("dirs", nargs="*", help="fixture directories (default: weights/fixtures/*)")
    ap.add_argument("--max-reference-steps", type=int,
                    help="limit the (slow) f64 reference to the first N steps")
    ap.add_argument("--replay-tol", type=float, default=REPLAY_TOL,
                    help="the PyTorch replay's limit (default 1e-6: bit-exact on the CPU and "
                         "torch that wrote the fixture; another CPU's f32 sums round apart, "
                         "1e-4 covers them over a fixture's episodes)")
    ap.add_argument("--json", help="write the reports here")
    args = ap.parse_args(argv)
    torch.set_num_threads(1)
    dirs = args.dirs or sorted(d for d in glob.glob(os.path.join(REPO, "weights", "fixtures", "*"))
                               if os.path.isdir(d))
    if not dirs:
        print("no fixtures found", file=sys.stderr)
        return 1
    reports, failed = [], 0
    for d in dirs:
        try:
            rep = check_fixture(d, args.max_reference_steps, args.replay_tol)
            rep["ok"] = True
            exact = all(r["bit_exact"] for k in ("replay_safetensors", "replay_pt")
                        for r in rep[k].values())
            ref = max(v for k, v in rep["reference_f64"].items() if k != "steps")
            print(f"OK   {os.path.basename(d.rstrip('/')):14s} T={rep['steps']:<5d} "
                  f"episodes={rep['episodes']:<3d} resets={rep['resets']:<3d} "
                  f"replay {'bit-exact' if exact else f'within {args.replay_tol:g}'} (st, pt); "
                  f"f64 ref max|diff|={ref:.2e}; episode f64 "
                  f"{max(rep['f64_odom_input_maxdiff'], rep['f64_goal_input_maxdiff']):.1e} "
                  f"({rep['seconds']}s)")
        except CheckFailed as exc:
            failed += 1
            rep = {"fixture": d, "ok": False, "error": str(exc)}
            print(f"FAIL {d}: {exc}")
        reports.append(rep)
    if args.json:
        with open(args.json, "w") as fh:
            json.dump(reports, fh, indent=1)
    return 1 if failed else 0


if __name__ == "__main__":
    sys.exit(main())
