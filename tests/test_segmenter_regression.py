"""Users' regression run for the shipped segmenter: `semcli eval` on the sample data set must not fall below the
mAP recorded in configs/targets.yaml (the figures come from that same command; a retrained checkpoint updates both)."""

from __future__ import annotations

import json
from pathlib import Path

import pytest
import yaml

from semcli.cli import main
from semcli.config import REPO_ROOT

TARGETS = yaml.safe_load((REPO_ROOT / "configs" / "targets.yaml").read_text())["segmenter"]


def test_shipped_checkpoint_keeps_its_recorded_map(tmp_path: Path, monkeypatch: pytest.MonkeyPatch) -> None:
    out = tmp_path / "eval"
    argv = ["semcli", "eval", "--model", str(REPO_ROOT / TARGETS["checkpoint"]), "--data"]
    argv += [str(REPO_ROOT / TARGETS["data"]), "--split", TARGETS["split"], "--out", str(out), "--threads", "1"]
    monkeypatch.setattr("sys.argv", argv)
    with pytest.raises(SystemExit) as exit_info:
        main()
    assert exit_info.value.code in (0, None)
    metrics = json.loads((out / "metrics.json").read_text())
    assert metrics["images"] == 4
    assert metrics["mask"]["map"] >= TARGETS["mask_map"]
    assert metrics["mask"]["ap50"] >= TARGETS["mask_ap50"]
    assert metrics["box"]["map"] >= TARGETS["box_map"]
