"""PyTorch side of bfa: the importance heads as an ``nn.Module``, their auxiliary loss,
their file, and pruning on torch tensors.

``import bfa.torch`` needs PyTorch; nothing else in bfa does. The pieces:

- :class:`Heads` -- Intra-IP and Inter-IP (docs/semantics.md) as a policy author adds them to a
  model: ``nn.Sequential`` members ``intra`` and ``inter`` whose ``state_dict()`` names and
  shapes are the ones the C++ loader, ``bfa.Heads.load`` and ``bfa prune --weights`` read
  (``intra.{k}.weight`` [out, in], ``intra.{k}.bias`` [out], ``inter.{k}...``, k the
  Sequential indices of the Linear layers).
- :func:`aux_loss` -- L_aux = λ1·L_inter + λ2·L_intra of include/bfa/train.hpp, written
  with torch operations so autograd differentiates it: a fine-tuning loop adds it to the
  policy loss and gets the value and the gradients of the C++ trainer.
- :func:`save_heads` / :func:`load_heads` -- the safetensors file of docs/file-formats.md, written and
  read here in plain Python (no third-party safetensors package is needed).
- :func:`prune` -- the C++ pruner on torch CPU tensors (through DLPack, no copy of the
  tokens), returning torch tensors.

The heads compute in the dtype of their parameters; tokens of another floating dtype
(bf16 from an encoder, say) are converted to it first, as the C++ heads convert each chunk
of rows to their Scalar.
"""

# The package follows the sections of docs/python-torch.md: heads.py (Heads, the MLPs of the
# form bfa computes), loss.py (aux_loss), files.py (save_heads, load_heads, the safetensors
# reader and writer), pruning.py (prune through the compiled module, to_bfa_heads); _common.py
# holds the checks several of them share. Every public name's __module__ is bfa.torch, the
# name users import it by: reprs, pickles (torch.save of a whole module) and the public API
# listing say bfa.torch.Heads whichever file defines it. The tests reach two private names
# here too (_write_safetensors, _converted).

from .files import _write_safetensors, from_bfa_heads, load_heads, save_heads  # noqa: F401
from .heads import ACTIVATIONS, Heads
from .loss import AuxLoss, aux_loss
from .pruning import Pruned, _converted, prune, to_bfa_heads  # noqa: F401

__all__ = [
    "ACTIVATIONS",
    "AuxLoss",
    "Heads",
    "Pruned",
    "aux_loss",
    "from_bfa_heads",
    "load_heads",
    "prune",
    "save_heads",
    "to_bfa_heads",
]

for _name in __all__:
    _obj = globals()[_name]
    if callable(_obj):  # the classes and functions
        _obj.__module__ = __name__
del _name, _obj
