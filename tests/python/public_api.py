"""The public Python API of bfa as text: one line per name, with its kind and signature.

test_public_api.py compares this listing with tests/python/data/public_api.txt, so that a
change of the package's layout (files moved, bindings split) cannot change what users see
without the listing's diff saying so. Regenerate it on purpose with

    PYTHONPATH=build/dev/python /usr/bin/python3 tests/python/public_api.py > tests/python/data/public_api.txt

What is listed: every name of `bfa`, `bfa.viz` and `bfa.torch` that does not start with an
underscore (plus `__version__`'s presence), and for each class its public members and the
special methods users call (construction, operators, pickling, len/iter/getitem). For
compiled functions the signature is the one pybind11 writes into the docstring (so a type
bound after the function that uses it, which pybind11 then names by its C++ name, shows as
a change); for Python functions it is `inspect.signature`.
"""
import inspect
import re
import sys

SPECIAL = (
    "__init__", "__call__", "__len__", "__iter__", "__getitem__", "__setitem__",
    "__contains__", "__eq__", "__ne__", "__lt__", "__le__", "__gt__", "__ge__", "__hash__",
    "__repr__", "__str__", "__getstate__", "__setstate__", "__reduce__", "__copy__",
    "__deepcopy__", "__enter__", "__exit__", "__int__", "__index__", "__bool__",
    "__dlpack__", "__dlpack_device__", "__array__", "__buffer__", "forward",
)


def _compiled_signatures(obj, name):
    """The signature lines pybind11 writes at the top of a compiled callable's docstring."""
    doc = getattr(obj, "__doc__", None) or ""
    lines = []
    for line in doc.splitlines():
        s = line.strip()
        # "name(args) -> ret" or, for overloads, "1. name(args) -> ret"
        head = s.split(". ", 1)[1] if s[:1].isdigit() and ". " in s else s
        if head.startswith(name + "("):
            lines.append(head)
    return lines


def _signature(obj, name):
    if callable(obj):
        try:
            return [name + str(inspect.signature(obj))]
        except (TypeError, ValueError):
            pass
    return _compiled_signatures(obj, name)


def _kind(obj):
    if inspect.isclass(obj):
        return "class"
    if isinstance(obj, property):
        return "property"
    if isinstance(obj, staticmethod):
        return "staticmethod"
    if isinstance(obj, classmethod):
        return "classmethod"
    if inspect.ismodule(obj):
        return "module"
    if callable(obj):
        return "function"
    return "value:" + type(obj).__name__


def _class_lines(prefix, cls):
    out = []
    for name in sorted(set(dir(cls))):
        if name.startswith("_") and name not in SPECIAL:
            continue
        raw = inspect.getattr_static(cls, name, None)
        if raw is None:
            continue
        # Members inherited from object or builtins say nothing about bfa.
        owner = next((k for k in cls.__mro__ if name in vars(k)), None)
        if owner is None or owner.__module__ == "builtins":
            continue
        if owner is not cls and not (owner.__module__ or "").startswith("bfa"):
            if owner.__module__.startswith(("torch", "typing", "collections")):
                # nn.Module's or NamedTuple's own members: list only that they are inherited
                continue
        kind = _kind(raw)
        if kind == "value:" + type(raw).__name__ and type(raw).__name__ == "instancemethod":
            kind = "method"
        if type(raw).__name__ in ("instancemethod", "function", "builtin_function_or_method",
                                  "wrapper_descriptor", "method_descriptor"):
            kind = "method"
        target = getattr(cls, name, raw)
        sigs = _signature(raw.__func__ if hasattr(raw, "__func__") else target, name)
        if isinstance(raw, property) or type(raw).__name__ == "property":
            kind, sigs = "property", []
            if raw.fset is not None:
                kind = "property(rw)"
        if kind.startswith("value:"):
            # enum members and class constants: their repr is the API
            sigs = [repr(target)]
        line = f"{prefix}.{name} {kind}"
        out.append(line + ("" if not sigs else " " + " | ".join(sigs)))
    return out


def pictures():
    """Whether this bfa has the pictures (bfa.viz's names; BFA_VIZ)."""
    import bfa

    return hasattr(bfa.viz, "Image")


def listing():
    import bfa
    import bfa.viz
    import bfa.torch

    lines = [f"bfa.__version__ present={hasattr(bfa, '__version__')}"]
    # A build without the pictures (BFA_VIZ) lists no bfa.viz names (test_public_api.py).
    modules = [(bfa, "bfa"), (bfa.viz, "bfa.viz"), (bfa.torch, "bfa.torch")]
    if not pictures():
        modules = [m for m in modules if m[1] != "bfa.viz"]
    for mod, prefix in modules:
        # A module's `__all__` is its public list where it has one (bfa.torch); otherwise
        # every name without a leading underscore (the compiled module's).
        names = getattr(mod, "__all__", None) or [n for n in dir(mod) if not n.startswith("_")]
        for name in sorted(set(names)):
            obj = getattr(mod, name)
            if inspect.ismodule(obj):
                if prefix == "bfa" and name in ("viz", "torch"):
                    lines.append(f"{prefix}.{name} module")
                continue
            # Re-exported third-party names (torch, nn, typing helpers) are not bfa's API.
            origin = getattr(obj, "__module__", None) or ""
            if inspect.isclass(obj) or inspect.isfunction(obj) or inspect.isbuiltin(obj):
                if origin and not origin.startswith("bfa"):
                    continue
            kind = _kind(obj)
            if kind == "class":
                # The defining module too: pickles and reprs name it.
                lines.append(f"{prefix}.{name} class module={obj.__module__}")
                lines.extend(_class_lines(f"{prefix}.{name}", obj))
            else:
                sigs = _signature(obj, name) if kind == "function" else [repr(obj)]
                lines.append(f"{prefix}.{name} {kind}" + ("" if not sigs else " " + " | ".join(sigs)))
    return lines


def text():
    """The listing as one string; object addresses in default values are dropped."""
    return "".join(re.sub(r" at 0x[0-9a-fA-F]+", "", line) + "\n" for line in listing())


if __name__ == "__main__":
    sys.stdout.write(text())
