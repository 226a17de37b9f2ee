#!/usr/bin/python3
"""Writes the malformed safetensors corpus (one file per rule of docs/file-formats.md) and its
README.md next to this script; with --seeds DIR, writes valid files into DIR instead (the
fuzzer's seed corpus, see scripts/fuzz.sh).

The generated files are committed, so the tests never need Python. Standard library only.
Run: /usr/bin/python3 tests/data/malformed/make_corpus.py [--seeds DIR]
Files named fuzz-* are fuzzer findings kept as regression inputs; this script leaves them
alone.
"""

import argparse
import os
import struct
import sys

HERE = os.path.dirname(os.path.abspath(__file__))


def pad(header: bytes) -> bytes:
    """Pads a header with spaces to a multiple of 8, as the reference writer does."""
    return header + b" " * (-len(header) % 8)


def st(header, data=b"", length=None, padded=True) -> bytes:
    """A file image: 8-byte little-endian header length, header, data."""
    if isinstance(header, str):
        header = header.encode("utf-8")
    if padded:
        header = pad(header)
    n = len(header) if length is None else length
    return struct.pack("<Q", n) + header + data


def t(name, dtype, shape, begin, end) -> str:
    """One well-formed tensor entry (as JSON text), values inserted verbatim."""
    return '"%s":{"dtype":"%s","shape":[%s],"data_offsets":[%s,%s]}' % (
        name, dtype, ",".join(str(d) for d in shape), begin, end)


def f32(*values) -> bytes:
    return struct.pack("<%df" % len(values), *values)


ONE = "{" + t("a", "F32", [1], 0, 4) + "}"

