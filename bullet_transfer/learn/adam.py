"""torch.optim.Adam without the torch.compile wrappers that import torch._dynamo.

torch wraps ``Optimizer.add_param_group``, ``zero_grad``, ``state_dict`` and ``load_state_dict``
in ``torch._disable_dynamo`` and ``Adam.step`` in a grad-mode wrapper; each imports
torch._dynamo on its first call, which costs 1.3-1.4 s of CPU (on the AMD EPYC) in every
process that builds an optimizer: each CLI command that trains, each seed worker, each test
that starts one (benchmarks/RESULTS.md, "Test suite"). Outside torch.compile those wrappers
only switch dynamo off around the call and set grad mode off, so :class:`Adam` calls the
functions they wrap under ``torch.no_grad()``: the same arithmetic, the same state_dict
format, the same step hooks (``register_optimizer_step_post_hook`` still sees every step),
bit for bit (tests/test_adam.py). This project never compiles; a plugin that does may use
torch.optim.Adam itself.
"""

from __future__ import annotations

import inspect
from typing import Any

import torch
from torch.optim import Optimizer

_OPTIMIZER = {name: inspect.unwrap(getattr(Optimizer, name))
              for name in ("add_param_group", "zero_grad", "state_dict", "load_state_dict")}
_ADAM_STEP = inspect.unwrap(torch.optim.Adam.step)  # below the step hooks torch adds on first use


class Adam(torch.optim.Adam):
    """``torch.optim.Adam`` (same arguments, defaults and results) that never imports torch._dynamo."""

    def add_param_group(self, param_group: dict[str, Any]) -> None:
        _OPTIMIZER["add_param_group"](self, param_group)

    def zero_grad(self, set_to_none: bool = True) -> None:
        _OPTIMIZER["zero_grad"](self, set_to_none)

    def state_dict(self) -> dict[str, Any]:
        return _OPTIMIZER["state_dict"](self)

    def load_state_dict(self, state_dict: dict[str, Any]) -> None:
        _OPTIMIZER["load_state_dict"](self, state_dict)

    def step(self, closure=None):  # noqa: ANN001, ANN201 (torch's signature)
        if self.defaults["differentiable"]:
            raise ValueError("bullet_transfer.learn.adam.Adam does not support differentiable=True")
        with torch.no_grad():  # what torch's wrapper does for differentiable=False
            return _ADAM_STEP(self, closure)
