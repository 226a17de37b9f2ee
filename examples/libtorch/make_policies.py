#!/usr/bin/env python3
"""pi0- and RDT-shaped policies as TorchScript modules with seeded random weights.

Real widths, configurable depth (Debian python3-torch only, run with /usr/bin/python3):

  write    --policy pi0|rdt --out DIR [--enc-layers N] [--backbone-layers N]
           [--expert-layers N] [--dtype f32|bf16] [--seed S]
           writes DIR/<policy>.pt (TorchScript) and DIR/<policy>_heads.safetensors
           (the BFA++ heads, docs/file-formats.md names; the module carries the same heads as its
           `heads` method for the runtime-scores mode)
  check    --policy pi0|rdt --dir DIR --dump DUMP.safetensors
           reads what the C++ step wrote (inputs, encoder output, kept indices, actions)
           and checks: (1) kept equals an independent implementation of docs/semantics.md on the
           encoder output, (2) the actions equal this Python reference of the same step
           given the same kept indices (max abs difference <= 1e-5).

pi0 shape: SigLIP-So400m/14-like ViT at 224² (16x16 patches of 14 px, width 1152,
16 heads, MLP 4304) for 3 cameras -> projector to 2048 -> Gemma-2B-like prefix (width
2048, 8 query heads and 1 KV head of 256, GeGLU MLP 16384, RMSNorm, RoPE from explicit
position ids) over image + language tokens -> Gemma-300M-like action expert (width 1024,
same head layout, MLP 4096) attending to the prefix's K/V cache, 10 flow steps over 50
actions. RDT shape (RDT-1B's published configuration): the same ViT at 384² (27x27 =
729 tokens) for 3 cameras x 2 frames; MLP adaptors (2 layers, GELU) for the image tokens
(1152 -> 2048) and the language embeddings (4096 -> 2048), a 3-layer one for state and
actions (128 values + 128 mask -> 2048); position embeddings of the image condition (a
side array the pruner gathers); 28 DiT blocks (width 2048, 32 heads of 64, RMSNorm on
queries and keys, MLP 2048) over time + control frequency + state + 64 action tokens,
whose even blocks cross-attend the language condition and odd blocks the image
condition; 5 denoising steps. `act` uses the condition's K/V computed once per control
step (`kv`); `act_reference` projects them again in every denoising step, as the
published inference code does.
"""
import argparse
import json
import math
import os
import struct
import sys
from typing import List, Tuple

import numpy as np
import torch
from torch import Tensor, nn
import torch.nn.functional as F

# ----------------------------------------------------------------------------- shapes
VIT = dict(width=1152, heads=16, mlp=4304, patch=14, layers=27)
PI0 = dict(views=3, image=224, lang=48, vocab=1024, width=2048, heads=8, kv_heads=1,
           head_dim=256, mlp=16384, layers=18, expert_width=1024, expert_mlp=4096,
           expert_layers=18, actions=50, action_dim=32, flow_steps=10)
# RDT-1B: hidden 2048, 28 blocks, 32 heads, MLP hidden = hidden size, 64-action chunks of
# 128 values, 5 inference steps, 2 frames x 3 cameras of SigLIP tokens, language from T5
# (4096; 32 tokens here, its length varies with the instruction), frequency embedding 256.
RDT = dict(views=3, frames=2, image=384, lang=32, lang_dim=4096, width=2048, heads=32,
           mlp=2048, layers=28, actions=64, action_dim=128, steps=5, freq_dim=256,
           control_hz=25.0)
HEADS = dict(intra_hidden=256, inter_hidden=64)


# --tie and --mlp-scale (set from the command line before the modules are built).
OPTS = dict(tie=False, mlp_scale=1)


def stack(make, n):
    """n layers; with --tie all n are one module (the compute of n layers, the weights of
    one: what lets a full-depth step fit this machine's memory and disk)."""
    if OPTS["tie"] and n > 0:
        one = make(0)
        return nn.ModuleList([one] * n)
    return nn.ModuleList([make(i) for i in range(n)])


def mlp_width(w):
    return w // OPTS["mlp_scale"]


def grid_of(image):
    return image // VIT["patch"]


# ----------------------------------------------------------------------------- blocks
class RMSNorm(nn.Module):
    """y = x / sqrt(mean(x²) + eps) * (1 + w), in float32 (Gemma's form)."""

    def __init__(self, width: int):
        super().__init__()
        self.weight = nn.Parameter(torch.zeros(width))

    def forward(self, x: Tensor) -> Tensor:
        xf = x.float()
        y = xf * torch.rsqrt(xf.pow(2).mean(-1, keepdim=True) + 1e-6)
        return (y * (1.0 + self.weight.float())).to(x.dtype)


