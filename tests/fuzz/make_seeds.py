#!/usr/bin/env python3
"""Writes the seed inputs of the loader and text fuzz harnesses (standard library only):

    /usr/bin/python3 tests/fuzz/make_seeds.py

into tests/fuzz/corpus/loaders/seed-* (tiny token, score and heads files in every
readable dtype) and tests/fuzz/corpus/text/seed-* (box and phase files). The rest of each
corpus directory is what libFuzzer kept (scripts/fuzz.sh merges its working corpus back).
"""
import json
import os
import struct

HERE = os.path.dirname(os.path.abspath(__file__))

FMT = {"F32": ("<f", 4), "F64": ("<d", 8)}


def pack(dtype, values):
    if dtype in FMT:
        return b"".join(struct.pack(FMT[dtype][0], v) for v in values)
    if dtype == "F16":
        return b"".join(struct.pack("<e", v) for v in values)
    if dtype == "BF16":  # the top half of the F32 bits (truncation is fine for seeds)
        return b"".join(struct.pack("<f", v)[2:] for v in values)
    raise ValueError(dtype)


def safetensors(tensors, metadata=None):
    header, data = {}, b""
    if metadata:
        header["__metadata__"] = metadata
    for name, dtype, shape, values in tensors:
        raw = pack(dtype, values)
        header[name] = {"dtype": dtype, "shape": shape,
                        "data_offsets": [len(data), len(data) + len(raw)]}
        data += raw
    h = json.dumps(header, separators=(",", ":")).encode()
    h += b" " * (-len(h) % 8)
    return struct.pack("<Q", len(h)) + h + data


def vals(n, scale=0.25):
    return [((i * 7) % 11 - 5) * scale for i in range(n)]


def write(sub, name, data):
    path = os.path.join(HERE, "corpus", sub, "seed-" + name)
    with open(path, "wb") as f:
        f.write(data)


def main():
    for dt in ("F32", "F16", "BF16", "F64"):
        write("loaders", "tokens-%s.safetensors" % dt.lower(), safetensors([
            ("tokens.0", dt, [2, 2, 3], vals(12)),
            ("tokens.1", dt, [1, 3, 3], vals(9)),
            ("cls", dt, [2, 2], vals(4)),
        ]))
        write("loaders", "scores-%s.safetensors" % dt.lower(), safetensors([
            ("intra.0", dt, [2, 2], [0.1, 0.9, 0.5, 0.5]),
            ("intra.1", dt, [1, 3], [0.2, 0.3, 0.7]),
            ("inter", dt, [2], [0.4, 0.6]),
        ]))
    # Heads: intra D=3 -> 4 -> 1, inter V*D_c = 2*3 -> 4 -> V=2 (Sequential indices 0, 2).
    for dt, act in (("F32", "gelu"), ("F16", "relu"), ("F64", "silu"), ("BF16", "gelu_tanh")):
        write("loaders", "heads-%s.safetensors" % act, safetensors([
            ("intra.0.weight", dt, [4, 3], vals(12, 0.1)),
            ("intra.0.bias", dt, [4], vals(4, 0.1)),
            ("intra.2.weight", dt, [1, 4], vals(4, 0.1)),
            ("intra.2.bias", dt, [1], [0.0]),
            ("inter.0.weight", dt, [4, 6], vals(24, 0.1)),
            ("inter.0.bias", dt, [4], vals(4, 0.1)),
            ("inter.2.weight", dt, [2, 4], vals(8, 0.1)),
        ], {"activation": act}))
    write("text", "boxes.txt", b"# episode frame view kind x0 y0 x1 y1\n"
          b"0 12 0 object     310.5 220 402 301\n"
          b"0 12 0 gripper:1  380   250 460 330\n"
          b"0 12 2 target     0     0   160 120\n"
          b"1 99 0 target     -3.5  1e2 0   120   # comment\n"
          b"\t3\t0\t1\tgripper:0\t0\t0\t1e-3\t2.5E1\r\n")
    write("text", "phases.txt", b"# episode arm phase first_frame last_frame\n"
          b"0 0 approaching          0  41\n"
          b"0 0 starting-operation  42  60\n"
          b"0 0 moving_with_object  61  90\n"
          b"0 1 idle                 0 130\n"
          b"2 0 retracting         100 100  # one frame\n\n")


if __name__ == "__main__":
    main()