# (file name, rule it breaks, bytes)
CORPUS = [
    ("too-short.safetensors", "fewer than 8 bytes", b"\x05\x00\x00"),
    ("empty-file.safetensors", "fewer than 8 bytes (empty)", b""),
    ("header-over-cap.safetensors",
     "declared header length 200000000 exceeds the 100 MB cap", st("{}", length=200_000_000)),
    ("header-beyond-file.safetensors",
     "declared header length 1000 exceeds the file", st(ONE, f32(1.0), length=1000)),
    ("header-length-max.safetensors",
     "header length 2^64-1, refused by the cap (the test also reads it with no cap, where "
     "8 + length must not wrap)",
     st("{}", length=2**64 - 1)),
    ("empty-header.safetensors", "header length 0: no JSON object", st(b"", padded=False)),
    ("bad-utf8.safetensors", "header is not UTF-8 (0xff in a tensor name)",
     st(b'{"a\xff":{"dtype":"F32","shape":[1],"data_offsets":[0,4]}}', f32(1.0))),
    ("bad-utf8-overlong.safetensors", "header is not UTF-8 (overlong encoding of '/')",
     st(b'{"__metadata__":{"k":"\xc0\xaf"}}')),
    ("bad-utf8-surrogate.safetensors", "header is not UTF-8 (encoded surrogate U+D800)",
     st(b'{"__metadata__":{"k":"\xed\xa0\x80"}}')),
    ("bad-utf8-truncated.safetensors", "header is not UTF-8 (sequence cut by the header end)",
     st(b'{}\xe2\x82', padded=False)),
    ("unpaired-surrogate-escape.safetensors", "JSON escape \\ud800 without its pair",
     st('{"__metadata__":{"k":"\\ud800"}}')),
    ("control-char.safetensors", "raw control character inside a JSON string",
     st(b'{"__metadata__":{"k\x01":"v"}}')),
    ("invalid-json.safetensors", "JSON syntax error (object cut short)",
     st('{"a":{"dtype":"F32",')),
    ("not-object.safetensors", "root is an array, not an object", st("[1, 2]")),
    ("not-object-string.safetensors", "root is a string, not an object", st('"tensors"')),
    ("leading-whitespace.safetensors", "header starts with a space, not '{'", st(" {}")),
    ("trailing-garbage.safetensors", "bytes other than spaces after the JSON object",
     st(ONE + " xyz", f32(1.0))),
    ("trailing-second-object.safetensors", "a second JSON value after the object",
     st("{}{}")),
    ("trailing-newline.safetensors", "a newline (not a space) after the JSON object",
     st("{}\n")),
    ("trailing-nul.safetensors", "NUL padding instead of spaces after the JSON object",
     st(b"{}\x00\x00\x00\x00\x00\x00", padded=False)),
    ("nul-hides-garbage.safetensors",
     "a NUL byte after the object, then more bytes ending in '}' (a NUL-terminated parser "
     "would stop at the NUL)",
     st(b'{"__metadata__":{"k":"v"}}\x00 "hidden": }')),
    ("utf8-bom.safetensors", "header starts with a UTF-8 byte-order mark, not '{'",
     st(b"\xef\xbb\xbf{}")),
    ("negative-integer.safetensors", "negative integer in a shape",
     st("{" + t("a", "F32", [-1], 0, 4) + "}", f32(1.0))),
    ("negative-zero.safetensors", "'-0' in a shape (a negative literal)",
     st("{" + t("a", "F32", ["-0"], 0, 0) + "}")),
    ("negative-offset.safetensors", "negative integer in data_offsets",
     st("{" + t("a", "F32", [1], -4, 0) + "}", f32(1.0))),
    ("fractional-integer.safetensors", "fraction 2.5 in a shape",
     st("{" + t("a", "F32", ["2.5"], 0, 8) + "}", f32(1.0, 2.0))),
    ("float-integer.safetensors", "integral double 4.0 in data_offsets",
     st("{" + t("a", "F32", [1], 0, "4.0") + "}", f32(1.0))),
    ("exponent-integer.safetensors", "exponent form 1e0 in a shape",
     st("{" + t("a", "F32", ["1e0"], 0, 4) + "}", f32(1.0))),
    ("huge-integer.safetensors", "integer 2^64 overflows 64 bits",
     st("{" + t("a", "F32", [1], 0, 18446744073709551616) + "}", f32(1.0))),
    ("shape-entry-over-int64.safetensors", "shape entry 2^63 does not fit a signed extent",
     st("{" + t("a", "F32", [9223372036854775808], 0, 4) + "}", f32(1.0))),
    ("unknown-dtype.safetensors", "dtype Q7 is not a safetensors dtype",
     st("{" + t("a", "Q7", [1], 0, 4) + "}", f32(1.0))),
    ("unsupported-dtype.safetensors", "dtype I32 is standard but not readable here",
     st("{" + t("a", "I32", [1], 0, 4) + "}", f32(1.0))),
    ("three-offsets.safetensors", "data_offsets with three entries",
     st('{"a":{"dtype":"F32","shape":[2],"data_offsets":[0,4,8]}}', f32(1.0, 2.0))),
    ("one-offset.safetensors", "data_offsets with one entry",
     st('{"a":{"dtype":"F32","shape":[1],"data_offsets":[4]}}', f32(1.0))),
    ("shape-overflow.safetensors", "shape product 2^66 overflows 64 bits",
     st("{" + t("a", "F32", [4294967296, 4294967296, 4], 0, 4) + "}", f32(1.0))),
    ("shape-overflow-with-zero.safetensors",
     "non-zero extents overflow 64 bits although a 0 extent makes the tensor empty",
     st("{" + t("a", "F32", [0, 4294967296, 4294967296], 0, 0) + "}")),
    ("byte-size-overflow.safetensors", "2^62 elements x 4 bytes overflows 64 bits",
     st("{" + t("a", "F32", [4611686018427387904], 0, 4) + "}", f32(1.0))),
    ("size-mismatch.safetensors", "8 bytes of data for shape [3] x F32 (needs 12)",
     st("{" + t("a", "F32", [3], 0, 8) + "}", f32(1.0, 2.0))),
    ("reversed-offsets.safetensors", "data_offsets [8, 0] with begin > end",
     st("{" + t("a", "F32", [2], 8, 0) + "}", f32(1.0, 2.0))),
    ("offsets-past-end.safetensors", "data_offsets end beyond the data section",
     st("{" + t("a", "F32", [100], 0, 400) + "}", f32(1.0))),
    ("hole.safetensors", "bytes [4, 8) belong to no tensor",
     st("{" + t("a", "F32", [1], 0, 4) + "," + t("b", "F32", [1], 8, 12) + "}",
        f32(1.0, 2.0, 3.0))),
    ("overlap.safetensors", "tensors a [0, 8) and b [4, 12) overlap",
     st("{" + t("a", "F32", [2], 0, 8) + "," + t("b", "F32", [2], 4, 12) + "}",
        f32(1.0, 2.0, 3.0))),
    ("overlap-same-range.safetensors", "two tensors on the same bytes [0, 4)",
     st("{" + t("a", "F32", [1], 0, 4) + "," + t("b", "F32", [1], 0, 4) + "}", f32(1.0))),
    ("zero-size-inside-tensor.safetensors", "zero-size tensor placed inside another's bytes",
     st("{" + t("a", "F32", [2], 0, 8) + "," + t("z", "F32", [0], 4, 4) + "}", f32(1.0, 2.0))),
    ("first-offset-nonzero.safetensors", "the first tensor starts at 4, not 0",
     st("{" + t("a", "F32", [1], 4, 8) + "}", f32(1.0, 2.0))),
    ("trailing-bytes.safetensors", "4 bytes after the last tensor",
     st(ONE, f32(1.0, 2.0))),
    ("data-without-tensors.safetensors", "no tensors but a non-empty data section",
     st("{}", f32(1.0, 2.0))),
    ("duplicate-names.safetensors", "tensor name 'a' twice (the reference keeps the last)",
     st("{" + t("a", "F32", [1], 0, 4) + "," + t("a", "F32", [1], 4, 8) + "}", f32(1.0, 2.0))),
    ("duplicate-metadata.safetensors", "__metadata__ twice",
     st('{"__metadata__":{"a":"1"},"__metadata__":{"b":"2"}}')),
    ("duplicate-metadata-key.safetensors", "metadata key 'k' twice",
     st('{"__metadata__":{"k":"1","k":"2"}}')),
    ("duplicate-field.safetensors", "field 'dtype' twice in one tensor",
     st('{"a":{"dtype":"F32","dtype":"F64","shape":[1],"data_offsets":[0,4]}}', f32(1.0))),
    ("missing-dtype.safetensors", "tensor without dtype",
     st('{"a":{"shape":[1],"data_offsets":[0,4]}}', f32(1.0))),
    ("missing-shape.safetensors", "tensor without shape",
     st('{"a":{"dtype":"F32","data_offsets":[0,4]}}', f32(1.0))),
    ("missing-offsets.safetensors", "tensor without data_offsets",
     st('{"a":{"dtype":"F32","shape":[1]}}', f32(1.0))),
    ("unknown-field.safetensors", "tensor with a field other than dtype/shape/data_offsets",
     st('{"a":{"dtype":"F32","shape":[1],"data_offsets":[0,4],"stride":[1]}}', f32(1.0))),
    ("tensor-not-object.safetensors", "tensor entry is an array",
     st('{"a":[0,4]}')),
    ("dtype-not-string.safetensors", "dtype is a number",
     st('{"a":{"dtype":4,"shape":[1],"data_offsets":[0,4]}}', f32(1.0))),
    ("shape-not-array.safetensors", "shape is a number",
     st('{"a":{"dtype":"F32","shape":1,"data_offsets":[0,4]}}', f32(1.0))),
    ("shape-nested-array.safetensors", "shape holds an array",
     st('{"a":{"dtype":"F32","shape":[[1]],"data_offsets":[0,4]}}', f32(1.0))),
    ("shape-string-entry.safetensors", "shape holds a string",
     st('{"a":{"dtype":"F32","shape":["1"],"data_offsets":[0,4]}}', f32(1.0))),
    ("metadata-not-object.safetensors", "__metadata__ is a string",
     st('{"__metadata__":"format=pt"}')),
    ("metadata-null.safetensors", "__metadata__ is null", st('{"__metadata__":null}')),
    ("metadata-value-not-string.safetensors", "metadata value is a number",
     st('{"__metadata__":{"epoch":3}}')),
    ("deep-nesting.safetensors", "100000 nested arrays where a metadata string belongs",
     st('{"__metadata__":{"k":' + "[" * 100000 + "]" * 100000 + "}}")),
]

