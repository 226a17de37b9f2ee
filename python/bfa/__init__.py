"""bfa: BFA++ hierarchical visual token pruning for multi-view VLA policies.

The compiled core is ``bfa._bfa``; everything is re-exported here. See docs/python.md.
"""
from ._bfa import *  # noqa: F401,F403
from ._bfa import __version__  # noqa: F401
