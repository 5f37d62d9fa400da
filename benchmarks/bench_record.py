"""Record-loop speed: 30 frame pairs of 848x480 (incompressible noise, the worst case for zstd) from the
emulated D455, pushed as fast as it takes them, with depth aligned by rs.align or raw, color raw or PNG.
A recorder keeps up with a D455 at 30 fps when one round takes under a second."""

from __future__ import annotations

from pathlib import Path

import pytest

from semcli.camera.emulated import EmulatedD455, pattern_script
from semcli.session.recorder import record

W, H, FRAMES = 848, 480, 30
SCRIPT = list(pattern_script(W, H, 30, frames=FRAMES + 1))  # the syncer cannot pair the first frame


@pytest.mark.parametrize(("align", "compress"), [(True, "none"), (False, "none"), (True, "png")])
def test_bench_record_30_frames(benchmark, tmp_path: Path, align: bool, compress: str) -> None:
    def run() -> int:
        out = tmp_path / "bench.mcap"
        cam = EmulatedD455(SCRIPT, width=W, height=H, align=align)
        return record(cam, out, compress=compress).frames

    assert benchmark.pedantic(run, rounds=3, iterations=1) == FRAMES