# Fuzzer findings kept as regression inputs: file name -> what it found.
FUZZ_NOTES = {}

# What a user reads in README.md: one line per file.
README_HEAD = """# Malformed safetensors corpus

Every file here breaks one rule of docs/file-formats.md and must be refused by
`bfa::io::SafetensorsFile` with a `bfa::FormatError` naming the rule;
`tests/safetensors_test.cpp` asserts a message substring per file and fails on a file it
does not list. The files are generated by `make_corpus.py` (Python standard library,
`/usr/bin/python3 tests/data/malformed/make_corpus.py`) and committed, so the tests do not
need Python. Files named `fuzz-*` are inputs found by the fuzzer (`scripts/fuzz.sh`), kept
as regression tests; the generator does not touch them.

Unless a line says otherwise the header is padded with spaces to a multiple of 8 bytes,
as the reference writer does, so only the rule named is broken.

| file | rule broken |
|---|---|
"""

README_FUZZ = """
## Fuzzer findings

| file | what it found |
|---|---|
"""


def valid_seeds():
    """Valid files covering every dtype and layout the reader accepts."""
    heads_meta = '"__metadata__":{"activation":"gelu","format":"pt"}'
    w0 = f32(*[0.1 * i for i in range(12)])
    b0 = f32(0.0, 0.5, -0.5, 1.0)
    w2 = f32(1.0, -1.0, 0.25, 2.0)
    b2 = f32(0.0)
    heads = ("{" + heads_meta + "," + t("intra.0.weight", "F32", [4, 3], 0, 48) + "," +
             t("intra.0.bias", "F32", [4], 48, 64) + "," +
             t("intra.2.weight", "F32", [1, 4], 64, 80) + "," +
             t("intra.2.bias", "F32", [1], 80, 84) + "}")
    tokens = ("{" + t("tokens.0", "F16", [2, 2, 3], 0, 24) + "," +
              t("cls", "BF16", [1, 3], 24, 30) + "}")
    scores = ("{" + t("intra.0", "F64", [2, 2], 0, 32) + "," + t("inter", "F64", [1], 32, 40) +
              "}")
    mixed = ("{" + t("z", "F32", [0, 5], 0, 0) + "," + t("s", "F64", [], 0, 8) + "," +
             t("h", "F16", [3], 8, 14) + "," + t("b", "BF16", [1], 14, 16) + "}")
    return [
        ("empty.safetensors", st("{}")),
        ("metadata-only.safetensors", st('{"__metadata__":{"k":"v"}}')),
        ("heads.safetensors", st(heads, w0 + b0 + w2 + b2)),
        ("tokens.safetensors", st(tokens, bytes(range(30)))),
        ("scores.safetensors", st(scores, struct.pack("<5d", 0.9, 0.1, 0.5, 0.7, 1.0))),
        # Unpadded: the data section starts at an odd address.
        ("mixed-unaligned.safetensors",
         st(mixed, struct.pack("<d", 3.5) + bytes([0, 60, 0, 188, 0, 0, 128, 63]),
            padded=False)),
    ]


