"""The heads file (docs/file-formats.md) in plain Python: :func:`save_heads`,
:func:`load_heads`, :func:`from_bfa_heads`, and the safetensors reader and writer under
them (docs/python-torch.md, "Files")."""

from __future__ import annotations

import json
import math
import os
import struct
import tempfile
from typing import Any, Optional, Sequence, Tuple

import torch
from torch import nn

from ._common import _core
from .heads import Heads, _describe, _HeadsInfo, _parse_activation, _sequential

_DTYPE_CODES = {
    torch.float32: "F32",
    torch.float64: "F64",
    torch.float16: "F16",
    torch.bfloat16: "BF16",
}
_CODE_DTYPES = {code: dtype for dtype, code in _DTYPE_CODES.items()}
# A stored dtype by its code or its torch name: "F32" or "float32", ...
_NAMED_DTYPES = {**_CODE_DTYPES, **{str(dtype).split(".")[-1]: dtype for dtype in _DTYPE_CODES}}
_ELEMENT_SIZE = {"F32": 4, "F64": 8, "F16": 2, "BF16": 2}


def _tensor_bytes(t: torch.Tensor) -> bytes:
    """Row-major little-endian bytes of a CPU tensor."""
    t = t.detach().to("cpu").contiguous()
    if t.dtype == torch.bfloat16:
        return t.view(torch.int16).numpy().astype("<i2", copy=False).tobytes()
    code = {torch.float32: "<f4", torch.float64: "<f8", torch.float16: "<f2"}[t.dtype]
    return t.numpy().astype(code, copy=False).tobytes()


def _write_safetensors(path: Any, tensors: Sequence[Tuple[str, torch.Tensor]], metadata: dict) -> None:
    """Writes a safetensors file: u64 header length, JSON header (padded with spaces to a
    multiple of 8), then the tensors' bytes in the given order, tiling the data."""
    header: dict = {}
    if metadata:
        header["__metadata__"] = {str(k): str(v) for k, v in metadata.items()}
    blobs = []
    offset = 0
    for name, t in tensors:
        if name in header:
            raise ValueError(f"tensor name '{name}' appears twice")
        data = _tensor_bytes(t)
        header[name] = {
            "dtype": _DTYPE_CODES[t.dtype],
            "shape": list(t.shape),
            "data_offsets": [offset, offset + len(data)],
        }
        blobs.append(data)
        offset += len(data)
    text = json.dumps(header, separators=(",", ":")).encode("utf-8")
    text += b" " * (-len(text) % 8)
    tmp = None
    path = os.fsdecode(path)
    directory = os.path.dirname(os.path.abspath(path))
    try:
        fd, tmp = tempfile.mkstemp(prefix=".bfa-", suffix=".tmp", dir=directory)
        with os.fdopen(fd, "wb") as f:
            f.write(struct.pack("<Q", len(text)))
            f.write(text)
            for data in blobs:
                f.write(data)
        os.replace(tmp, path)
        tmp = None
    finally:
        if tmp is not None:
            os.unlink(tmp)


def _stored_dtype(dtype: Any) -> Optional[torch.dtype]:
    if dtype is None:
        return None
    if isinstance(dtype, str):
        if dtype not in _NAMED_DTYPES:
            raise ValueError(f"dtype '{dtype}' is not one bfa stores (float32, float64, float16, bfloat16)")
        return _NAMED_DTYPES[dtype]
    if not isinstance(dtype, torch.dtype):
        raise TypeError(f"dtype must be a torch.dtype or None, got {type(dtype).__name__}")
    if dtype not in _DTYPE_CODES:
        raise ValueError(f"dtype {dtype} is not one bfa stores (float32, float64, float16, bfloat16)")
    return dtype


def _head_tensors(info: _HeadsInfo, dtype: Optional[torch.dtype]) -> list:
    out = []
    for prefix, mlp in (("intra", info.intra), ("inter", info.inter)):
        for index, layer in mlp.linears:
            for field in ("weight", "bias"):
                t = getattr(layer, field)
                if t is None:
                    continue  # Linear(bias=False): the loader reads zeros
                if t.dtype not in _DTYPE_CODES:
                    raise TypeError(f"{prefix}.{index}.{field} is {t.dtype}, which bfa does not store")
                t = t.detach()
                if dtype is not None:
                    t = t.to(dtype)
                if not bool(torch.isfinite(t).all()):
                    raise ValueError(f"{prefix}.{index}.{field} holds a NaN or Inf")
                out.append((f"{prefix}.{index}.{field}", t))
    return out


