#!/usr/bin/env python3
"""Tiny random ViTs of the five families, their checkpoints in the published layouts, and the
PyTorch reference outputs that vit/tests/vit_parity.rs compares candle against.

Run from the repository root with the project venv (scripts/setup_venv.sh):

    .venv/bin/python vit/reference/make_fixtures.py            # writes weights/vit/

Which upstream code produces each reference is listed in vit/reference/README.md. The
models are random (fixed seeds): the point is the arithmetic, not the features.
"""

import argparse
import json
import math
import os
from pathlib import Path

import numpy as np
import torch
import torch.nn.functional as F
from PIL import Image
from safetensors.torch import save_file

import timm
from timm.models.vision_transformer import VisionTransformer
import transformers
from transformers import (
    Dinov2Config,
    Dinov2Model,
    Dinov2WithRegistersConfig,
    Dinov2WithRegistersModel,
    DINOv3ViTConfig,
    DINOv3ViTModel,
)

torch.set_num_threads(1)
torch.use_deterministic_algorithms(True)

IMAGENET_MEAN = (0.485, 0.456, 0.406)
IMAGENET_STD = (0.229, 0.224, 0.225)
CLIP_MEAN = (0.48145466, 0.4578275, 0.40821073)
CLIP_STD = (0.26862954, 0.26130258, 0.27577711)

E, HEADS, DEPTH, MLP_RATIO = 32, 2, 2, 2


def randomise(module: torch.nn.Module, seed: int):
    """Overwrite every parameter with values large enough that each term matters (default inits
    such as LayerScale 1e-5 would hide whole blocks)."""
    g = torch.Generator().manual_seed(seed)
    with torch.no_grad():
        for name, p in module.named_parameters():
            if "norm" in name and name.endswith("weight") or "layernorm.weight" in name:
                p.copy_(1.0 + 0.2 * torch.randn(p.shape, generator=g))
            elif name.endswith("gamma") or "lambda1" in name:
                p.copy_(0.5 + 0.3 * torch.randn(p.shape, generator=g))
            else:
                p.copy_(0.3 * torch.randn(p.shape, generator=g))


def images01(seed: int, b: int, h: int, w: int) -> torch.Tensor:
    """Pixels in [0, 1], rounded to f16 so that they are stored exactly at half the size."""
    g = torch.Generator().manual_seed(seed)
    return torch.rand((b, 3, h, w), generator=g).half().float()


def normalise(x, mean, std):
    return (x - torch.tensor(mean).view(1, 3, 1, 1)) / torch.tensor(std).view(1, 3, 1, 1)


def contiguous(d):
    return {k: v.detach().contiguous().clone() for k, v in d.items()}


def timm_vit(patch, img, *, reg_tokens=0, no_embed_class=False, init_values=None, dynamic=True):
    return VisionTransformer(
        img_size=img,
        patch_size=patch,
        embed_dim=E,
        depth=DEPTH,
        num_heads=HEADS,
        mlp_ratio=MLP_RATIO,
        qkv_bias=True,
        init_values=init_values,
        class_token=True,
        reg_tokens=reg_tokens,
        no_embed_class=no_embed_class,
        global_pool="",
        num_classes=0,
        dynamic_img_size=dynamic,
    ).eval()


# --- port of facebookresearch/dinov2 DinoVisionTransformer (also DUNE's encoder) -------------
# interpolate_pos_encoding and prepare_tokens_with_masks, applied on top of timm's blocks and
# final norm (which are the same modules: pre-norm, LayerScale, erf GELU, eps 1e-6).


def dinov2_interpolate_pos_encoding(pos_embed, npatch, w, h, patch_size, antialias, offset):
    previous_dtype = pos_embed.dtype
    N = pos_embed.shape[1] - 1
    if npatch == N and w == h:
        return pos_embed
    pos_embed = pos_embed.float()
    class_pos_embed = pos_embed[:, 0]
    patch_pos_embed = pos_embed[:, 1:]
    dim = pos_embed.shape[-1]
    w0 = w // patch_size
    h0 = h // patch_size
    M = int(math.sqrt(N))
    assert N == M * M
    kwargs = {}
    if offset:
        sx = float(w0 + offset) / M
        sy = float(h0 + offset) / M
        kwargs["scale_factor"] = (sx, sy)
    else:
        kwargs["size"] = (w0, h0)
    patch_pos_embed = F.interpolate(
        patch_pos_embed.reshape(1, M, M, dim).permute(0, 3, 1, 2),
        mode="bicubic",
        antialias=antialias,
        **kwargs,
    )
    assert (w0, h0) == patch_pos_embed.shape[-2:]
    patch_pos_embed = patch_pos_embed.permute(0, 2, 3, 1).view(1, -1, dim)
    return torch.cat((class_pos_embed.unsqueeze(0), patch_pos_embed), dim=1).to(previous_dtype)


