"""Model size and cost for ``semcli train --dry-run`` / ``info``: parameter count and multiply-adds per image."""

from __future__ import annotations

import torch
from torch import Tensor, nn


def count_parameters(model: nn.Module, *, trainable_only: bool = True) -> int:
    """Number of parameters: the trainable ones, or all (a run that trains only part of the model)."""
    return sum(p.numel() for p in model.parameters() if p.requires_grad or not trainable_only)


def count_macs(model: nn.Module, input_size: int) -> int:
    """Multiply-accumulates of one forward pass on a square RGB image (Conv2d and Linear layers; FLOPs ≈ 2x MACs).

    Counted with forward hooks in eval mode, so training-only branches are excluded.
    """
    total = 0

    def conv_hook(mod: nn.Conv2d, _inp: tuple[Tensor, ...], out: Tensor) -> None:
        nonlocal total
        kh, kw = mod.kernel_size
        total += out.numel() * (mod.in_channels // mod.groups) * kh * kw

    def linear_hook(mod: nn.Linear, _inp: tuple[Tensor, ...], out: Tensor) -> None:
        nonlocal total
        total += out.numel() * mod.in_features

    hooks = [
        m.register_forward_hook(conv_hook if isinstance(m, nn.Conv2d) else linear_hook)
        for m in model.modules()
        if isinstance(m, nn.Conv2d | nn.Linear)
    ]
    was_training = model.training
    try:
        model.eval()
        with torch.inference_mode():
            device = next(model.parameters()).device
            model(torch.zeros(1, 3, input_size, input_size, device=device))
    finally:
        for h in hooks:
            h.remove()
        model.train(was_training)
    return total