def save_heads(heads: nn.Module, path: Any, *, dtype: Any = None) -> None:
    """Writes the heads to a safetensors file that the C++ loader, ``bfa.Heads.load`` and
    ``bfa prune --weights`` read (docs/file-formats.md).

    Tensors ``intra.{k}.weight``/``bias`` and ``inter.{k}.weight``/``bias`` under their
    ``state_dict()`` names, ``__metadata__`` {"activation": ...}. ``torch.load_state_dict``
    of the same module reads the tensors back too (``load_heads``).

    Args:
        heads: a :class:`Heads`, or any module with ``nn.Sequential`` members ``intra``
            and ``inter`` of Linear layers and one bfa activation between them (Dropout and
            Identity modules are allowed).
        path: the file to write (replaced atomically).
        dtype: stored dtype (torch.float32, float64, float16, bfloat16, or 'F32'...);
            None keeps each parameter's dtype.
    Raises:
        TypeError/ValueError when the module is not of that form or holds NaN/Inf.
    """
    info = _describe(heads)
    stored = _stored_dtype(dtype)
    if not isinstance(path, (str, bytes, os.PathLike)):
        raise TypeError(f"path must be a str or os.PathLike, got {type(path).__name__}")
    _write_heads(path, info, stored)


def _write_heads(path: Any, info: _HeadsInfo, dtype: Optional[torch.dtype]) -> None:
    """The heads file of described heads: their Linear layers' tensors (in `dtype`, or each
    in its own when None) and the activation in __metadata__."""
    _write_safetensors(path, _head_tensors(info, dtype), {"activation": info.activation})


def _read_safetensors(path: Any) -> Tuple[dict, dict]:
    """Reads a safetensors file into {name: CPU tensor} and its metadata, checking the
    format rules of docs/file-formats.md that a reader needs (bounds, dtypes, shapes, tiling)."""
    name = os.fsdecode(path)
    with open(name, "rb") as f:
        raw = f.read()

    def bad(rule: str) -> ValueError:
        return ValueError(f"{name}: {rule}")

    if len(raw) < 8:
        raise bad(f"file has {len(raw)} bytes but a safetensors file has at least 8")
    (length,) = struct.unpack("<Q", raw[:8])
    if length > 100_000_000 or 8 + length > len(raw):
        # No JSON object after the length: text, an image or random bytes, not a truncated
        # or oversized safetensors header (the C++ reader's rule).
        if raw[8:9] != b"{":
            beyond = (f"more than the file's {len(raw)} bytes" if 8 + length > len(raw)
                      else "above the cap of 100000000")
            raise bad(f"not a safetensors file: its first 8 bytes, read as the header length, give "
                      f"{length}, {beyond}, and no JSON header ('{{') follows them")
        raise bad(f"header length {length} exceeds the file's {len(raw) - 8} bytes after the length")
    try:
        header = json.loads(raw[8 : 8 + length].decode("utf-8"))
    except (UnicodeDecodeError, ValueError) as e:
        raise bad(f"header is not UTF-8 JSON ({e})") from None
    if not isinstance(header, dict):
        raise bad("header is not a JSON object")
    metadata = header.pop("__metadata__", {}) or {}
    if not isinstance(metadata, dict) or not all(isinstance(v, str) for v in metadata.values()):
        raise bad("__metadata__ is not an object of strings")
    data = memoryview(raw)[8 + length :]
    entries = []
    for tname, e in header.items():
        if not isinstance(e, dict) or set(e) != {"dtype", "shape", "data_offsets"}:
            raise bad(f"tensor '{tname}' needs exactly dtype, shape and data_offsets")
        code, shape, offsets = e["dtype"], e["shape"], e["data_offsets"]
        if code not in _CODE_DTYPES:
            raise bad(f"tensor '{tname}' has dtype {code!r}, not one bfa reads (F32, F64, F16, BF16)")
        ints = lambda xs: isinstance(xs, list) and all(type(x) is int and x >= 0 for x in xs)  # noqa: E731
        if not ints(shape) or not ints(offsets) or len(offsets) != 2 or offsets[0] > offsets[1]:
            raise bad(f"tensor '{tname}' has a malformed shape or data_offsets")
        if math.prod(shape) * _ELEMENT_SIZE[code] != offsets[1] - offsets[0]:
            raise bad(f"tensor '{tname}' of shape {shape} and dtype {code} does not fill data_offsets {offsets}")
        entries.append((offsets[0], offsets[1], tname, code, shape))
    entries.sort()
    end = 0
    tensors = {}
    for begin, stop, tname, code, shape in entries:
        if begin != end:
            raise bad(f"tensor '{tname}' starts at byte {begin} but the previous one ends at {end}")
        if stop > len(data):
            raise bad(f"tensor '{tname}' ends at byte {stop} beyond the data section of {len(data)} bytes")
        end = stop
        buf = bytearray(data[begin:stop])
        t = torch.frombuffer(buf, dtype=_CODE_DTYPES[code]) if buf else torch.empty(0, dtype=_CODE_DTYPES[code])
        tensors[tname] = t.reshape(shape)
    if end != len(data):
        raise bad(f"the tensors end at byte {end} of a data section of {len(data)} bytes")
    return tensors, metadata


