"""Two cheaper forms of the update's costliest operations, timed in alternation: what they would save.

    python benchmarks/update_ops.py [--config paper] [--rounds 3] [--iterations 10]

Neither is used by the project: both change the numbers in the last bits, so adopting one means
re-measuring every claim (issue 27's rule). This measures what they would buy first:

- torch's CPU tanh (SLEEF's 1-ulp vector tanh) against the same function as 2 sigmoid(2x) - 1;
- torch.optim.Adam's default single-tensor step against ``fused=True``.

Part 1 times each operation on the learner's shapes (a 2,048-step minibatch, the hidden width of
the config) and prints the largest difference from the default. Part 2 builds the config's
Trainer as the CLI does on 2 cores (one physics worker, the evaluation worker, the update's
threads), runs 3 warm-up iterations and times ``--iterations`` more, for the default, the
sigmoid form, and both, in turn (A B C A B C): seconds per iteration, the update's and the
rollout's.
"""

from __future__ import annotations

import platform
import time

import torch
from torch import nn

from bullet_transfer.config import load_config
from bullet_transfer.core.seeds import seed_everything
from bullet_transfer.learn.ppo import Trainer
from trainer_timing import cli_workers, iteration_arguments, mean, timed_iterations

DEFAULT_TANH = nn.Tanh.forward
DEFAULT_ADAM = torch.optim.Adam.__init__


def sigmoid_tanh(self, x: torch.Tensor) -> torch.Tensor:
    return torch.sigmoid(x * 2.0) * 2.0 - 1.0


def fused_adam(self, *args, **kwargs) -> None:
    kwargs.setdefault("fused", True)
    DEFAULT_ADAM(self, *args, **kwargs)


VARIANTS = {"default": (DEFAULT_TANH, DEFAULT_ADAM), "sigmoid tanh": (sigmoid_tanh, DEFAULT_ADAM),
            "sigmoid tanh + fused Adam": (sigmoid_tanh, fused_adam)}


def use(variant: str) -> None:
    nn.Tanh.forward, torch.optim.Adam.__init__ = VARIANTS[variant]


def per_call(fn, n: int = 300) -> float:
    for _ in range(10):
        fn()
    t0 = time.perf_counter()
    for _ in range(n):
        fn()
    return (time.perf_counter() - t0) / n * 1e6


def adam_steps(fused: bool, width: int, steps: int = 200) -> tuple[float, list[torch.Tensor]]:
    torch.manual_seed(0)
    net = nn.Sequential(nn.Linear(23, width), nn.Tanh(), nn.Linear(width, width), nn.Tanh(), nn.Linear(width, 2))
    opt = torch.optim.Adam(net.parameters(), lr=3e-3, fused=fused)
    x, spent = torch.randn(2048, 23), 0.0
    for _ in range(steps):
        opt.zero_grad()
        net(x).pow(2).mean().backward()
        t0 = time.perf_counter()
        opt.step()
        spent += time.perf_counter() - t0
    return spent / steps * 1e6, [p.detach().clone() for p in net.parameters()]


def operations(width: int) -> None:
    x = torch.randn(2048, width)
    exact = torch.tanh(x)
    print(f"\n| operation (2048 x {width}) | us per call | largest difference from the default |")
    print("|---|---:|---:|")
    print(f"| torch.tanh | {per_call(lambda: torch.tanh(x)):.0f} | 0 |")
    diff = (sigmoid_tanh(None, x) - exact).abs().max().item()
    print(f"| 2 sigmoid(2x) - 1 | {per_call(lambda: sigmoid_tanh(None, x)):.0f} | {diff:.1e} |")
    default_us, default_params = adam_steps(False, width)
    fused_us, fused_params = adam_steps(True, width)
    diff = max((a - b).abs().max().item() for a, b in zip(default_params, fused_params))
    print(f"| Adam step, default (policy MLP) | {default_us:.0f} | 0 |")
    print(f"| Adam step, fused=True | {fused_us:.0f} | {diff:.1e} after 200 steps |")


def iterations(cfg, rounds: int, n: int) -> None:
    print("\n| round | variant | iteration s | update s | rollout s |")
    print("|---:|---|---:|---:|---:|")
    for r in range(rounds):
        for variant in VARIANTS:
            use(variant)
            trainer = Trainer(cfg, 0, seed_everything(0, 1))
            try:
                wall, _, rows = timed_iterations(trainer, n)
            finally:
                trainer.close()
            print(f"| {r} | {variant} | {wall:.3f} | {mean(rows, 'update_seconds'):.3f} | "
                  f"{mean(rows, 'sim_seconds'):.3f} |", flush=True)
    use("default")


def main() -> None:
    args = iteration_arguments(__doc__, rounds=3, iterations=10)
    cfg = load_config(args.config)
    print(f"machine: {platform.machine()}, torch {torch.__version__} ({torch.backends.cpu.get_cpu_capability()}), "
          f"config {args.config}")
    torch.set_num_threads(1)  # the learner's setting (learner.torch_threads)
    operations(cfg.learner.hidden[0])
    with cli_workers():
        iterations(cfg, args.rounds, args.iterations)


if __name__ == "__main__":
    main()