def rope(x: Tensor, pos: Tensor) -> Tensor:
    """Rotary embedding of x [H, T, d] at integer positions pos [T] (rotate-half form)."""
    d = x.shape[-1]
    half = d // 2
    inv = torch.pow(10000.0, -torch.arange(0, half, dtype=torch.float32) * 2.0 / d)
    ang = pos.to(torch.float32)[:, None] * inv[None, :]
    cos, sin = torch.cos(ang).to(x.dtype), torch.sin(ang).to(x.dtype)
    x1, x2 = x[..., :half], x[..., half:]
    return torch.cat([x1 * cos - x2 * sin, x2 * cos + x1 * sin], dim=-1)


def attend(q: Tensor, k: Tensor, v: Tensor) -> Tensor:
    """softmax(q kᵀ / sqrt(d)) v; q [H, T, d], k and v [1 or H, S, d]; softmax in f32.
    Operands are made head-major contiguous first: LibTorch 1.13's CPU bf16 batched matmul
    on a strided (permuted) operand is ~20x slower than on a contiguous one."""
    q, k, v = q.contiguous(), k.contiguous(), v.contiguous()
    s = torch.matmul(q, k.transpose(-1, -2)) * (1.0 / math.sqrt(q.shape[-1]))
    p = torch.softmax(s.float(), dim=-1).to(q.dtype)
    return torch.matmul(p, v)


