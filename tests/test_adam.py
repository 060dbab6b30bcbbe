"""learn/adam.py: torch.optim.Adam's numbers, state_dict and step hooks, without importing
torch._dynamo (1.3-1.4 s of CPU in every process that trains)."""

from __future__ import annotations

import copy
import re
import subprocess
import sys
from pathlib import Path

import pytest
import torch
from torch import nn
from torch.optim.optimizer import register_optimizer_step_post_hook

from bullet_transfer.learn.adam import Adam

PACKAGE = Path(__file__).resolve().parents[1] / "bullet_transfer"


def _net() -> nn.Module:
    torch.manual_seed(0)
    return nn.Sequential(nn.Linear(5, 16), nn.Tanh(), nn.Linear(16, 3))


def _train(net: nn.Module, opt: torch.optim.Optimizer, steps: int, seed: int = 1) -> None:
    gen = torch.Generator().manual_seed(seed)
    for k in range(steps):
        x = torch.randn(32, 5, generator=gen)
        opt.zero_grad()
        (net(x) ** 2).mean().backward()
        if k == steps // 2:  # a schedule writes the groups' lr, as the learner's annealing does
            for group in opt.param_groups:
                group["lr"] *= 0.5
        opt.step()


def _same_state(a: dict, b: dict) -> bool:
    return (a["param_groups"] == b["param_groups"] and a["state"].keys() == b["state"].keys()
            and all(a["state"][k].keys() == b["state"][k].keys()
                    and all(torch.equal(a["state"][k][n], b["state"][k][n]) for n in a["state"][k])
                    for k in a["state"]))


@pytest.mark.parametrize("kwargs", [{"lr": 3e-3}, {"lr": 1e-2, "betas": (0.8, 0.99), "eps": 1e-6, "weight_decay": 0.01}])
def test_the_same_weights_moments_and_state_dict_as_torch_adam_bit_for_bit(kwargs):
    ours_net, torch_net = _net(), _net()
    ours, theirs = Adam(ours_net.parameters(), **kwargs), torch.optim.Adam(torch_net.parameters(), **kwargs)
    _train(ours_net, ours, 40)
    _train(torch_net, theirs, 40)
    assert all(torch.equal(a, b) for a, b in zip(ours_net.parameters(), torch_net.parameters()))
    assert _same_state(ours.state_dict(), theirs.state_dict())


def test_a_state_dict_moves_either_way_and_training_goes_on_identically():
    """Checkpoints written with torch.optim.Adam load into Adam, and the other way round."""
    a_net, b_net = _net(), _net()
    a, b = torch.optim.Adam(a_net.parameters(), lr=3e-3), Adam(b_net.parameters(), lr=3e-3)
    _train(a_net, a, 10)
    b_net.load_state_dict(a_net.state_dict())
    b.load_state_dict(copy.deepcopy(a.state_dict()))  # as from a file: torch shares equal-typed tensors
    _train(a_net, a, 10, seed=2)
    _train(b_net, b, 10, seed=2)
    assert all(torch.equal(x, y) for x, y in zip(a_net.parameters(), b_net.parameters()))
    c_net = _net()
    c = torch.optim.Adam(c_net.parameters(), lr=3e-3)
    c_net.load_state_dict(b_net.state_dict())
    c.load_state_dict(copy.deepcopy(b.state_dict()))
    assert _same_state(c.state_dict(), b.state_dict())


def test_a_foreign_state_dict_is_refused_as_torch_refuses_it():
    opt = Adam(_net().parameters(), lr=3e-3)
    other = torch.optim.Adam(nn.Linear(2, 2).parameters(), lr=3e-3)
    with pytest.raises(ValueError, match="parameter group that doesn't match"):
        opt.load_state_dict(other.state_dict())


def test_every_step_reaches_the_global_step_hooks():
    """bench/jobs.py counts gradient steps with them; the no-training tests forbid steps with them."""
    steps: list[int] = []
    handle = register_optimizer_step_post_hook(lambda *_: steps.append(1))
    try:
        net = _net()
        _train(net, Adam(net.parameters(), lr=1e-3), 7)
    finally:
        handle.remove()
    assert len(steps) == 7


def test_differentiable_is_refused():
    with pytest.raises(ValueError, match="differentiable"):
        Adam(_net().parameters(), lr=1e-3, differentiable=True).step()


def test_a_pretraining_iteration_never_imports_torch_dynamo():
    code = ("import sys; from bullet_transfer.config import load_config; "
            "from bullet_transfer.core.seeds import seed_everything; from bullet_transfer.learn.ppo import Trainer; "
            "t = Trainer(load_config('smoke'), 0, seed_everything(0)); t.iterate(); t.state(); "
            "assert t.iteration == 1; assert 'torch._dynamo' not in sys.modules, 'torch._dynamo was imported'")
    proc = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True, timeout=120)
    assert proc.returncode == 0, proc.stderr[-2000:]


def test_the_package_builds_every_optimizer_from_learn_adam():
    """A torch.optim optimizer built anywhere in the package brings the import back."""
    built = re.compile(r"torch\.optim\.[A-Z]\w*\(")
    offenders = [f"{path.relative_to(PACKAGE)}:{n}" for path in sorted(PACKAGE.rglob("*.py"))
                 for n, line in enumerate(path.read_text().splitlines(), 1)
                 if built.search(line) and path.name != "adam.py"]
    assert offenders == []