def _read_mlp(tensors: dict, prefix: str, activation: str, name: str, dtype: Any) -> nn.Sequential:
    layers = {}
    for tname, t in tensors.items():
        if not tname.startswith(prefix + "."):
            continue
        index, _, field = tname[len(prefix) + 1 :].partition(".")
        if not index.isdigit() or field not in ("weight", "bias"):
            raise ValueError(f"{name}: tensor '{tname}' is not of the form {prefix}.{{k}}.weight or .bias")
        layers.setdefault(int(index), {})[field] = t
    if not layers:
        raise ValueError(f"{name}: has no {prefix}.{{k}}.weight tensor (the {prefix} head is missing)")
    linears = []
    previous = None
    for k in sorted(layers):
        fields = layers[k]
        if "weight" not in fields:
            raise ValueError(f"{name}: has {prefix}.{k}.bias but no {prefix}.{k}.weight")
        w = fields["weight"]
        if w.dim() != 2 or min(w.shape) < 1:
            raise ValueError(f"{name}: tensor '{prefix}.{k}.weight' has shape {list(w.shape)} but must be [out, in]")
        if previous is not None and w.shape[1] != previous:
            raise ValueError(
                f"{name}: tensor '{prefix}.{k}.weight' has shape {list(w.shape)} but the layer "
                f"before has {previous} outputs"
            )
        b = fields.get("bias")
        if b is not None and list(b.shape) != [w.shape[0]]:
            raise ValueError(f"{name}: tensor '{prefix}.{k}.bias' has shape {list(b.shape)} but must be [{w.shape[0]}]")
        layer = nn.Linear(w.shape[1], w.shape[0], bias=b is not None, dtype=dtype or w.dtype)
        with torch.no_grad():
            layer.weight.copy_(w)
            if b is not None:
                layer.bias.copy_(b)
        linears.append((k, layer))
        previous = w.shape[0]
    return _sequential(linears, activation)


def load_heads(path: Any, *, dtype: Optional[torch.dtype] = None) -> Heads:
    """Reads a heads file (docs/file-formats.md; from :func:`save_heads`, ``bfa train`` or the C++
    ``save_heads``) into a :class:`Heads` with the file's layer indices, so that
    ``state_dict()`` names are the file's. dtype: the parameters' dtype (default: the
    file's). Raises OSError when the file cannot be read, ValueError naming the path when
    it breaks the format or is not a heads file."""
    dtype = _stored_dtype(dtype)
    tensors, metadata = _read_safetensors(path)
    name = os.fsdecode(path)
    try:
        activation = _parse_activation(metadata.get("activation", "gelu"))
    except ValueError as e:
        raise ValueError(f"{name}: metadata activation: {e}") from None
    return _heads_from_tensors(tensors, activation, name, dtype)


def _heads_from_tensors(tensors: dict, activation: str, name: str, dtype: Optional[torch.dtype]) -> Heads:
    heads = Heads.__new__(Heads)
    nn.Module.__init__(heads)
    heads.activation = activation
    heads.intra = _read_mlp(tensors, "intra", activation, name, dtype)
    heads.inter = _read_mlp(tensors, "inter", activation, name, dtype)
    try:
        _describe(heads)
    except ValueError as e:
        raise ValueError(f"{name}: {e}") from None
    for p in heads.parameters():
        if not bool(torch.isfinite(p).all()):
            raise ValueError(f"{name}: a weight or bias holds a NaN or Inf")
    return heads


def from_bfa_heads(heads: Any, *, dtype: Optional[torch.dtype] = torch.float64) -> Heads:
    """A :class:`Heads` module with the weights of a compiled ``bfa.Heads`` (from
    ``bfa.Heads.random``, ``load`` or ``bfa.fit`` on frozen features), to fine-tune in
    PyTorch. dtype: the parameters' dtype (float64, the compiled heads', by default)."""
    core = _core()
    if not isinstance(heads, core.Heads):
        raise TypeError(f"heads must be a bfa.Heads, got {type(heads).__name__}")
    dtype = _stored_dtype(dtype)
    tensors = {k: torch.from_numpy(v) for k, v in heads.to_tensors().items()}
    return _heads_from_tensors(tensors, heads.activation, "bfa.Heads", dtype)