class VitLayer(nn.Module):
    def __init__(self, width: int, heads: int, mlp: int):
        super().__init__()
        self.heads = heads
        self.norm1 = nn.LayerNorm(width, eps=1e-6)
        self.qkv = nn.Linear(width, 3 * width)
        self.proj = nn.Linear(width, width)
        self.norm2 = nn.LayerNorm(width, eps=1e-6)
        self.fc1 = nn.Linear(width, mlp)
        self.fc2 = nn.Linear(mlp, width)

    def forward(self, x: Tensor) -> Tensor:  # x [B, T, width]
        b, t, w = x.shape
        qkv = self.qkv(self.norm1(x)).view(b, t, 3, self.heads, w // self.heads)
        qkv = qkv.permute(2, 0, 3, 1, 4)  # 3, B, H, T, d
        a = attend(qkv[0], qkv[1], qkv[2]).transpose(1, 2).reshape(b, t, w)
        x = x + self.proj(a)
        return x + self.fc2(F.gelu(self.fc1(self.norm2(x)), approximate="tanh"))


class VisionTower(nn.Module):
    """SigLIP-So400m/14-like: conv patch embedding, learned positions, pre-norm layers."""

    def __init__(self, image: int, layers: int):
        super().__init__()
        w, g = VIT["width"], grid_of(image)
        self.patch = nn.Conv2d(3, w, VIT["patch"], stride=VIT["patch"])
        self.pos = nn.Parameter(torch.randn(g * g, w) * 0.02)
        self.layers = stack(lambda i: VitLayer(w, VIT["heads"], mlp_width(VIT["mlp"])), layers)
        self.norm = nn.LayerNorm(w, eps=1e-6)

    def forward(self, images: Tensor) -> Tensor:  # [B, 3, S, S] -> [B * g², width]
        x = self.patch(images.to(self.pos.dtype)).flatten(2).transpose(1, 2) + self.pos
        for layer in self.layers:
            x = layer(x)
        x = self.norm(x)
        return x.reshape(-1, x.shape[-1])


class GemmaLayer(nn.Module):
    """Pre-norm decoder layer: multi-query attention (RoPE) and a GeGLU MLP."""

    def __init__(self, width: int, heads: int, kv_heads: int, head_dim: int, mlp: int):
        super().__init__()
        self.heads, self.kv_heads, self.head_dim = heads, kv_heads, head_dim
        self.norm1 = RMSNorm(width)
        self.q = nn.Linear(width, heads * head_dim, bias=False)
        self.k = nn.Linear(width, kv_heads * head_dim, bias=False)
        self.v = nn.Linear(width, kv_heads * head_dim, bias=False)
        self.o = nn.Linear(heads * head_dim, width, bias=False)
        self.norm2 = RMSNorm(width)
        self.gate = nn.Linear(width, mlp, bias=False)
        self.up = nn.Linear(width, mlp, bias=False)
        self.down = nn.Linear(mlp, width, bias=False)

    def qkv(self, x: Tensor, pos: Tensor) -> Tuple[Tensor, Tensor, Tensor]:
        t = x.shape[0]
        h = self.norm1(x)
        q = self.q(h).view(t, self.heads, self.head_dim).transpose(0, 1)
        k = self.k(h).view(t, self.kv_heads, self.head_dim).transpose(0, 1)
        v = self.v(h).view(t, self.kv_heads, self.head_dim).transpose(0, 1)
        return rope(q, pos), rope(k, pos), v

    def finish(self, x: Tensor, a: Tensor) -> Tensor:
        x = x + self.o(a.transpose(0, 1).reshape(x.shape[0], -1))
        h = self.norm2(x)
        return x + self.down(F.gelu(self.gate(h), approximate="tanh") * self.up(h))


class TorchHeads(nn.Module):
    """The BFA++ heads as the runtime would run them itself (f32): S_intra, S_inter."""

    def __init__(self, views: int, width: int):
        super().__init__()
        self.views = views
        self.intra = nn.Sequential(nn.Linear(width, HEADS["intra_hidden"]), nn.GELU(),
                                   nn.Linear(HEADS["intra_hidden"], 1))
        self.inter = nn.Sequential(nn.Linear(views * width, HEADS["inter_hidden"]), nn.GELU(),
                                   nn.Linear(HEADS["inter_hidden"], views))

    def forward(self, tokens: Tensor) -> Tuple[Tensor, Tensor]:
        t = tokens.float()
        intra = torch.sigmoid(self.intra(t)).reshape(-1)
        summary = t.view(self.views, -1, t.shape[-1]).mean(1).reshape(1, -1)
        return intra, torch.sigmoid(self.inter(summary)).reshape(-1)


def time_embedding(t: float, width: int) -> Tensor:
    half = width // 2
    f = torch.exp(-math.log(10000.0) * torch.arange(half, dtype=torch.float32) / half)
    a = f * t * 1000.0
    return torch.cat([torch.sin(a), torch.cos(a)])


class Encoded(nn.Module):
    """What both policies share: the vision tower, the BFA++ heads, and the two methods
    the runtime calls before the backbone (`encode`, `score`)."""

    def __init__(self, image: int, enc_layers: int, views: int):
        super().__init__()
        self.vision = VisionTower(image, enc_layers)
        self.heads = TorchHeads(views, VIT["width"])

    @torch.jit.export
    def encode(self, images: Tensor, as_bf16: bool) -> Tensor:
        """Images [cams, 3, S, S] -> image tokens [cams · g², 1152] (bf16 or the module's
        dtype)."""
        x = self.vision(images)
        return x.to(torch.bfloat16) if as_bf16 else x

    @torch.jit.export
    def score(self, tokens: Tensor) -> Tuple[Tensor, Tensor]:
        return self.heads(tokens)


def mlp_gelu(widths: List[int]) -> nn.Sequential:
    """Linear layers through `widths` with tanh-GELU between them."""
    mods: List[nn.Module] = []
    for i in range(len(widths) - 1):
        if i > 0:
            mods.append(nn.GELU(approximate="tanh"))
        mods.append(nn.Linear(widths[i], widths[i + 1]))
    return nn.Sequential(*mods)


# ----------------------------------------------------------------------------- pi0
class Pi0(Encoded):
    def __init__(self, enc_layers: int, layers: int, expert_layers: int):
        c = PI0
        super().__init__(c["image"], enc_layers, c["views"])
        self.views, self.actions, self.steps = c["views"], c["actions"], c["flow_steps"]
        self.expert_width = c["expert_width"]
        self.depths: List[int] = [enc_layers, layers, expert_layers]  # encoder, prefix, expert
        self.projector = nn.Linear(VIT["width"], c["width"])
        self.embed = nn.Embedding(c["vocab"], c["width"])
        self.prefix_layers = stack(lambda i: GemmaLayer(
            c["width"], c["heads"], c["kv_heads"], c["head_dim"], mlp_width(c["mlp"])), layers)
        ew = c["expert_width"]
        self.state_in = nn.Linear(c["action_dim"], ew)
        self.action_in = nn.Linear(c["action_dim"], ew)
        self.time_in = nn.Linear(2 * ew, ew)
        self.time_out = nn.Linear(ew, ew)
        self.expert_layers = stack(lambda i: GemmaLayer(
            ew, c["heads"], c["kv_heads"], c["head_dim"], mlp_width(c["expert_mlp"])), expert_layers)
        self.expert_norm = RMSNorm(ew)
        self.action_out = nn.Linear(ew, c["action_dim"])

    @torch.jit.export
    def prefix(self, image_tokens: Tensor, lang_ids: Tensor, pos: Tensor) -> Tensor:
        """Image tokens [T, 1152] + language ids [L] at positions pos [T + L] -> the
        prefix's K/V cache [layers, 2, T + L, 256]."""
        w = self.projector.weight
        x = torch.cat([self.projector(image_tokens.to(w.dtype)), self.embed(lang_ids)], 0)
        x = x * math.sqrt(float(x.shape[-1]))
        caches: List[Tensor] = []
        for layer in self.prefix_layers:
            q, k, v = layer.qkv(x, pos)
            caches.append(torch.stack([k[0], v[0]]))
            x = layer.finish(x, attend(q, k, v))
        return torch.stack(caches)

    @torch.jit.export
    def act(self, cache: Tensor, suffix_pos: Tensor, state: Tensor, noise: Tensor) -> Tensor:
        """Flow matching: 10 Euler steps from noise [50, 32] to actions; every step the
        expert's 1 state + 50 action tokens attend to the cached prefix K/V and to
        themselves."""
        x = noise
        dt = -1.0 / self.steps
        w = self.state_in.weight
        s_tok = self.state_in(state.to(w.dtype)).view(1, -1)
        for i in range(self.steps):
            t = 1.0 + i * dt
            te = time_embedding(t, self.expert_width).to(w.dtype).expand(self.actions, -1)
            a = self.action_in(x.to(w.dtype))
            a = self.time_out(F.silu(self.time_in(torch.cat([a, te], 1))))
            h = torch.cat([s_tok, a], 0)
            for j, layer in enumerate(self.expert_layers):
                q, k, v = layer.qkv(h, suffix_pos)
                kk = torch.cat([cache[j, 0].unsqueeze(0), k], 1)
                vv = torch.cat([cache[j, 1].unsqueeze(0), v], 1)
                h = layer.finish(h, attend(q, kk, vv))
            vel = self.action_out(self.expert_norm(h[1:])).float()
            x = x + dt * vel
        return x


# ----------------------------------------------------------------------------- RDT
class DitBlock(nn.Module):
    """RDT's block: self-attention, cross-attention to a condition, MLP; pre-RMSNorm
    residuals; biases on every projection; RMSNorm on queries and keys per head."""

    def __init__(self, width: int, heads: int, mlp: int, image_cond: bool):
        super().__init__()
        self.heads, self.image_cond = heads, image_cond
        d = width // heads
        self.norm1 = RMSNorm(width)
        self.qkv = nn.Linear(width, 3 * width)
        self.q_norm, self.k_norm = RMSNorm(d), RMSNorm(d)
        self.proj = nn.Linear(width, width)
        self.norm2 = RMSNorm(width)
        self.cq = nn.Linear(width, width)
        self.ckv = nn.Linear(width, 2 * width)
        self.cq_norm, self.ck_norm = RMSNorm(d), RMSNorm(d)
        self.cproj = nn.Linear(width, width)
        self.norm3 = RMSNorm(width)
        self.fc1 = nn.Linear(width, mlp)
        self.fc2 = nn.Linear(mlp, width)

    def kv(self, cond: Tensor) -> Tensor:
        """The condition's K (normed) and V [2, heads, S, d], head-major and contiguous."""
        s = cond.shape[0]
        kv = self.ckv(cond).view(s, 2, self.heads, -1).permute(1, 2, 0, 3)
        return torch.stack([self.ck_norm(kv[0]), kv[1]]).contiguous()

    def forward(self, x: Tensor, kv: Tensor) -> Tensor:
        t, w = x.shape
        d = w // self.heads
        qkv = self.qkv(self.norm1(x)).view(t, 3, self.heads, d).permute(1, 2, 0, 3)
        a = attend(self.q_norm(qkv[0]), self.k_norm(qkv[1]), qkv[2])
        x = x + self.proj(a.transpose(0, 1).reshape(t, w))
        q = self.cq_norm(self.cq(self.norm2(x)).view(t, self.heads, d).transpose(0, 1))
        x = x + self.cproj(attend(q, kv[0], kv[1]).transpose(0, 1).reshape(t, w))
        return x + self.fc2(F.gelu(self.fc1(self.norm3(x)), approximate="tanh"))


def frequency_embedding(t: float, dim: int) -> Tensor:
    """Sinusoidal embedding [1, dim] of a scalar (cos half, then sin half)."""
    half = dim // 2
    f = torch.exp(-math.log(10000.0) * torch.arange(half, dtype=torch.float32) / half)
    a = f * t
    return torch.cat([torch.cos(a), torch.sin(a)]).view(1, -1)


class Rdt(Encoded):
    def __init__(self, enc_layers: int, layers: int):
        c = RDT
        super().__init__(c["image"], enc_layers, c["views"] * c["frames"])
        w = c["width"]
        self.width, self.actions, self.steps = w, c["actions"], c["steps"]
        self.freq_dim, self.control_hz = c["freq_dim"], c["control_hz"]
        self.views = c["views"] * c["frames"]
        self.depths: List[int] = [enc_layers, layers, layers]  # encoder, DiT (condition, act)
        n = self.views * grid_of(c["image"]) ** 2
        self.img_adaptor = mlp_gelu([VIT["width"], w, w])
        self.lang_adaptor = mlp_gelu([c["lang_dim"], w, w])
        self.state_adaptor = mlp_gelu([2 * c["action_dim"], w, w, w])  # values + mask
        self.t_embedder = nn.Sequential(nn.Linear(c["freq_dim"], w), nn.SiLU(), nn.Linear(w, w))
        self.f_embedder = nn.Sequential(nn.Linear(c["freq_dim"], w), nn.SiLU(), nn.Linear(w, w))
        self.x_pos = nn.Parameter(torch.randn(3 + c["actions"], w) * 0.02)
        self.lang_pos = nn.Parameter(torch.randn(c["lang"], w) * 0.02)
        # Position embeddings of the 6 x 729 image tokens (frame, camera, patch): a side
        # array of the pruner, gathered with the kept tokens.
        self.image_pos = nn.Parameter(torch.randn(n, w) * 0.02)
        # Even blocks take the language condition, odd blocks the image condition; tied
        # weights keep one block of each kind.
        self.blocks = nn.ModuleList()
        pair = [DitBlock(w, c["heads"], mlp_width(c["mlp"]), k == 1) for k in range(2)]
        for i in range(layers):
            self.blocks.append(pair[i % 2] if OPTS["tie"]
                               else DitBlock(w, c["heads"], mlp_width(c["mlp"]), i % 2 == 1))
        self.final_norm = RMSNorm(w)
        self.final = mlp_gelu([w, w, c["action_dim"]])

    @torch.jit.export
    def condition(self, image_tokens: Tensor, pos: Tensor, lang: Tensor) -> Tuple[Tensor, Tensor]:
        """Image tokens [T, 1152] with their position embeddings [T, 2048] and language
        embeddings [32, 4096] -> the adapted conditions [T, 2048] and [32, 2048]."""
        w = self.img_adaptor[0].weight
        img = self.img_adaptor(image_tokens.to(w.dtype)) + pos.to(w.dtype)
        return img, self.lang_adaptor(lang.to(w.dtype)) + self.lang_pos

    @torch.jit.export
    def kv(self, img: Tensor, lang: Tensor) -> Tuple[Tensor, Tensor]:
        """Every block's condition K/V, once per control step: image blocks
        [n_img, 2, heads, T, 64], language blocks [n_lang, 2, heads, 32, 64]."""
        ik: List[Tensor] = []
        lk: List[Tensor] = []
        for blk in self.blocks:
            if blk.image_cond:
                ik.append(blk.kv(img))
            else:
                lk.append(blk.kv(lang))
        if len(ik) == 0:
            ik.append(torch.zeros(2, self.blocks[0].heads, 1, self.width // self.blocks[0].heads,
                                  dtype=img.dtype))
        return torch.stack(ik), torch.stack(lk)

    def tokens(self, i: int, x: Tensor, s_tok: Tensor, mask: Tensor) -> Tensor:
        """Denoising step i's input: time, control frequency, state, 64 action tokens."""
        w = self.x_pos
        t = 1000.0 * (1.0 - i / self.steps)
        te = self.t_embedder(frequency_embedding(t, self.freq_dim).to(w.dtype))
        fe = self.f_embedder(frequency_embedding(self.control_hz, self.freq_dim).to(w.dtype))
        a = self.state_adaptor(torch.cat([x.to(w.dtype), mask.expand(x.shape[0], -1)], 1))
        return torch.cat([te, fe, s_tok, a], 0) + w

    def update(self, i: int, x: Tensor, h: Tensor) -> Tensor:
        """The network predicts the clean actions; step to the next noise level."""
        x0 = self.final(self.final_norm(h[3:])).float()
        keep = 1.0 - 1.0 / (self.steps - i)
        return x0 + keep * (x - x0)

    def start(self, state: Tensor) -> Tuple[Tensor, Tensor]:
        w = self.x_pos
        mask = torch.ones(1, state.shape[0], dtype=w.dtype)
        s_tok = self.state_adaptor(torch.cat([state.to(w.dtype).view(1, -1), mask], 1))
        return s_tok, mask

    @torch.jit.export
    def act(self, img_kv: Tensor, lang_kv: Tensor, state: Tensor, noise: Tensor) -> Tensor:
        """5 denoising steps over 64 actions [64, 128], every block reading the K/V that
        `kv` computed once for the control step."""
        s_tok, mask = self.start(state)
        x = noise
        for i in range(self.steps):
            h = self.tokens(i, x, s_tok, mask)
            ji = 0
            jl = 0
            for blk in self.blocks:
                if blk.image_cond:
                    h = blk(h, img_kv[ji])
                    ji += 1
                else:
                    h = blk(h, lang_kv[jl])
                    jl += 1
            x = self.update(i, x, h)
        return x

    @torch.jit.export
    def act_reference(self, img: Tensor, lang: Tensor, state: Tensor, noise: Tensor) -> Tensor:
        """The same 5 steps, each block projecting its condition's K/V again in every
        denoising step (what the published inference code does)."""
        s_tok, mask = self.start(state)
        x = noise
        for i in range(self.steps):
            h = self.tokens(i, x, s_tok, mask)
            for blk in self.blocks:
                h = blk(h, blk.kv(img) if blk.image_cond else blk.kv(lang))
            x = self.update(i, x, h)
        return x


# ----------------------------------------------------------------------------- files
def write_safetensors(path, tensors, metadata=None):
    """docs/file-formats.md: 8-byte little-endian header length, JSON header, raw little-endian data."""
    header, blobs, offset = {}, [], 0
    if metadata:
        header["__metadata__"] = metadata
    for name, arr in tensors.items():
        arr = np.ascontiguousarray(arr)
        dtype = {np.dtype(np.float32): "F32", np.dtype(np.float64): "F64"}[arr.dtype]
        raw = arr.astype(arr.dtype.newbyteorder("<")).tobytes()
        header[name] = {"dtype": dtype, "shape": list(arr.shape),
                        "data_offsets": [offset, offset + len(raw)]}
        blobs.append(raw)
        offset += len(raw)
    text = json.dumps(header).encode()
    text += b" " * ((8 - len(text) % 8) % 8)
    with open(path, "wb") as f:
        f.write(struct.pack("<Q", len(text)))
        f.write(text)
        for b in blobs:
            f.write(b)


def read_safetensors(path):
    with open(path, "rb") as f:
        data = f.read()
    (n,) = struct.unpack("<Q", data[:8])
    header = json.loads(data[8:8 + n])
    out = {}
    for name, info in header.items():
        if name == "__metadata__":
            continue
        b, e = info["data_offsets"]
        raw = data[8 + n + b:8 + n + e]
        if info["dtype"] == "BF16":
            u = np.frombuffer(raw, dtype="<u2").astype(np.uint32) << 16
            arr = u.view(np.float32)
        else:
            arr = np.frombuffer(raw, dtype={"F32": "<f4", "F64": "<f8"}[info["dtype"]])
        out[name] = arr.reshape(info["shape"]).copy()
    return out


def heads_state(heads: TorchHeads):
    """The heads under docs/file-formats.md names (intra.0/intra.2, inter.0/inter.2)."""
    return {k: v.detach().float().numpy() for k, v in heads.state_dict().items()}


# ----------------------------------------------------------------------------- write
def cmd_write(a):
    OPTS.update(tie=a.tie, mlp_scale=a.mlp_scale)
    if a.narrow > 1:  # backbone widths / n (the encoder's 1152 stays: it is what bfa reads)
        for key in ("width", "head_dim", "expert_width"):
            PI0[key] //= a.narrow
        RDT["width"] //= a.narrow
    torch.manual_seed(a.seed)
    dtype = {"f32": torch.float32, "bf16": torch.bfloat16}[a.dtype]
    if a.policy == "pi0":
        m = Pi0(a.enc_layers, a.backbone_layers, a.expert_layers)
    else:
        m = Rdt(a.enc_layers, a.backbone_layers)
    m.eval()
    heads = heads_state(m.heads)
    # Weights in `dtype`; the heads stay f32 (they run on f32 copies of the tokens).
    for name, mod in m.named_children():
        if name != "heads":
            mod.to(dtype)
    for name, p in m.named_parameters(recurse=False):
        p.data = p.data.to(dtype)
    os.makedirs(a.out, exist_ok=True)
    with torch.no_grad():
        torch.jit.save(torch.jit.script(m), os.path.join(a.out, a.policy + ".pt"))
    write_safetensors(os.path.join(a.out, a.policy + "_heads.safetensors"), heads,
                      {"activation": "gelu"})
    print(f"wrote {a.out}/{a.policy}.pt ({a.dtype}; encoder {a.enc_layers}, backbone "
          f"{a.backbone_layers}, expert {a.expert_layers} layers{', tied' if a.tie else ''}, "
          f"MLP widths / {a.mlp_scale}, backbone widths / {a.narrow}) and the heads")


# ----------------------------------------------------------------------------- check
def layout(policy):
    if policy == "pi0":
        g = grid_of(PI0["image"])
        return [(g, g)] * PI0["views"]
    g = grid_of(RDT["image"])
    return [(g, g)] * (RDT["views"] * RDT["frames"])


def default_alpha(v):
    return [0.3, 0.2, 0.2] if v == 3 else [0.2] * v


def reference_scores(heads, tokens, views):
    """The heads (docs/semantics.md) in float64 from the heads file: S_intra per row, S_inter per view."""
    t = torch.from_numpy(tokens.astype(np.float64))
    w = {k: torch.from_numpy(v.astype(np.float64)) for k, v in heads.items()}

    def mlp(x, p):
        h = F.gelu(x @ w[p + ".0.weight"].T + w[p + ".0.bias"])
        return torch.sigmoid(h @ w[p + ".2.weight"].T + w[p + ".2.bias"])

    intra = mlp(t, "intra").reshape(-1).numpy()
    inter = mlp(t.view(views, -1, t.shape[1]).mean(1).reshape(1, -1), "inter").reshape(-1).numpy()
    return intra, inter


def reference_select(intra, inter, grids, alpha, beta, eps=0.01):
    """SAW and the selection (docs/semantics.md), written out directly: SAW with minmax normalisation, local top keep_v by
    R, global top K by F = S_inter·Ŝ; ties to the smaller global index."""
    survivors, fvals, off = [], [], 0
    for v, (h, w) in enumerate(grids):
        n = h * w
        s = intra[off:off + n]
        r, c = np.divmod(np.arange(n), w)
        dist = np.sqrt((r[:, None] - r[None, :]) ** 2 + (c[:, None] - c[None, :]) ** 2)
        R = (s[None, :] / (dist + eps)).sum(1)
        span = R.max() - R.min()
        hat = (R - R.min()) / span if span > 0 else np.ones(n)
        keep = n - int(math.floor(alpha[v] * n + 1e-9))
        order = np.lexsort((np.arange(n), -R))[:keep]
        for i in order:
            survivors.append(off + i)
            fvals.append(inter[v] * hat[i])
        off += n
    survivors, fvals = np.array(survivors), np.array(fvals)
    m = len(survivors)
    k = m - int(math.floor(beta * m + 1e-9))
    order = np.lexsort((survivors, -fvals))[:k]
    return np.sort(survivors[order])


def pi0_positions(kept, n_img):
    lang = PI0["lang"]
    pos = np.concatenate([kept, n_img + np.arange(lang)])
    suffix = n_img + lang + np.arange(1 + PI0["actions"])
    return torch.from_numpy(pos.astype(np.int64)), torch.from_numpy(suffix.astype(np.int64))


def reference_actions(policy, m, d, tokens, kept, kv_per_step=False):
    """The same step in Python: the kept rows of the encoder output, position ids (pi0)
    or position embeddings (RDT) of the kept tokens, the backbone, the actions (RDT with
    `kv_per_step`: the condition's K/V projected in every denoising step)."""
    idx = torch.from_numpy(kept.astype(np.int64))
    with torch.no_grad():
        if policy == "pi0":
            pos, suffix = pi0_positions(kept, tokens.shape[0])
            cache = m.prefix(tokens[idx], torch.from_numpy(d["lang"].astype(np.int64)), pos)
            return m.act(cache, suffix, torch.from_numpy(d["state"]),
                         torch.from_numpy(d["noise"])).numpy()
        img, lang = m.condition(tokens[idx], m.image_pos[idx], torch.from_numpy(d["lang"]))
        state, noise = torch.from_numpy(d["state"]), torch.from_numpy(d["noise"])
        if kv_per_step:
            return m.act_reference(img, lang, state, noise).numpy()
        img_kv, lang_kv = m.kv(img, lang)
        return m.act(img_kv, lang_kv, state, noise).numpy()


def cmd_check(a):
    torch.set_num_threads(a.threads)
    torch._C._set_graph_executor_optimize(False)  # as the C++ step runs it
    m = torch.jit.load(os.path.join(a.dir, a.policy + ".pt"))
    heads = read_safetensors(os.path.join(a.dir, a.policy + "_heads.safetensors"))
    d = read_safetensors(a.dump)
    grids = layout(a.policy)
    alpha, beta = default_alpha(len(grids)), float(d["beta"][0])
    ok = True

    def report(what, good, detail):
        nonlocal ok
        ok &= good
        print(f"{'ok  ' if good else 'FAIL'} {what}: {detail}")

    bf16 = d["tokens"].dtype == np.float32 and bool(d["tokens_bf16"][0])
    tokens_np = d["tokens"]
    # (1) The C++ encoder output is this module's encoder output on the same images.
    with torch.no_grad():
        enc = m.encode(torch.from_numpy(d["images"]), bf16).float().numpy()
    if a.policy == "rdt":  # the previous frame's tokens come from the runtime's cache
        enc = np.concatenate([d["previous"], enc], 0)
    # Not bit for bit: torch's GEMM blocking follows its thread count, which differs between
    # the C++ program and this interpreter (1e-6 seen in f32, so one bf16 rounding may flip).
    rtol = 2.0 ** -7 if bf16 else 1e-5
    report("encoder output", np.allclose(enc, tokens_np, rtol=rtol, atol=1e-5),
           f"max |diff| {np.abs(enc - tokens_np).max():.3g} ({'bf16' if bf16 else 'f32'})")
    # (2) kept = the method (docs/semantics.md) on the encoder output, independently.
    intra, inter = reference_scores(heads, tokens_np, len(grids))
    ref = reference_select(intra, inter, grids, alpha, beta)
    kept = d["kept"].astype(np.int64)
    report("kept = the method (docs/semantics.md) on the encoder output", np.array_equal(ref, kept),
           f"K={len(kept)}, {len(np.setxor1d(ref, kept))} indices differ")
    # (3) the pruned step's actions = the Python reference given the same kept.
    tokens = torch.from_numpy(tokens_np).to(torch.bfloat16 if bf16 else m.x_pos.dtype
                                             if a.policy == "rdt" else m.projector.weight.dtype)
    act = reference_actions(a.policy, m, d, tokens, kept)
    diff = np.abs(act - d["actions"]).max()
    report("pruned-step actions = Python reference", diff <= 1e-5, f"max |diff| {diff:.3g}")
    # (4) runtime-scores mode: the module's own heads, bfa::Selector on the scores.
    with torch.no_grad():
        s_intra, s_inter = m.score(tokens)
    ref_s = reference_select(s_intra.double().numpy(), s_inter.double().numpy(), grids, alpha, beta)
    kept_s = d["kept_scores"].astype(np.int64)
    report("scores-mode kept = SAW and selection (docs/semantics.md) on the module's scores", np.array_equal(ref_s, kept_s),
           f"{len(np.setxor1d(ref_s, kept_s))} indices differ")
    act_s = reference_actions(a.policy, m, d, tokens, kept_s)
    diff = np.abs(act_s - d["actions_scores"]).max()
    report("scores-mode actions = Python reference", diff <= 1e-5, f"max |diff| {diff:.3g}")
    # (5) the full step = the reference with every token kept.
    act_f = reference_actions(a.policy, m, d, tokens, np.arange(tokens_np.shape[0]))
    diff = np.abs(act_f - d["actions_full"]).max()
    report("full-step actions = Python reference", diff <= 1e-5, f"max |diff| {diff:.3g}")
    if a.policy == "rdt":
        # (6) the reference implementation's schedule (K/V projected in every denoising
        # step) in C++ = the same in Python, and = the K/V-caching step.
        act_r = reference_actions(a.policy, m, d, tokens, kept, kv_per_step=True)
        diff = np.abs(act_r - d["actions_reference"]).max()
        report("pruned step, K/V per denoising step = Python reference", diff <= 1e-5,
               f"max |diff| {diff:.3g}")
        diff = np.abs(d["actions_reference"] - d["actions"]).max()
        report("K/V per denoising step = K/V cached", diff <= 1e-5, f"max |diff| {diff:.3g}")
    return 0 if ok else 1


def main():
    p = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    sub = p.add_subparsers(dest="cmd", required=True)
    w = sub.add_parser("write")
    w.add_argument("--policy", choices=["pi0", "rdt"], required=True)
    w.add_argument("--out", required=True)
    w.add_argument("--enc-layers", type=int, default=1)
    w.add_argument("--backbone-layers", type=int, default=1)
    w.add_argument("--expert-layers", type=int, default=1)
    w.add_argument("--dtype", choices=["f32", "bf16"], default="f32")
    w.add_argument("--seed", type=int, default=13)
    w.add_argument("--tie", action="store_true",
                   help="one weight set per layer stack (full-depth compute, one layer's memory)")
    w.add_argument("--mlp-scale", type=int, default=1,
                   help="divide every MLP hidden width by this (the CI test: token shapes "
                        "and attention widths stay real, the step runs in seconds)")
    w.add_argument("--narrow", type=int, default=1,
                   help="divide the backbones' widths by this (the CI test; the encoder's "
                        "token width 1152 stays)")
    c = sub.add_parser("check")
    c.add_argument("--policy", choices=["pi0", "rdt"], required=True)
    c.add_argument("--dir", required=True)
    c.add_argument("--dump", required=True)
    c.add_argument("--threads", type=int, default=1)
    a = p.parse_args()
    if a.cmd == "write":
        return cmd_write(a)
    return cmd_check(a)


if __name__ == "__main__":
    sys.exit(main())
