"""Bad input through the real entry point (`semcli.cli.main`): one line on stderr naming the file (and the
topic), exit status 1, no traceback; bad usage exits 2."""

from __future__ import annotations

import sys
from pathlib import Path

import numpy as np
import pytest
from source_fixtures import COLOR_K, write_session

from semcli.cli import main
from semcli.session import messages as m
from semcli.session import topics
from semcli.session.writer import SessionWriter


def run_cli(args: list[str], monkeypatch: pytest.MonkeyPatch, capsys: pytest.CaptureFixture[str]) -> tuple[int, str]:
    monkeypatch.setattr(sys, "argv", ["semcli", *args])
    with pytest.raises(SystemExit) as exit_info:
        main()
    return int(exit_info.value.code or 0), capsys.readouterr().err


def color_only(path: Path, color_encoding: str = "rgb8", depth: bool = False) -> Path:
    with SessionWriter(path) as w:
        w.write_camera_info(topics.COLOR_INFO, 1, topics.COLOR_OPTICAL_FRAME, COLOR_K)
        rgb = np.zeros((48, 64, 3), np.uint8)
        if color_encoding == "rgb8":
            w.write_color(1, rgb)
        else:  # an encoding the project does not decode
            msg = m.image_msg(1, topics.COLOR_OPTICAL_FRAME, rgb, "rgb8")
            msg.encoding = color_encoding
            w.write(topics.COLOR, m.IMAGE, msg, 1)
        if depth:
            w.write_depth(1, np.ones((48, 64), np.uint16), aligned=True)
    return path


def cases(tmp: Path) -> dict[str, tuple[Path, list[str]]]:
    """Each bad input and the words its message must contain (besides the file name)."""
    text = tmp / "notes.txt"
    text.write_text("not a bag\n")
    full = tmp / "full.mcap"
    write_session(full, n=2)
    cut = tmp / "cut.mcap"
    cut.write_bytes(full.read_bytes()[:300])
    mono_depth = tmp / "mono_depth.mcap"
    with SessionWriter(mono_depth) as w:
        w.write_camera_info(topics.ALIGNED_DEPTH_INFO, 1, topics.COLOR_OPTICAL_FRAME, COLOR_K)
        w.write(topics.ALIGNED_DEPTH, m.IMAGE, m.image_msg(1, "c", np.ones((48, 64), np.uint8), "mono8"), 1)
    (tmp / "empty_dir").mkdir()
    return {
        "missing": (tmp / "nope.mcap", ["no such file"]),
        "not a recording": (text, ["not a recording"]),
        "empty folder": (tmp / "empty_dir", ["not a recording"]),
        "truncated": (cut, ["truncated", "no complete chunk"]),
        "no depth topic": (color_only(tmp / "color_only.mcap"), ["no depth topic"]),
        "depth encoding": (mono_depth, [topics.ALIGNED_DEPTH, "unsupported depth encoding 'mono8'"]),
        "color encoding": (
            color_only(tmp / "yuv.mcap", "yuv422", depth=True),
            [topics.COLOR, "unsupported color encoding 'yuv422'"],
        ),
    }


@pytest.fixture(scope="module")
def bad_inputs(tmp_path_factory: pytest.TempPathFactory) -> dict[str, tuple[Path, list[str]]]:
    return cases(tmp_path_factory.mktemp("bad"))


@pytest.mark.parametrize(
    "case",
    ["missing", "not a recording", "empty folder", "truncated", "no depth topic", "depth encoding", "color encoding"],
)
@pytest.mark.parametrize("as_json", [False, True])
def test_bad_input_gives_one_line_and_exit_1(bad_inputs, case: str, as_json: bool, monkeypatch, capsys) -> None:
    path, words = bad_inputs[case]
    code, err = run_cli(["info", str(path), *(["--json"] if as_json else [])], monkeypatch, capsys)
    assert code == 1
    lines = err.strip().splitlines()
    assert len(lines) == 1, err
    assert lines[0].startswith("error: ") and str(path) in lines[0] and "Traceback" not in err
    for word in words:
        assert word in lines[0]


@pytest.mark.parametrize("args", [["info"], ["info", "a.mcap", "--no-such-option"]])
def test_bad_usage_exits_2(args: list[str], monkeypatch, capsys) -> None:
    code, _ = run_cli(args, monkeypatch, capsys)
    assert code == 2