def main() -> int:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--seeds", help="write the valid seed files into this directory")
    args = parser.parse_args()

    if args.seeds:
        os.makedirs(args.seeds, exist_ok=True)
        for name, data in valid_seeds():
            with open(os.path.join(args.seeds, name), "wb") as f:
                f.write(data)
        print("wrote %d seed files to %s" % (len(valid_seeds()), args.seeds))
        return 0

    names = [name for name, _, _ in CORPUS]
    assert len(names) == len(set(names)), "duplicate corpus file name"
    for name, _, data in CORPUS:
        with open(os.path.join(HERE, name), "wb") as f:
            f.write(data)

    fuzz = sorted(n for n in os.listdir(HERE) if n.startswith("fuzz-"))
    lines = [README_HEAD]
    lines += ["| `%s` | %s |\n" % (name, rule.replace("|", "\\|")) for name, rule, _ in CORPUS]
    if fuzz:
        lines.append(README_FUZZ)
        lines += ["| `%s` | %s |\n" % (n, FUZZ_NOTES.get(n, "")) for n in fuzz]
    with open(os.path.join(HERE, "README.md"), "w", encoding="utf-8") as f:
        f.write("".join(lines))
    print("wrote %d corpus files and README.md" % len(CORPUS))
    return 0


if __name__ == "__main__":
    sys.exit(main())
