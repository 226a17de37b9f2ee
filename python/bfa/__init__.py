"""bfa: BFA++ hierarchical visual token pruning for multi-view VLA policies.

The compiled core is ``bfa._bfa`` (the C++ library through pybind11); everything is
re-exported here. ``bfa.viz`` holds the pictures (where bfa was built with libpng and
Cairo; otherwise each of its names raises AttributeError saying so); ``bfa.torch``
(imported on demand, needs torch) the PyTorch heads and loss. See docs/python.md.
"""
import sys as _sys

from . import _bfa
from ._bfa import *  # noqa: F401,F403
from ._bfa import __version__, _array_info  # noqa: F401

viz = _bfa.viz
_sys.modules[__name__ + ".viz"] = viz  # `import bfa.viz` and `from bfa.viz import ...`
