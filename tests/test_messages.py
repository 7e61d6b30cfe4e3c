"""docs/messages.md: each bad input gets the one line the page says, and its exit status."""

from __future__ import annotations

import re
import shlex
from pathlib import Path

import pytest

from mavctl.cli import main as cli_main

ROOT = Path(__file__).resolve().parents[1]
ROW = re.compile(r"^\| `(mavctl [^`]+)` \| `([^`]+)` \| (\d+) \|$")


def rows() -> list[tuple[str, str, int]]:
    text = (ROOT / "docs" / "messages.md").read_text(encoding="utf-8")
    out = [(m[1], m[2], int(m[3])) for line in text.splitlines() if (m := ROW.match(line))]
    assert len(out) >= 15
    return out


@pytest.fixture
def folder(tmp_path: Path, monkeypatch: pytest.MonkeyPatch) -> Path:
    monkeypatch.chdir(tmp_path)
    (tmp_path / "not-a-log.BIN").write_text("not a log\n")
    (tmp_path / "negative.toml").write_text('name = "negative"\nduration_s = -1\n')
    (tmp_path / "earlier-run").mkdir()
    for name in ("manifest.json", "metrics.json"):
        (tmp_path / "earlier-run" / name).write_text("{}")
    (tmp_path / "my-notes").mkdir()
    (tmp_path / "my-notes" / "notes.txt").write_text("mine")
    return tmp_path


@pytest.mark.parametrize(("command", "message", "status"), rows())
def test_the_documented_message(
    command: str, message: str, status: int, folder: Path, capsys: pytest.CaptureFixture[str]
) -> None:
    assert cli_main(shlex.split(command)[1:]) == status
    err = capsys.readouterr().err
    assert err.startswith(message), err
    assert err.count("\n") == 1, err
    assert (folder / "my-notes" / "notes.txt").read_text() == "mine"