def dinov2_forward(model, x, orig, antialias, offset):
    """`orig`: the facebookresearch state dict (cls_token, pos_embed with the CLS entry,
    register_tokens); `model`: the timm module whose blocks/norm hold the same weights."""
    B, nc, w, h = x.shape
    t = model.patch_embed.proj(x).flatten(2).transpose(1, 2)
    t = torch.cat((orig["cls_token"].expand(B, -1, -1), t), dim=1)
    t = t + dinov2_interpolate_pos_encoding(
        orig["pos_embed"], t.shape[1] - 1, w, h, model.patch_embed.proj.kernel_size[0], antialias, offset
    )
    if "register_tokens" in orig:
        t = torch.cat((t[:, :1], orig["register_tokens"].expand(B, -1, -1), t[:, 1:]), dim=1)
    for blk in model.blocks:
        t = blk(t)
    return model.norm(t)


def timm_to_dinov2_orig(sd, seed, num_reg):
    """timm -> facebookresearch names (the inverse of timm's _convert_dinov2). For the
    no_embed_class register layout, a random CLS position is split off the folded CLS token."""
    out = {}
    for k, v in sd.items():
        if k == "reg_token":
            out["register_tokens"] = v
        else:
            out[k] = v
    if num_reg:
        g = torch.Generator().manual_seed(seed)
        cls_pos = 0.3 * torch.randn((1, 1, E), generator=g)
        out["cls_token"] = sd["cls_token"] - cls_pos
        out["pos_embed"] = torch.cat([cls_pos, sd["pos_embed"]], dim=1)
    out["mask_token"] = torch.zeros(1, E)
    return out


def dinov2_orig_to_hf(orig, depth):
    hf = {
        "embeddings.cls_token": orig["cls_token"],
        "embeddings.mask_token": orig["mask_token"],
        "embeddings.position_embeddings": orig["pos_embed"],
        "embeddings.patch_embeddings.projection.weight": orig["patch_embed.proj.weight"],
        "embeddings.patch_embeddings.projection.bias": orig["patch_embed.proj.bias"],
        "layernorm.weight": orig["norm.weight"],
        "layernorm.bias": orig["norm.bias"],
    }
    if "register_tokens" in orig:
        hf["embeddings.register_tokens"] = orig["register_tokens"]
    for i in range(depth):
        s, d = f"blocks.{i}.", f"encoder.layer.{i}."
        q, k, v = orig[s + "attn.qkv.weight"].chunk(3, 0)
        qb, kb, vb = orig[s + "attn.qkv.bias"].chunk(3, 0)
        a = d + "attention.attention."
        hf.update({
            a + "query.weight": q, a + "query.bias": qb,
            a + "key.weight": k, a + "key.bias": kb,
            a + "value.weight": v, a + "value.bias": vb,
            d + "attention.output.dense.weight": orig[s + "attn.proj.weight"],
            d + "attention.output.dense.bias": orig[s + "attn.proj.bias"],
            d + "layer_scale1.lambda1": orig[s + "ls1.gamma"],
            d + "layer_scale2.lambda1": orig[s + "ls2.gamma"],
        })
        for n in ["norm1", "norm2", "mlp.fc1", "mlp.fc2"]:
            for p in ["weight", "bias"]:
                hf[f"{d}{n}.{p}"] = orig[f"{s}{n}.{p}"]
    return hf


def hf_hub_to_v5(hf):
    """Published hub names -> transformers 5 module names (its conversion_mapping renames)."""
    ren = [("attention.attention.query", "attention.q_proj"), ("attention.attention.key", "attention.k_proj"),
           ("attention.attention.value", "attention.v_proj"), ("attention.output.dense", "attention.o_proj")]
    out = {}
    for k, v in hf.items():
        for a, b in ren:
            k = k.replace(a, b)
        out[k] = v
    return out


def vit_config_json(family, patch, input_hw, *, num_cls=1, num_reg=0, layer_scale=True, eps=1e-6,
                    pos_interp, rope_base=None, mean=IMAGENET_MEAN, std=IMAGENET_STD):
    return {
        "family": family, "embed_dim": E, "depth": DEPTH, "num_heads": HEADS, "patch_size": patch,
        "layer_norm_eps": eps, "num_cls_tokens": num_cls, "num_registers": num_reg,
        "layer_scale": layer_scale, "pos_interp": pos_interp, "rope_base": rope_base,
        "input_size": list(input_hw), "mean": list(mean), "std": list(std),
    }


def bicubic(aa, offset):
    return {"kind": "bicubic", "antialias": aa, "offset": offset}


