#!/usr/bin/env python3
"""Regenerates the PyTorch interop fixtures of tests/io_torch_test.cpp.

    /usr/bin/python3 tests/data/torch/make_fixtures.py tests/data/torch

Needs only Debian's python3-torch and python3-numpy. Builds Intra-IP / Inter-IP heads as
torch.nn.Sequential, saves their state_dict and a few observations as safetensors with the
small writer below (not the library's), and records what torch computes: the sigmoid
scores of both heads and, from an independent float64 implementation of docs/semantics.md
(SAW, selection), the kept indices. The C++ test loads the same files with bfa and must agree.
"""
import json
import struct
import sys
from pathlib import Path

import numpy as np
import torch

DTYPES = {torch.float32: ("F32", np.float32), torch.float64: ("F64", np.float64),
          torch.float16: ("F16", np.float16), torch.bfloat16: ("BF16", None)}


def save_safetensors(path, tensors, metadata=None):
    """Writes {name: torch.Tensor} as a safetensors file (header padded to 8 bytes)."""
    header, chunks, offset = {}, [], 0
    if metadata:
        header["__metadata__"] = metadata
    for name, t in tensors.items():
        t = t.detach().contiguous().cpu()
        code, np_type = DTYPES[t.dtype]
        if t.dtype == torch.bfloat16:  # numpy has no bfloat16: take the raw 16 bits
            raw = t.view(torch.int16).numpy().astype("<i2").tobytes()
        else:
            raw = t.numpy().astype(np.dtype(np_type).newbyteorder("<")).tobytes()
        header[name] = {"dtype": code, "shape": list(t.shape),
                        "data_offsets": [offset, offset + len(raw)]}
        chunks.append(raw)
        offset += len(raw)
    text = json.dumps(header, separators=(",", ":")).encode()
    text += b" " * (-len(text) % 8)
    with open(path, "wb") as f:
        f.write(struct.pack("<Q", len(text)))
        f.write(text)
        for c in chunks:
            f.write(c)


def activation(name):
    return {"gelu": torch.nn.GELU(), "gelu_tanh": torch.nn.GELU(approximate="tanh"),
            "relu": torch.nn.ReLU(), "silu": torch.nn.SiLU()}[name]


def make_mlp(widths, act):
    layers = []
    for i in range(len(widths) - 1):
        layers.append(torch.nn.Linear(widths[i], widths[i + 1]))
        if i + 2 < len(widths):
            layers.append(activation(act))
    return torch.nn.Sequential(*layers)


def saw(scores, h, w, eps):
    """Eq. 3 as a double sum, float64."""
    r = np.zeros(h * w)
    for n in range(h * w):
        for i in range(h * w):
            d = np.hypot(n // w - i // w, n % w - i % w)
            r[n] += scores[i] / (d + eps)
    return r


def select(grids, intra, inter, alpha, beta, eps=0.01):
    """minmax SAW, local then global top-k, ties to the smaller index (docs/semantics.md)."""
    refined, survivors, off = np.zeros(len(intra)), [], 0
    for v, (h, w) in enumerate(grids):
        n = h * w
        r = saw(intra[off:off + n], h, w, eps)
        lo, hi = r.min(), r.max()
        r = (r - lo) / (hi - lo) if hi > lo else np.ones(n)
        refined[off:off + n] = r
        keep = n - int(np.floor(alpha[v] * n + 1e-9))
        order = sorted(range(n), key=lambda i: (-r[i], i))[:keep]
        survivors += [off + i for i in order]
        off += n
    views = np.concatenate([[v] * (h * w) for v, (h, w) in enumerate(grids)])
    m = len(survivors)
    k = m - int(np.floor(beta * m + 1e-9))
    f = {g: inter[views[g]] * refined[g] for g in survivors}
    kept = sorted(sorted(survivors, key=lambda g: (-f[g], g))[:k])
    return np.array(kept, dtype=np.float64)


def main(out_dir):
    out = Path(out_dir)
    out.mkdir(parents=True, exist_ok=True)
    torch.manual_seed(20260214)
    grids = [(4, 4), (3, 5), (2, 6)]
    V, D, alpha, beta = 3, 32, (0.3, 0.2, 0.2), 0.5
    cases = [("gelu", None, torch.float32, torch.float32, [16]),
             ("gelu_tanh", None, torch.float16, torch.float32, [16, 8]),
             ("relu", 8, torch.float32, torch.bfloat16, [24]),
             ("silu", None, torch.float64, torch.float32, [])]
    manifest = []
    for act, dc, weight_dtype, token_dtype, hidden in cases:
        intra = make_mlp([D] + hidden + [1], act)
        inter = make_mlp([V * (dc or D)] + [12] + [V], act)
        state = {f"intra.{k}": t for k, t in intra.state_dict().items()}
        state.update({f"inter.{k}": t for k, t in inter.state_dict().items()})
        state = {k: t.to(weight_dtype) for k, t in state.items()}
        save_safetensors(out / f"heads_{act}.safetensors", state, {"activation": act})
        # torch computes with the weights as stored (rounded to their file dtype).
        intra.load_state_dict({k[6:]: t.double() for k, t in state.items() if k.startswith("intra.")})
        inter.load_state_dict({k[6:]: t.double() for k, t in state.items() if k.startswith("inter.")})
        intra, inter = intra.double(), inter.double()
        views = [torch.randn(h, w, D) * 1.5 for h, w in grids]
        obs = {f"tokens.{v}": t.to(token_dtype) for v, t in enumerate(views)}
        if dc:
            obs["cls"] = torch.randn(V, dc).to(token_dtype)
        save_safetensors(out / f"tokens_{act}.safetensors", obs)
        toks = torch.cat([obs[f"tokens.{v}"].double().reshape(-1, D) for v in range(V)])
        with torch.no_grad():
            s_intra = torch.sigmoid(intra(toks)).reshape(-1)
            if dc:
                summary = obs["cls"].double().reshape(1, -1)
            else:
                offs = np.cumsum([0] + [h * w for h, w in grids])
                summary = torch.cat([toks[offs[v]:offs[v + 1]].mean(0) for v in range(V)])[None]
            s_inter = torch.sigmoid(inter(summary)).reshape(-1)
        kept = select(grids, s_intra.numpy(), s_inter.numpy(), alpha, beta)
        save_safetensors(out / f"expected_{act}.safetensors",
                         {"intra": s_intra, "inter": s_inter, "kept": torch.from_numpy(kept)})
        manifest.append(act)
    print("wrote fixtures for", ", ".join(manifest), "to", out)


if __name__ == "__main__":
    main(sys.argv[1] if len(sys.argv) > 1 else Path(__file__).parent)
