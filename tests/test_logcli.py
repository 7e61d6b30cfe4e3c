"""`mavctl log` command line: output, exit codes, export."""

from __future__ import annotations

import csv
import json
from pathlib import Path

import pytest

from tests.shared_logs import SOLO, TLOG, need
from tools.logcli import main


def test_info_solo(capsys: pytest.CaptureFixture[str]) -> None:
    assert main(["info", str(need(SOLO))]) == 0
    out = capsys.readouterr().out
    assert "ArduCopter V4.0.1 (61f191de)" in out
    assert "QUAD X" in out
    assert "GUIDED" in out and "LAND" in out and "LOITER" in out
    assert "DISARMED" in out
    assert "padding" in out and "stale_block" in out
    assert "ATT " in out and "Hz" in out


def test_info_tlog(capsys: pytest.CaptureFixture[str]) -> None:
    assert main(["info", str(need(TLOG))]) == 0
    out = capsys.readouterr().out
    assert "tlog" in out and "ATTITUDE" in out and "crc" in out


def test_manoeuvres_json(capsys: pytest.CaptureFixture[str]) -> None:
    assert main(["manoeuvres", str(need(SOLO)), "--axis", "yaw", "--json"]) == 0
    found = json.loads(capsys.readouterr().out)
    assert [round(m["magnitude_deg"] / 10) for m in found] == [8, 10, 14]
    assert {m["mode"] for m in found} == {"GUIDED"}


def test_manoeuvres_table(capsys: pytest.CaptureFixture[str]) -> None:
    assert main(["manoeuvres", str(need(SOLO)), "--min-deg", "100"]) == 0
    out = capsys.readouterr().out
    assert "2 manoeuvres" in out


@pytest.mark.parametrize(
    "content", [b"", b"just text\n" * 100, bytes(5000), b"\xa3\x95\x80" + bytes(10)]
)
def test_bad_input_one_line_exit_2(
    tmp_path: Path, capsys: pytest.CaptureFixture[str], content: bytes
) -> None:
    p = tmp_path / "bad.BIN"
    p.write_bytes(content)
    assert main(["info", str(p)]) == 2
    err = capsys.readouterr().err
    assert err.count("\n") == 1 and err.startswith("mavctl log: ")
    assert "Traceback" not in err


def test_missing_file_and_usage(tmp_path: Path, capsys: pytest.CaptureFixture[str]) -> None:
    assert main(["info", str(tmp_path / "nope.BIN")]) == 2
    assert "cannot read" in capsys.readouterr().err
    with pytest.raises(SystemExit) as exc:
        main(["manoeuvres", "x", "--axis", "sideways"])
    assert exc.value.code == 2
    with pytest.raises(SystemExit) as exc:
        main(["--help"])
    assert exc.value.code == 0
    assert "manoeuvres" in capsys.readouterr().out


def test_export_csv(tmp_path: Path) -> None:
    assert main(["export", str(need(SOLO)), "--to", "csv", "--out", str(tmp_path)]) == 0
    with (tmp_path / "ATT.csv").open() as fh:
        rows = list(csv.reader(fh))
    assert rows[0][:3] == ["time_s", "TimeUS", "DesRoll"]
    # row 2: units from the log's own FMTU/UNIT/MULT records; Roll is logged in centidegrees
    # and read in degrees, so its multiplier is already applied
    assert rows[1][:4] == ["s", "1e-06 s", "deg", "deg"]
    assert len(rows) > 700
    assert len(list(tmp_path.glob("*.csv"))) == 61
    # times to the microsecond, TimeUS/1e6 exactly
    for row in rows[2:50]:
        assert row[0] == f"{int(row[1]) / 1e6:.6f}".rstrip("0").rstrip(".")


def test_csv_cells_are_shortest_float32_and_tlog_units_come_from_mavlink(tmp_path: Path) -> None:
    import numpy as np

    from tools.logcli import _cells

    assert _cells(np.array([1235.4, 0.1], dtype=np.float32)) == [1235.4, 0.1]
    from mavctl.link.codec import field_units

    assert field_units("ATTITUDE")["rollspeed"] == "rad/s"
    assert field_units("NO_SUCH_MESSAGE") == {}


def test_export_mcap(tmp_path: Path) -> None:
    reader = pytest.importorskip("mcap.reader")
    assert main(["export", str(need(SOLO)), "--to", "mcap", "--out", str(tmp_path)]) == 0
    path = next(tmp_path.glob("*.mcap"))
    with path.open("rb") as fh:
        summary = reader.make_reader(fh).get_summary()
    assert summary is not None
    topics = {c.topic for c in summary.channels.values()}
    assert "/ATT" in topics and len(topics) == 61