class Writer:
    def __init__(self, out: Path):
        self.out = out
        self.manifest = {}

    def case(self, name, *, config, weights, images, reference, num_prefix, pth=None, pth_wrap=None, extra_weights=()):
        """One parity case: a checkpoint (safetensors, optionally also .pth), the [0,1] images,
        the reference token sequence [prefix..., patches...] after the final norm."""
        files = {}
        if isinstance(weights, str):  # reuse another case's checkpoint
            files["weights"] = weights
        else:
            wfile = f"{name}.safetensors"
            save_file(contiguous(weights), self.out / wfile)
            files["weights"] = wfile
        if pth is not None:
            pfile = f"{name}.pth"
            torch.save(pth, self.out / pfile)
            files["weights_pth"] = pfile
        for tag, sd in extra_weights:
            f = f"{name}_{tag}.safetensors"
            save_file(contiguous(sd), self.out / f)
            files[f"weights_{tag}"] = f
        rfile = f"{name}_ref.safetensors"
        save_file({"images01": images.half().contiguous(), "tokens": reference.detach().contiguous()}, self.out / rfile)
        files["reference"] = rfile
        cfile = f"{name}_config.json"
        (self.out / cfile).write_text(json.dumps(config, indent=1) + "\n")
        files["config"] = cfile
        self.manifest[name] = {**files, "num_prefix_tokens": num_prefix}
        print(f"{name}: tokens {tuple(reference.shape)} |max| {reference.abs().max():.3f}")


@torch.no_grad()
def dinov2_cases(w: Writer):
    # No registers: pos grid 5x5 (70 px), non-square 56 x 84 input (4 x 6 patches).
    m = timm_vit(14, 70, init_values=1.0)
    randomise(m, 1)
    x01 = images01(11, 2, 56, 84)
    x = normalise(x01, IMAGENET_MEAN, IMAGENET_STD)
    sd = m.state_dict()
    orig = timm_to_dinov2_orig(sd, 0, 0)
    ref = dinov2_forward(m, x, orig, antialias=False, offset=0.1)
    cfg = vit_config_json("dinov2", 14, (56, 84), pos_interp=bicubic(False, 0.1))
    w.case("dinov2", config=cfg, weights=orig, images=x01, reference=ref, num_prefix=1, pth=orig)

    # timm's own forward (dynamic_img_size: antialiased bicubic to the new size).
    ref_timm = m.forward_features(x)
    cfg_timm = dict(cfg, pos_interp=bicubic(True, 0.0))
    w.case("dinov2_timm", config=cfg_timm, weights=sd, images=x01, reference=ref_timm, num_prefix=1)

    # transformers Dinov2Model (plain bicubic to the new size).
    hcfg = Dinov2Config(hidden_size=E, num_hidden_layers=DEPTH, num_attention_heads=HEADS, mlp_ratio=MLP_RATIO,
                        image_size=70, patch_size=14, layer_norm_eps=1e-6, layerscale_value=1.0,
                        attn_implementation="eager")
    hf = Dinov2Model(hcfg).eval()
    hf_sd = dinov2_orig_to_hf(orig, DEPTH)
    hf.load_state_dict(hf_hub_to_v5(hf_sd), strict=True)
    ref_hf = hf(pixel_values=x).last_hidden_state
    cfg_hf = dict(cfg, pos_interp=bicubic(False, 0.0))
    w.case("dinov2_hf", config=cfg_hf, weights=hf_sd, images=x01, reference=ref_hf, num_prefix=1,
           extra_weights=[("v5", hf_hub_to_v5(hf_sd))])

    # With 4 registers (timm no_embed_class layout), same grid and input.
    m = timm_vit(14, 70, reg_tokens=4, no_embed_class=True, init_values=1.0)
    randomise(m, 2)
    x01 = images01(12, 2, 56, 84)
    x = normalise(x01, IMAGENET_MEAN, IMAGENET_STD)
    sd = m.state_dict()
    orig = timm_to_dinov2_orig(sd, 3, 4)
    ref = dinov2_forward(m, x, orig, antialias=True, offset=0.0)
    ref_timm = m.forward_features(x)
    assert (ref - ref_timm).abs().max() < 1e-5, "timm and dinov2 semantics agree with registers"
    hcfg = Dinov2WithRegistersConfig(hidden_size=E, num_hidden_layers=DEPTH, num_attention_heads=HEADS,
                                     mlp_ratio=MLP_RATIO, image_size=70, patch_size=14, layer_norm_eps=1e-6,
                                     num_register_tokens=4, attn_implementation="eager")
    hf = Dinov2WithRegistersModel(hcfg).eval()
    hf_sd = dinov2_orig_to_hf(orig, DEPTH)
    hf.load_state_dict(hf_hub_to_v5(hf_sd), strict=True)
    ref_hf = hf(pixel_values=x).last_hidden_state
    assert (ref - ref_hf).abs().max() < 1e-5, "transformers agrees with dinov2 semantics with registers"
    cfg = vit_config_json("dinov2", 14, (56, 84), num_reg=4, pos_interp=bicubic(True, 0.0))
    w.case("dinov2_reg", config=cfg, weights=orig, images=x01, reference=ref, num_prefix=5,
           extra_weights=[("timm", sd), ("hf", hf_sd)])


