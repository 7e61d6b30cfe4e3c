"""--out never mixes two runs: an earlier run is refused or, with --overwrite, cleared."""

from __future__ import annotations

from pathlib import Path
from typing import Any

import pytest

from mavctl.cli import main as cli_main
from mavctl.outdir import RUN_FILES, OutDirError, fresh_default, prepare_out


def _earlier_run(folder: Path) -> None:
    folder.mkdir()
    for name in ("manifest.json", "metrics.json", "run.mcap", "traffic.tlog", "plot.png"):
        (folder / name).write_text("old")


def test_a_new_or_empty_folder_is_used_as_it_is(tmp_path: Path) -> None:
    assert prepare_out(tmp_path / "new", RUN_FILES, overwrite=False, what="mavctl run") == []
    assert (tmp_path / "new").is_dir()
    assert prepare_out(tmp_path / "new", RUN_FILES, overwrite=False, what="mavctl run") == []


def test_an_earlier_run_is_refused_and_left_alone(tmp_path: Path) -> None:
    _earlier_run(tmp_path / "r")
    with pytest.raises(OutDirError, match=r"holds an earlier mavctl run .*--overwrite"):
        prepare_out(tmp_path / "r", RUN_FILES, overwrite=False, what="mavctl run")
    assert (tmp_path / "r" / "run.mcap").read_text() == "old"


def test_overwrite_removes_exactly_the_files_a_run_writes(tmp_path: Path) -> None:
    _earlier_run(tmp_path / "r")
    removed = prepare_out(tmp_path / "r", RUN_FILES, overwrite=True, what="mavctl run")
    assert sorted(p.name for p in removed) == [
        "manifest.json",
        "metrics.json",
        "plot.png",
        "run.mcap",
        "traffic.tlog",
    ]
    assert list((tmp_path / "r").iterdir()) == []


def test_a_folder_with_other_files_is_never_cleared(tmp_path: Path) -> None:
    _earlier_run(tmp_path / "r")
    (tmp_path / "r" / "thesis.tex").write_text("mine")
    for overwrite in (False, True):
        with pytest.raises(OutDirError, match=r"does not write .*thesis\.tex"):
            prepare_out(tmp_path / "r", RUN_FILES, overwrite=overwrite, what="mavctl run")
    assert (tmp_path / "r" / "thesis.tex").read_text() == "mine"
    assert (tmp_path / "r" / "run.mcap").exists()


def test_default_folders_never_collide(tmp_path: Path) -> None:
    (tmp_path / "a").mkdir()
    (tmp_path / "a-2").mkdir()
    assert fresh_default(tmp_path / "a") == tmp_path / "a-3"
    assert fresh_default(tmp_path / "b") == tmp_path / "b"


def test_sitl_refuses_an_earlier_run_before_flying(tmp_path: Path, capsys: Any) -> None:
    _earlier_run(tmp_path / "r")
    assert cli_main(["sitl", "--out", str(tmp_path / "r"), "--no-record"]) == 2
    err = capsys.readouterr().err
    assert "holds an earlier mavctl run" in err and "--overwrite" in err
    assert err.count("\n") == 1
    assert (tmp_path / "r" / "metrics.json").read_text() == "old"
