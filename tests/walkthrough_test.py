#!/usr/bin/python3
"""Runs docs/walkthrough.md as a user would and checks what it says the commands print.

Every fenced block of the page carries a marker, an HTML comment on the line before it
(invisible on the rendered page):

    <!-- walkthrough: scenario NAME -->  starts a fresh, empty scratch directory
    <!-- walkthrough: file NAME -->      the block is written to the file NAME
    <!-- walkthrough: run -->            the block runs in bash (-e, -u, pipefail); it must exit 0
    <!-- walkthrough: stdout -->         what the last run block printed on stdout
    <!-- walkthrough: stderr -->         what the last run block printed on stderr
    <!-- walkthrough: python-torch -->   Python run with `feats` (a dict of torch tensors) defined;
                                         skipped, and said so, where torch is missing
    <!-- walkthrough: skip REASON -->    not run (a diagram, a template with placeholders)

A fenced block without a marker, or an indented code block, fails the test: every command
of the page is either run or skipped on purpose. The scenario scratch directory is the
first run block's working directory; a `cd` in a block carries over to the next one.

Expected output is matched as a pattern, not byte for byte: whitespace may differ (JSON shown
wrapped), `…` stands for any text, and a number written with d decimals matches a printed
number within one unit of its last decimal (0.968 matches 0.9684 and 0.9675, not 0.966;
integers must be equal). Everything else must be there, in order, and nothing more. Times
vary from machine to machine: the `  1.2s, 3.4s left` that ends each `bfa train` progress
line is taken off the program's output before it is compared (the page says so).

Also checked: every `--option` the page names (outside its `cmake` lines) is an option of
some bfa command's --help.

Usage: walkthrough_test.py --bfa PATH/bfa --doc docs/walkthrough.md --work SCRATCH
       walkthrough_test.py --self-test       (the matcher refuses what it must refuse)
"""
import argparse
import json
import os
import re
import shutil
import subprocess
import sys
import time

MARKER = re.compile(r"^<!--\s*walkthrough:\s*(\S+)\s*(.*?)\s*-->\s*$")
FENCE = re.compile(r"^(```+|~~~+)\s*(\S*)\s*$")
NUMBER = re.compile(r"-?\d+(?:\.\d+)?(?:[eE][-+]?\d+)?")
# The elapsed and remaining time at the end of a `bfa train` progress line.
TRAIN_TIMES = re.compile(r"[ \t]+[0-9.]+s, (?:at most )?[0-9.]+s left[ \t]*$", re.MULTILINE)
ELLIPSIS = re.compile(r"…|\.\.\.")


class Block:
    def __init__(self, line, info, text, marker, argument):
        self.line, self.info, self.text = line, info, text
        self.marker, self.argument = marker, argument


def parse(doc_text):
    """The fenced blocks of the page with their markers; raises on an unmarked block."""
    lines = doc_text.split("\n")
    blocks, errors = [], []
    i = 0
    previous_blank = True
    while i < len(lines):
        m = FENCE.match(lines[i])
        if m:
            fence, info = m.group(1), m.group(2)
            start = i
            i += 1
            body = []
            while i < len(lines) and not lines[i].startswith(fence):
                body.append(lines[i])
                i += 1
            if i == len(lines):
                errors.append(f"line {start + 1}: fenced block is not closed")
                break
            j = start - 1
            marker = MARKER.match(lines[j]) if j >= 0 else None
            if not marker:
                errors.append(f"line {start + 1}: fenced block without a <!-- walkthrough: ... --> "
                              "marker on the line before it")
            else:
                blocks.append(Block(start + 1, info, "\n".join(body) + "\n",
                                    marker.group(1), marker.group(2)))
            i += 1
            previous_blank = False
            continue
        if previous_blank and lines[i].startswith("    ") and lines[i].strip():
            errors.append(f"line {i + 1}: indented code block; use a fenced block with a "
                          "<!-- walkthrough: ... --> marker so that it is run or skipped on purpose")
            while i < len(lines) and (lines[i].startswith("    ") or not lines[i].strip()):
                i += 1
            continue
        previous_blank = not lines[i].strip()
        i += 1
    known = {"scenario", "file", "run", "stdout", "stderr", "python-torch", "skip"}
    for b in blocks:
        if b.marker not in known:
            errors.append(f"line {b.line}: unknown marker '{b.marker}'")
        if b.marker in ("file", "skip") and not b.argument:
            errors.append(f"line {b.line}: '{b.marker}' needs an argument")
    # A scenario marker may stand on its own line before a block's marker too.
    return blocks, errors


def scenarios_in(doc_text):
    """Line numbers at which a scenario starts (standalone markers), with their names."""
    out = []
    for n, line in enumerate(doc_text.split("\n"), 1):
        m = MARKER.match(line)
        if m and m.group(1) == "scenario":
            out.append((n, m.group(2)))
    return out