@torch.no_grad()
def dune_case(w: Writer):
    # DUNE's encoder: dinov2 code, 4 registers, antialias off, offset 0.1. Pos grid 6x6 (84 px,
    # standing in for 336/14 = 24); input 70 x 98 (5 x 7 patches).
    m = timm_vit(14, 84, init_values=1.0)
    randomise(m, 4)
    g = torch.Generator().manual_seed(5)
    sd = m.state_dict()
    orig = timm_to_dinov2_orig(sd, 0, 0)
    orig["register_tokens"] = 0.3 * torch.randn((1, 4, E), generator=g)
    x01 = images01(13, 2, 70, 98)
    x = normalise(x01, IMAGENET_MEAN, IMAGENET_STD)
    ref = dinov2_forward(m, x, orig, antialias=False, offset=0.1)
    # The published checkpoint: {"model": {"encoder.*", "projectors.*", ...}, "args": Namespace}.
    full = {f"encoder.{k}": v for k, v in orig.items()}
    full["projectors.dino2reg_vitlarge_14.proj.weight"] = torch.zeros(8, E)
    full["teacher_norms.dino2reg_vitlarge_14.mean"] = torch.zeros(8)
    pth = {"model": contiguous(full), "args": argparse.Namespace(image_size=336, arch="vit_base")}
    cfg = vit_config_json("dune", 14, (70, 98), num_reg=4, pos_interp=bicubic(False, 0.1))
    w.case("dune", config=cfg, weights=full, images=x01, reference=ref, num_prefix=5, pth=pth)


@torch.no_grad()
def vc1_case(w: Writer):
    # VC-1: timm MAE ViT (no LayerScale), 64 px native (4 x 4 patches of 16), plus a
    # non-native 48 x 80 input through timm's dynamic resampling.
    m = timm_vit(16, 64, init_values=None)
    randomise(m, 6)
    sd = m.state_dict()
    x01 = images01(14, 2, 64, 64)
    ref = m.forward_features(normalise(x01, IMAGENET_MEAN, IMAGENET_STD))
    cfg = vit_config_json("vc1", 16, (64, 64), layer_scale=False, pos_interp=bicubic(True, 0.0))
    # The published MAE checkpoint keeps the pre-training decoder and mask token next to the
    # encoder, under "model".
    mae = dict(sd)
    mae["mask_token"] = torch.zeros(1, 1, 16)
    mae["decoder_embed.weight"] = torch.zeros(16, E)
    mae["decoder_blocks.0.norm1.weight"] = torch.ones(16)
    mae["decoder_pred.weight"] = torch.zeros(16 * 16 * 3, 16)
    w.case("vc1", config=cfg, weights=sd, images=x01, reference=ref, num_prefix=1, pth={"model": contiguous(mae)})
    x01 = images01(15, 1, 48, 80)
    ref = m.forward_features(normalise(x01, IMAGENET_MEAN, IMAGENET_STD))
    cfg = dict(cfg, input_size=[48, 80])
    w.case("vc1_resized", config=cfg, weights="vc1.safetensors", images=x01, reference=ref, num_prefix=1)


def dinov3_hf_to_orig(hf_sd, depth, periods):
    o = {
        "cls_token": hf_sd["embeddings.cls_token"],
        "storage_tokens": hf_sd["embeddings.register_tokens"],
        "mask_token": hf_sd["embeddings.mask_token"].reshape(1, E),
        "patch_embed.proj.weight": hf_sd["embeddings.patch_embeddings.weight"],
        "patch_embed.proj.bias": hf_sd["embeddings.patch_embeddings.bias"],
        "rope_embed.periods": periods,
        "norm.weight": hf_sd["norm.weight"],
        "norm.bias": hf_sd["norm.bias"],
    }
    for i in range(depth):
        s, d = f"layer.{i}.", f"blocks.{i}."
        a = s + "attention."
        o[d + "attn.qkv.weight"] = torch.cat([hf_sd[a + "q_proj.weight"], hf_sd[a + "k_proj.weight"], hf_sd[a + "v_proj.weight"]])
        # dinov3's LinearKMaskedBias: a stored key bias that the mask zeroes. Make it non-zero
        # so that a loader ignoring the mask fails.
        o[d + "attn.qkv.bias"] = torch.cat([hf_sd[a + "q_proj.bias"], torch.full((E,), 7.0), hf_sd[a + "v_proj.bias"]])
        o[d + "attn.qkv.bias_mask"] = torch.cat([torch.ones(E), torch.zeros(E), torch.ones(E)])
        o[d + "attn.proj.weight"] = hf_sd[a + "o_proj.weight"]
        o[d + "attn.proj.bias"] = hf_sd[a + "o_proj.bias"]
        o[d + "ls1.gamma"] = hf_sd[s + "layer_scale1.lambda1"]
        o[d + "ls2.gamma"] = hf_sd[s + "layer_scale2.lambda1"]
        for n in ["norm1", "norm2"]:
            for p in ["weight", "bias"]:
                o[f"{d}{n}.{p}"] = hf_sd[f"{s}{n}.{p}"]
        for src, dst in [("mlp.up_proj", "mlp.fc1"), ("mlp.down_proj", "mlp.fc2")]:
            for p in ["weight", "bias"]:
                o[f"{d}{dst}.{p}"] = hf_sd[f"{s}{src}.{p}"]
    return o


