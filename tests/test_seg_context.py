"""The dense head's context branch: a label that depends on what lies beyond its convs' reach only with the
branch; added to a checkpoint's head, the model starts as that head and the branch trains; option errors."""

from __future__ import annotations

from pathlib import Path

import pytest
import torch
from seg_shapes import tiny_head_checkpoint

from semcli.classes import SEGMENTATION_CLASSES
from semcli.errors import InputError
from semcli.segmentation.config import SemanticHeadConfig, load_model_config
from semcli.segmentation.preprocess import GRAVITY_FEATURES, depth_grid_size
from semcli.segmentation.semantic_head import DenseSemanticHead
from semcli.segmentation.trainer import model_from_checkpoint, with_semantic_head

CLASSES = list(SEGMENTATION_CLASSES)
"""The classes tiny_head_checkpoint saves."""
P3 = 16
"""P3 cells a side: three 3x3 convs reach 3 cells either side, so the first cells cannot see the far corner."""


def _pyramid() -> list[torch.Tensor]:
    return [torch.randn(1, 8, P3 // 2**i, P3 // 2**i) for i in range(3)]


@pytest.mark.parametrize(("context", "level", "reaches"), [(False, 2, False), (True, 2, True), (True, 0, False)])
def test_a_far_corner_of_p5_reaches_the_opposite_corners_logits_only_through_the_context_branch(
    context: bool, level: int, reaches: bool
) -> None:
    """Moving the last cell of P5 (P3 cells 10-15 after its bilinear x4) or of P3 itself: the output's first 2x2
    pixels come from P3 cells 0-1 (bilinear x2, half-pixel centres, edge clamped), which three 3x3 convs connect to
    P3 cells 0-4 only; the branch reads P5, not P3."""
    torch.manual_seed(0)
    # no norm: GroupNorm's statistics span the whole map and would carry any change everywhere
    head = DenseSemanticHead(8, SemanticHeadConfig(convs=3, channels=8, context=context), 4, "none").eval()
    pyramid = _pyramid()
    moved = [p.clone() for p in pyramid]
    moved[level][..., -1, -1] += 5.0
    with torch.no_grad():
        before, after = head(pyramid), head(moved)
    assert before.shape == (1, 5, 2 * P3, 2 * P3)
    corner = (after[..., :2, :2] - before[..., :2, :2]).abs().max().item()
    assert (corner > 1e-5) if reaches else (corner == 0.0)
    assert (after[..., -2:, -2:] - before[..., -2:, -2:]).abs().max() > 1e-3  # near the change, every head sees it


def test_context_added_to_a_checkpoint_starts_as_its_head_and_trains(tmp_path: Path) -> None:
    torch.manual_seed(0)
    source, cfg, ckpt = tiny_head_checkpoint(tmp_path, 2)
    model, wider = model_from_checkpoint(ckpt, CLASSES, frozen=True, context=True)
    assert wider.semantic_head == cfg.semantic_head.model_copy(update={"context": True})
    size = cfg.input_size
    g = depth_grid_size(size)
    image, depth = torch.randn(2, 3, size, size), torch.rand(2, 1, g, g) + 1.0
    with torch.no_grad():
        torch.testing.assert_close(model.eval()(image, depth)["segm"], source(image, depth)["segm"])
    branch = [p for n, p in model.named_parameters() if n.startswith("semantic.context.")]
    first = next(p for n, p in model.named_parameters() if n.startswith("semantic.body.0."))  # the first conv's weight
    before = next(p for n, p in source.named_parameters() if n.startswith("semantic.body.0.")).shape[1]
    assert branch and first.shape[1] > before
    reads = first[:, before:]
    assert not reads.any()
    optimizer = torch.optim.SGD(model.semantic.parameters(), lr=0.1)
    for _ in range(2):  # step 1 moves the zero weights (their inputs are not zero), step 2 the branch behind them
        optimizer.zero_grad()
        model.train()(image, depth)["segm"].logsumexp(dim=1).mean().backward()
        optimizer.step()
    assert reads.abs().sum() > 0 and all(p.grad is not None and p.grad.abs().sum() > 0 for p in branch)


def test_context_needs_a_dense_head_and_the_error_names_the_option() -> None:
    with pytest.raises(InputError, match=r"^--semantic-context: .*context branch feeds a dense semantic head"):
        with_semantic_head(load_model_config("yolact_res2net_lite"), 0, context=True)


def test_gravity_and_context_added_together_start_as_the_checkpoints_head(tmp_path: Path) -> None:
    torch.manual_seed(0)
    source, cfg, ckpt = tiny_head_checkpoint(tmp_path, 1)
    model, both = model_from_checkpoint(ckpt, CLASSES, frozen=True, gravity_inputs=True, context=True)
    assert both.semantic_head.gravity_inputs and both.semantic_head.context
    g = depth_grid_size(cfg.input_size)
    image, depth = torch.randn(1, 3, cfg.input_size, cfg.input_size), torch.rand(1, 1, g, g) + 1.0
    with torch.no_grad():
        got = model.eval()(image, torch.cat([depth, torch.randn(1, GRAVITY_FEATURES, g, g)], dim=1))["segm"]
        torch.testing.assert_close(got, source(image, depth)["segm"])