def pattern_of(expected):
    """A regex for the expected text and the numbers it shows, in order."""
    parts, numbers = [r"\s*"], []
    pos = 0
    tokens = re.compile(r"(…|\.\.\.)|(" + NUMBER.pattern + r")|(\s+)")
    for m in tokens.finditer(expected):
        if m.start() > pos:
            parts.append(re.escape(expected[pos:m.start()]))
        if m.group(1):
            parts.append(r".*?")
        elif m.group(2):
            parts.append("(" + NUMBER.pattern + ")")
            numbers.append(m.group(2))
        else:
            parts.append(r"\s*")
        pos = m.end()
    parts.append(re.escape(expected[pos:]))
    parts.append(r"\s*")
    return re.compile("".join(parts), re.DOTALL), numbers


def decimals(text):
    mantissa = re.split(r"[eE]", text)[0]
    return len(mantissa.split(".")[1]) if "." in mantissa else 0


def number_matches(shown, printed):
    if "." not in shown and "e" not in shown.lower():
        return "." not in printed and "e" not in printed.lower() and int(shown) == int(printed)
    exp = re.split(r"[eE]", shown)
    scale = 10.0 ** (int(exp[1]) if len(exp) > 1 else 0)
    return abs(float(printed) - float(shown)) <= 1.0001 * 10.0 ** -decimals(shown) * scale


def match(expected, actual):
    """None when actual is what expected shows, else what differs."""
    regex, shown = pattern_of(expected)
    m = regex.fullmatch(actual)
    if not m:
        return "the text differs"
    for k, (s, p) in enumerate(zip(shown, m.groups())):
        if not number_matches(s, p):
            return f"number {k + 1} is {p}, the page shows {s}"
    return None


def self_test():
    ok = [
        ('{"a":1,"b":0.968}', '{"a":1,"b":0.9684}'),
        ('{"a":1,\n "b":0.968}', '{"a":1,"b":0.9675}'),
        ("epoch 1/15  steps 13\n...\nepoch 15/15", "epoch 1/15 steps 13\nepoch 2/15\nepoch 15/15\n"),
        ('{"K":75,…,"kept_per_view":[25,27,23]}', '{"K":75,"inter":[1,2],"kept_per_view":[25,27,23]}'),
        ("x 1e-3", "x 1e-3"),
    ]
    bad = [
        ('{"a":1,"b":0.968}', '{"a":1,"b":0.966}'),        # a number off by more than one unit
        ('{"a":1}', '{"a":2}'),                            # an integer off by one
        ('{"a":1}', '{"a":1.5}'),                          # an integer printed as a fraction
        ('{"a":1}', '{"a":1,"b":2}'),                      # more than the page shows
        ('{"a":1,"b":2}', '{"a":1}'),                      # less than the page shows
        ("epoch 1/15\n...\nepoch 15/15", "epoch 1/20\nepoch 20/20"),
        ('{"K":75,…}', '{"K":76,"x":1}'),
    ]
    failures = 0
    for e, a in ok:
        if match(e, a) is not None:
            print(f"self-test: {a!r} should match {e!r}: {match(e, a)}")
            failures += 1
    for e, a in bad:
        if match(e, a) is None:
            print(f"self-test: {a!r} should NOT match {e!r}")
            failures += 1
    blocks, errors = parse("text\n\n    bfa prune --x\n\n```sh\nbfa x\n```\n")
    if len(errors) != 2:
        print(f"self-test: an indented block and an unmarked fence give 2 errors, got {errors}")
        failures += 1
    blocks, errors = parse("<!-- walkthrough: run -->\n```sh\nbfa x\n```\n")
    if errors or len(blocks) != 1 or blocks[0].marker != "run":
        print(f"self-test: a marked block parses, got {errors}")
        failures += 1
    print("self-test:", "FAILED" if failures else "passed")
    return 1 if failures else 0


def subcommands(help_text):
    """The commands listed under a help text's "Subcommands:" heading."""
    parts = re.split(r"^subcommands:\s*$", help_text, flags=re.M | re.I)
    return re.findall(r"^  (\w+)\s", parts[1], re.M) if len(parts) > 1 else []


def help_options(bfa):
    """Every --option of every command's --help."""
    texts = []
    top = subprocess.run([bfa, "--help"], capture_output=True, text=True, check=True).stdout
    texts.append(top)
    commands = subcommands(top)
    seen = set()
    todo = [[c] for c in commands]
    while todo:
        path = todo.pop()
        if tuple(path) in seen:
            continue
        seen.add(tuple(path))
        out = subprocess.run([bfa, *path, "--help"], capture_output=True, text=True).stdout
        texts.append(out)
        for c in subcommands(out):
            todo.append(path + [c])
    return set(re.findall(r"--[a-z][a-z0-9-]*", "\n".join(texts))), len(seen)


