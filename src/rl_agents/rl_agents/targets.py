"""The two pieces of temporal-difference learning that every algorithm here shares.

- `bellman_target`: y = r + gamma^m * (1 - terminated) * V(s'), m the number
  of rewards r sums (1, or up to n with n-step returns). Only a real
  terminal state cuts the future off; a time-limit truncation keeps
  bootstrapping from V(s') (Gymnasium's terminated vs truncated).
- `polyak_update`: target networks trail the online networks,
  theta_target <- (1 - tau) theta_target + tau theta, so the Bellman target
  moves slowly and learning stays stable.
"""
import torch
from torch import nn


def bellman_target(rewards: torch.Tensor, terminated: torch.Tensor, next_value: torch.Tensor,
                   gamma: float, steps: torch.Tensor | None = None) -> torch.Tensor:
    """y = r + gamma^steps * (1 - terminated) * V(s'), elementwise over the batch (steps None: 1)."""
    discount = gamma if steps is None else gamma ** steps
    return rewards + discount * (1.0 - terminated) * next_value


@torch.no_grad()
def polyak_update(online: nn.Module, target: nn.Module, tau: float) -> None:
    """theta_target <- theta_target + tau * (theta - theta_target), parameter by parameter."""
    for p_target, p in zip(target.parameters(), online.parameters()):
        p_target.lerp_(p, tau)