@torch.no_grad()
def dinov3_case(w: Writer):
    # transformers DINOv3ViTModel: head_dim 16 (4 frequencies per axis), 4 storage tokens,
    # non-square 48 x 80 input (3 x 5 patches of 16).
    cfg = DINOv3ViTConfig(hidden_size=E, intermediate_size=MLP_RATIO * E, num_hidden_layers=DEPTH,
                          num_attention_heads=HEADS, patch_size=16, image_size=64, num_register_tokens=4,
                          layer_norm_eps=1e-5, rope_theta=100.0, layerscale_value=1.0,
                          attn_implementation="eager")
    m = DINOv3ViTModel(cfg).eval()
    randomise(m, 7)
    with torch.no_grad():
        for i in range(DEPTH):
            assert m.model.layer[i].attention.k_proj.bias is None
    x01 = images01(16, 2, 48, 80)
    ref = m(pixel_values=normalise(x01, IMAGENET_MEAN, IMAGENET_STD)).last_hidden_state
    # transformers 5 names (`model.layer.N`); the hub files use `layer.N`.
    hf_sd = {k: v for k, v in m.state_dict().items() if "inv_freq" not in k}
    hub_sd = {k.replace("model.layer.", "layer."): v for k, v in hf_sd.items()}
    head_dim = E // HEADS
    periods = 100.0 ** (2 * torch.arange(head_dim // 4, dtype=torch.float32) / (head_dim // 2))
    orig = dinov3_hf_to_orig(hub_sd, DEPTH, periods)
    jcfg = vit_config_json("dinov3", 16, (48, 80), num_reg=4, eps=1e-5, pos_interp={"kind": "none"}, rope_base=100.0)
    w.case("dinov3", config=jcfg, weights=hub_sd, images=x01, reference=ref, num_prefix=5, pth=orig,
           extra_weights=[("v5", hf_sd)])


# --- port of NVlabs/RADIO (radio/vit_patch_generator.py, cls_token.py, input_conditioner.py,
# enable_cpe_support.py::_forward_cpe), eval mode, on timm's VisionTransformer blocks. ---------


def radio_pos_embed(pos_embed, num_rows, num_cols, input_dims):
    if (num_rows, num_cols) == input_dims:
        return pos_embed
    pe = pos_embed.reshape(1, num_rows, num_cols, -1).permute(0, 3, 1, 2)

    def window_select(pe):
        if input_dims[0] < pe.shape[-2]:
            pe = pe[..., : input_dims[0], :]
        if input_dims[1] < pe.shape[-1]:
            pe = pe[..., :, : input_dims[1]]
        return pe

    # cpe_mode, eval
    max_dim = max(input_dims)
    pe = F.interpolate(pe.float(), size=(max_dim, max_dim), align_corners=False, mode="bilinear").to(pe.dtype)
    pe = window_select(pe)
    if pe.shape[-2:] != input_dims:
        pe = F.interpolate(pe.float(), size=input_dims, align_corners=False, mode="bilinear").to(pe.dtype)
    return pe.flatten(2).permute(0, 2, 1)


def radio_forward(model, sd, x01, patch):
    x = (x01 - sd["radio_model.input_conditioner.norm_mean"]) / sd["radio_model.input_conditioner.norm_std"]
    B, C, H, W = x.shape
    py, px = H // patch, W // patch
    patches = x.reshape(B, C, py, patch, px, patch).permute(0, 2, 4, 1, 3, 5).reshape(B, py * px, C * patch * patch)
    patches = patches @ sd["radio_model.model.patch_generator.embedder.weight"].T
    side = int(math.isqrt(sd["radio_model.model.patch_generator.pos_embed"].shape[1]))
    patches = patches + radio_pos_embed(sd["radio_model.model.patch_generator.pos_embed"], side, side, (py, px))
    token = sd["radio_model.model.patch_generator.cls_token.token"]
    t = torch.cat([token.unsqueeze(0).expand(B, -1, -1), patches], dim=1)
    for blk in model.blocks:
        t = blk(t)
    return model.norm(t)


@torch.no_grad()
def radio_case(w: Writer):
    # 2 summary tokens + 2 registers, CPE grid 8 x 8 (max_img_size 128), input 48 x 80.
    m = timm_vit(16, 64, init_values=None)
    randomise(m, 8)
    g = torch.Generator().manual_seed(9)
    sd = {f"radio_model.model.{k}": v for k, v in m.state_dict().items()
          if k.startswith("blocks.") or k.startswith("norm.")}
    sd["radio_model.model.patch_generator.embedder.weight"] = 0.3 * torch.randn((E, 3 * 16 * 16), generator=g)
    sd["radio_model.model.patch_generator.pos_embed"] = 0.3 * torch.randn((1, 64, E), generator=g)
    sd["radio_model.model.patch_generator.cls_token.token"] = 0.3 * torch.randn((4, E), generator=g)
    sd["radio_model.input_conditioner.norm_mean"] = torch.tensor(CLIP_MEAN).view(3, 1, 1)
    sd["radio_model.input_conditioner.norm_std"] = torch.tensor(CLIP_STD).view(3, 1, 1)
    sd["radio_model.summary_idxs"] = torch.tensor([0, 1])
    sd["radio_model.adaptors.clip.head.weight"] = torch.zeros(4, E)
    x01 = images01(17, 2, 48, 80)
    ref = radio_forward(m, sd, x01, 16)
    # The config's mean/std are deliberately not RADIO's: the loader must take the checkpoint's.
    cfg = vit_config_json("radio", 16, (48, 80), num_cls=2, num_reg=2, layer_scale=False,
                          pos_interp={"kind": "cpe", "align_corners": False},
                          mean=IMAGENET_MEAN, std=IMAGENET_STD)
    w.case("radio", config=cfg, weights=sd, images=x01, reference=ref, num_prefix=4, pth={"state_dict": contiguous(sd)})

    # torch.hub's `.pth.tar` layout: `base_model.*`, teacher heads, and a FeatureNormalizer that
    # RADIOModel._extract_final applies to the patch features: (f - mean) @ tx.T.
    hub = {}
    for k, v in sd.items():
        k = k[len("radio_model."):]
        hub[k.replace("model.", "base_model.", 1) if k.startswith("model.") else k] = v
    del hub["summary_idxs"], hub["adaptors.clip.head.weight"]
    hub["_heads.0.weight"] = torch.zeros(4, E)
    hub["_feature_projections.0.weight"] = torch.zeros(4, E)
    hub["_feature_normalizer.mean"] = 0.3 * torch.randn((E,), generator=g)
    hub["_feature_normalizer.tx"] = torch.eye(E) + 0.2 * torch.randn((E, E), generator=g)
    ref_hub = ref.clone()
    ref_hub[:, 4:] = (ref[:, 4:] - hub["_feature_normalizer.mean"]) @ hub["_feature_normalizer.tx"].T
    w.case("radio_hub", config=cfg, weights=hub, images=x01, reference=ref_hub, num_prefix=4,
           pth={"state_dict": contiguous(hub), "args": argparse.Namespace(model="vit_base_patch16_224")})


# --- the checkpoint-layout rules at the published grids: a 37 x 37 table (518 px / 14) read
# by a 16 x 16 grid (224 px / 14), where offset, size and antialias all give different values.
# Patch 4 (64 px) and embed 16 keep the files small; `pos_interp: from_layout` makes candle pick
# the rule from the checkpoint's layout, as the presets do.

G37_TABLE, G37_PATCH, G37_PX = 37, 4, 64
FROM_LAYOUT = {"kind": "from_layout"}


class embed_dim:
    """Runs the helpers above (which read the module's E) at another embedding width."""

    def __init__(self, e):
        self.e = e

    def __enter__(self):
        global E
        self.saved, E = E, self.e

    def __exit__(self, *exc):
        global E
        E = self.saved


@torch.no_grad()
def grid37_cases(w: Writer):
    table_px = G37_TABLE * G37_PATCH
    with embed_dim(16):
        x01 = images01(31, 1, G37_PX, G37_PX)
        x = normalise(x01, IMAGENET_MEAN, IMAGENET_STD)
        cfg = vit_config_json("dinov2", G37_PATCH, (G37_PX, G37_PX), pos_interp=FROM_LAYOUT)

        # No registers: torch.hub (offset 0.1), timm (antialias), transformers (size).
        m = timm_vit(G37_PATCH, table_px, init_values=1.0)
        randomise(m, 32)
        sd = m.state_dict()
        orig = timm_to_dinov2_orig(sd, 0, 0)
        ref = dinov2_forward(m, x, orig, antialias=False, offset=0.1)
        w.case("dinov2_g37", config=cfg, weights=orig, images=x01, reference=ref, num_prefix=1)
        w.case("dinov2_timm_g37", config=cfg, weights=sd, images=x01, reference=m.forward_features(x),
               num_prefix=1)
        hcfg = Dinov2Config(hidden_size=E, num_hidden_layers=DEPTH, num_attention_heads=HEADS,
                            mlp_ratio=MLP_RATIO, image_size=table_px, patch_size=G37_PATCH,
                            layer_norm_eps=1e-6, layerscale_value=1.0, attn_implementation="eager")
        hf = Dinov2Model(hcfg).eval()
        hf_sd = dinov2_orig_to_hf(orig, DEPTH)
        hf.load_state_dict(hf_hub_to_v5(hf_sd), strict=True)
        w.case("dinov2_hf_g37", config=cfg, weights=hf_sd, images=x01,
               reference=hf(pixel_values=x).last_hidden_state, num_prefix=1,
               extra_weights=[("v5", hf_hub_to_v5(hf_sd))])

        # 4 registers: torch.hub's _reg models, timm and transformers agree (antialias, size).
        m = timm_vit(G37_PATCH, table_px, reg_tokens=4, no_embed_class=True, init_values=1.0)
        randomise(m, 33)
        sd = m.state_dict()
        orig = timm_to_dinov2_orig(sd, 34, 4)
        ref = dinov2_forward(m, x, orig, antialias=True, offset=0.0)
        assert (ref - m.forward_features(x)).abs().max() < 1e-5, "timm agrees with the _reg rule"
        hcfg = Dinov2WithRegistersConfig(hidden_size=E, num_hidden_layers=DEPTH, num_attention_heads=HEADS,
                                         mlp_ratio=MLP_RATIO, image_size=table_px, patch_size=G37_PATCH,
                                         layer_norm_eps=1e-6, num_register_tokens=4,
                                         attn_implementation="eager")
        hf = Dinov2WithRegistersModel(hcfg).eval()
        hf_sd = dinov2_orig_to_hf(orig, DEPTH)
        hf.load_state_dict(hf_hub_to_v5(hf_sd), strict=True)
        assert (ref - hf(pixel_values=x).last_hidden_state).abs().max() < 1e-5, "transformers agrees too"
        w.case("dinov2_reg_g37", config=dict(cfg, num_registers=4), weights=orig, images=x01, reference=ref,
               num_prefix=5, extra_weights=[("timm", sd), ("hf", hf_sd)])

        # DUNE: dinov2's plain-model rule (offset 0.1, no antialias) with 4 registers.
        m = timm_vit(G37_PATCH, table_px, init_values=1.0)
        randomise(m, 35)
        orig = timm_to_dinov2_orig(m.state_dict(), 0, 0)
        orig["register_tokens"] = 0.3 * torch.randn((1, 4, E), generator=torch.Generator().manual_seed(36))
        ref = dinov2_forward(m, x, orig, antialias=False, offset=0.1)
        full = {f"encoder.{k}": v for k, v in orig.items()}
        w.case("dune_g37", config=dict(cfg, family="dune", num_registers=4), weights=full, images=x01,
               reference=ref, num_prefix=5)

        # VC-1: load_mae_encoder resizes the checkpoint's table once with timm's resize_pos_embed
        # (no antialias) into a model built for the input size, which then runs without resampling.
        src = timm_vit(G37_PATCH, table_px, init_values=None)
        randomise(src, 37)
        sd = src.state_dict()
        m = timm_vit(G37_PATCH, G37_PX, init_values=None, dynamic=False)
        resized = dict(sd, pos_embed=timm.models.vision_transformer.resize_pos_embed(
            sd["pos_embed"], m.pos_embed, 1, m.patch_embed.grid_size))
        m.load_state_dict(resized, strict=True)
        mae = dict(sd, mask_token=torch.zeros(1, 1, 8), **{"decoder_embed.weight": torch.zeros(8, E)})
        w.case("vc1_g37", config=dict(cfg, family="vc1", layer_scale=False), weights=mae, images=x01,
               reference=m.forward_features(x), num_prefix=1)


# --- LayerNorm eps: with the default scales every row's variance is near 1 and eps 1e-5 vs
# 1e-6 moves the output by ~5e-6. Shrinking the patch embedding, positions and prefix tokens
# makes the rows entering the first block near-constant (variance ~1e-6), where eps decides the
# first norm's scale by tens of percent.

EPS_SHRINK = 2e-4


def shrink(module, names):
    with torch.no_grad():
        for n, p in module.named_parameters():
            if any(n.startswith(k) for k in names):
                p.mul_(EPS_SHRINK)


@torch.no_grad()
def eps_cases(w: Writer):
    m = timm_vit(14, 70, init_values=1.0)
    randomise(m, 41)
    shrink(m, ["patch_embed.", "pos_embed", "cls_token"])
    x01 = images01(42, 1, 56, 84)
    ref = m.forward_features(normalise(x01, IMAGENET_MEAN, IMAGENET_STD))
    cfg = vit_config_json("dinov2", 14, (56, 84), pos_interp=bicubic(True, 0.0))
    w.case("dinov2_eps", config=cfg, weights=m.state_dict(), images=x01, reference=ref, num_prefix=1)

    hcfg = DINOv3ViTConfig(hidden_size=E, intermediate_size=MLP_RATIO * E, num_hidden_layers=DEPTH,
                           num_attention_heads=HEADS, patch_size=16, image_size=64, num_register_tokens=4,
                           layer_norm_eps=1e-5, rope_theta=100.0, layerscale_value=1.0,
                           attn_implementation="eager")
    m = DINOv3ViTModel(hcfg).eval()
    randomise(m, 43)
    shrink(m, ["embeddings."])
    x01 = images01(44, 1, 48, 80)
    ref = m(pixel_values=normalise(x01, IMAGENET_MEAN, IMAGENET_STD)).last_hidden_state
    hf_sd = {k: v for k, v in m.state_dict().items() if "inv_freq" not in k}
    jcfg = vit_config_json("dinov3", 16, (48, 80), num_reg=4, eps=1e-5, pos_interp={"kind": "none"}, rope_base=100.0)
    w.case("dinov3_eps", config=jcfg, weights=hf_sd, images=x01, reference=ref, num_prefix=5)


def letterbox(x01, size):
    """The paper's preprocessing, as in vit/src/preprocess.rs."""
    _, _, h, w = x01.shape
    th, tw = size
    if tw * h <= th * w:
        nh, nw = min((2 * h * tw + w) // (2 * w), th), tw
    else:
        nh, nw = th, min((2 * w * th + h) // (2 * h), tw)
    y = F.interpolate(x01, size=(nh, nw), mode="bilinear", align_corners=False)
    top, left = (th - nh) // 2, (tw - nw) // 2
    return F.pad(y, (left, tw - nw - left, top, th - nh - top), value=0.0)


@torch.no_grad()
def preprocess_case(out: Path, manifest):
    rng = np.random.default_rng(21)
    yy, xx = np.mgrid[0:120, 0:160]
    base = np.stack([xx * 255 / 159, yy * 255 / 119, (xx + yy) % 256], axis=-1)
    img = np.clip(base + rng.normal(0, 40, base.shape), 0, 255).astype(np.uint8)
    Image.fromarray(img).save(out / "camera_160x120.png", optimize=True)
    x01 = torch.from_numpy(np.array(Image.open(out / "camera_160x120.png"))).permute(2, 0, 1)[None].float() / 255.0
    tensors = {}
    for name, size in [("square_56", (56, 56)), ("wide_48x80", (48, 80)), ("tall_84x56", (84, 56))]:
        tensors[name] = normalise(letterbox(x01, size), IMAGENET_MEAN, IMAGENET_STD)[0].contiguous()
    save_file(tensors, out / "preprocess_ref.safetensors")
    manifest["preprocess"] = {"image": "camera_160x120.png", "reference": "preprocess_ref.safetensors",
                              "mean": list(IMAGENET_MEAN), "std": list(IMAGENET_STD)}


def main():
    ap = argparse.ArgumentParser()
    ap.add_argument("--out", default="weights/vit")
    args = ap.parse_args()
    out = Path(args.out)
    out.mkdir(parents=True, exist_ok=True)
    w = Writer(out)
    dinov2_cases(w)
    dune_case(w)
    vc1_case(w)
    dinov3_case(w)
    radio_case(w)
    grid37_cases(w)
    eps_cases(w)
    preprocess_case(out, w.manifest)
    # The script's path when the committed manifest was made (it lived in host-tools/ then):
    # kept, so that the manifest made again is byte-identical to the committed one.
    w.manifest["_generated_by"] = {
        "script": "host-tools/vit_ref/make_fixtures.py",
        "torch": torch.__version__, "timm": timm.__version__, "transformers": transformers.__version__,
    }
    (out / "manifest.json").write_text(json.dumps(w.manifest, indent=1, sort_keys=True) + "\n")
    total = sum(f.stat().st_size for f in out.iterdir())
    print(f"total {total / 1e6:.2f} MB in {out}")


if __name__ == "__main__":
    main()
