"""ctest driver: the bfa package as `cmake --install` puts it under a prefix.

    check_installed_python.py PACKAGE_DIR SOURCE_DIR

PACKAGE_DIR is <prefix>/<BFA_PYTHON_INSTALL_DIR>/bfa, SOURCE_DIR the source tree's python/bfa.
Checks that every python/bfa/**/*.py is installed at its place (subpackages included), that
`import bfa` from the prefix does not import torch, and that `import bfa.torch` from the
prefix finds its modules and prunes through the installed compiled module. Prints
"skipped: ..." (a ctest skip) when torch is not importable.
"""
import os
import sys
import tempfile


def python_files(root):
    found = set()
    for d, dirs, files in os.walk(root):
        dirs[:] = [x for x in dirs if x != "__pycache__"]
        found.update(os.path.relpath(os.path.join(d, f), root) for f in files if f.endswith(".py"))
    return found


def main(package_dir, source_dir):
    package_dir, source_dir = os.path.abspath(package_dir), os.path.abspath(source_dir)
    # Files beyond the source's may be left from an earlier install into the same prefix.
    missing = sorted(python_files(source_dir) - python_files(package_dir))
    if missing:
        sys.exit(f"{missing} of {source_dir} are not installed at their place in {package_dir}")

    sys.path.insert(0, os.path.dirname(package_dir))
    import bfa

    if os.path.dirname(os.path.abspath(bfa.__file__)) != package_dir:
        sys.exit(f"import bfa found {bfa.__file__}, not the installed {package_dir}")
    if "torch" in sys.modules:
        sys.exit("import bfa imported torch (only bfa.torch may)")
    try:
        import torch
    except ImportError as e:
        print(f"skipped: torch is not importable ({e})")
        return
    import bfa.torch as bt

    if os.path.dirname(os.path.abspath(bt.__file__)) != os.path.join(package_dir, "torch"):
        sys.exit(f"import bfa.torch found {bt.__file__}, not the installed package")
    torch.manual_seed(0)
    heads = bt.Heads(token_dim=4, views=2, intra_hidden=(3,), inter_hidden=(2,))
    with tempfile.TemporaryDirectory() as d:
        path = os.path.join(d, "heads.safetensors")
        bt.save_heads(heads, path)
        loaded = bt.load_heads(path)
    tokens = torch.randn(8, 4)
    layout = [(2, 2), (2, 2)]
    r = bt.prune(tokens, loaded, layout)
    if not torch.equal(r.tokens, tokens[r.kept]) or len(r.kept) != len(r.selection.kept):
        sys.exit(f"bfa.torch.prune from the installed package returned kept={r.kept.tolist()}")
    print(f"every file of {source_dir} is installed; bfa.torch imports and prunes from {package_dir}")


if __name__ == "__main__":
    if len(sys.argv) != 3:
        sys.exit(__doc__)
    main(sys.argv[1], sys.argv[2])