def main():
    ap = argparse.ArgumentParser()
    ap.add_argument("--bfa")
    ap.add_argument("--doc")
    ap.add_argument("--work")
    ap.add_argument("--self-test", action="store_true")
    args = ap.parse_args()
    if args.self_test:
        return self_test()

    bfa = os.path.abspath(args.bfa)
    doc_text = open(args.doc, encoding="utf-8").read()
    blocks, errors = parse(doc_text)
    for e in errors:
        print(f"{args.doc}:{e}")
    if errors:
        return 1

    # Options the page names must exist (a renamed option breaks a user following it).
    options, commands = help_options(bfa)
    # (CMake's own options, on the build lines of §0, are not bfa's.)
    bfa_text = "\n".join(l for l in doc_text.split("\n") if not re.match(r"\s*cmake\s", l))
    prose_options = set(re.findall(r"(?<![\w-])--[a-z][a-z0-9-]*", bfa_text))
    missing = sorted(o for o in prose_options if o not in options)
    if commands < 5:
        print(f"found only {commands} commands in bfa --help")
        return 1
    if missing:
        print(f"{args.doc}: options no bfa command has (bfa COMMAND --help): {', '.join(missing)}")
        return 1

    env = dict(os.environ)
    env["PATH"] = os.path.dirname(bfa) + os.pathsep + env.get("PATH", "")
    # The page's `python3` is Debian's interpreter.
    shim = os.path.join(os.path.abspath(args.work), "bin")
    os.makedirs(shim, exist_ok=True)
    if not os.path.exists(os.path.join(shim, "python3")):
        os.symlink(sys.executable, os.path.join(shim, "python3"))
    env["PATH"] = shim + os.pathsep + env["PATH"]

    starts = scenarios_in(doc_text)
    failures = 0
    cwd = current = None
    last = None  # (block, completed process)
    checked = ran = 0
    for b in blocks:
        # The scenario whose marker comes last before this block.
        scenario = [name for n, name in starts if n < b.line]
        if b.marker == "skip":
            continue
        if not scenario:
            print(f"{args.doc}:{b.line}: block before any <!-- walkthrough: scenario NAME -->")
            return 1
        if scenario[-1] != current:
            current = scenario[-1]
            cwd = os.path.join(os.path.abspath(args.work), current)
            shutil.rmtree(cwd, ignore_errors=True)
            os.makedirs(cwd)
            last = None
        where = f"{args.doc}:{b.line}"
        if b.marker == "file":
            with open(os.path.join(cwd, b.argument), "w", encoding="utf-8") as f:
                f.write(b.text)
        elif b.marker == "run":
            state = os.path.join(args.work, ".cwd")
            script = f"set -euo pipefail\n{b.text}\npwd > '{state}'\n"
            t0 = time.monotonic()
            p = subprocess.run(["bash", "-c", script], cwd=cwd, env=env, capture_output=True, text=True)
            ran += 1
            print(f"{where}: ran in {time.monotonic() - t0:.1f} s: {b.text.strip().splitlines()[0]}")
            if p.returncode != 0:
                print(f"{where}: exit status {p.returncode}\n--- stdout\n{p.stdout}--- stderr\n{p.stderr}")
                return 1
            cwd = open(state).read().strip()
            last = (b, p)
        elif b.marker in ("stdout", "stderr"):
            if last is None:
                print(f"{where}: expected {b.marker} with no run block before it in its scenario")
                return 1
            actual = last[1].stdout if b.marker == "stdout" else last[1].stderr
            actual = TRAIN_TIMES.sub("", actual)
            why = match(b.text, actual)
            checked += 1
            if why:
                failures += 1
                print(f"{where}: the {b.marker} of the block at line {last[0].line} is not what the "
                      f"page shows ({why})\n--- page\n{b.text}--- program\n{actual}---")
        elif b.marker == "python-torch":
            try:
                import torch  # noqa: F401
            except ImportError:
                print(f"{where}: skipped, torch is not installed")
                continue
            setup = ("import torch\ntorch.manual_seed(0)\n"
                     "feats = {0: torch.randn(3, 768, 8), 4: torch.randn(2, 768, 8, dtype=torch.float64)}\n")
            p = subprocess.run([sys.executable, "-c", setup + b.text], cwd=cwd, env=env,
                               capture_output=True, text=True)
            ran += 1
            if p.returncode != 0:
                print(f"{where}: the Python block failed\n{p.stderr}")
                return 1
            # What it wrote must be a features file bfa reads, holding the tensors given.
            q = subprocess.run([bfa, "inspect", "--json", "features.safetensors"], cwd=cwd, env=env,
                               capture_output=True, text=True)
            got = json.loads(q.stdout) if q.returncode == 0 else None
            want = [{"name": "tokens.0", "dtype": "F32", "shape": [3, 768, 8]},
                    {"name": "tokens.4", "dtype": "F32", "shape": [2, 768, 8]}]
            if (got is None or got["metadata"] != {"grids": "16x16,16x16,16x16"} or
                    [{k: t[k] for k in ("name", "dtype", "shape")} for t in got["tensors"]] != want):
                print(f"{where}: bfa inspect does not read back what the Python block wrote\n"
                      f"{q.stdout}{q.stderr}")
                return 1
            print(f"{where}: ran the Python block; bfa reads the file it wrote")
    if ran == 0 or checked == 0:
        print(f"nothing was run ({ran}) or checked ({checked}): the markers are missing")
        return 1
    print(f"{ran} blocks run, {checked} outputs checked, {failures} differ")
    return 1 if failures else 0


if __name__ == "__main__":
    sys.exit(main())
