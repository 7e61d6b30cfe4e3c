"""Records lost to a damaged FMT record: the DataFlash reader against pymavlink.

Run as ``python -m bench.fmt_damage``: one byte of the FMT record of IMU, ATT and RCOU in
the Solo log is changed in five ways, and the records of that type each reader decodes are
counted (pymavlink: ``DFReader_binary.recv_msg``). Prints a table; writes
``bench/results_fmt_damage.json``.
"""

from __future__ import annotations

import contextlib
import json
import os
import tempfile
from collections.abc import Iterator
from pathlib import Path

from pymavlink import DFReader

from tools.dataflash import parse_dataflash

LOG = Path(__file__).resolve().parents[1].parent / "shared" / "flightlogs"
SOLO = LOG / "solo_opensolo-4.0.1_guided_yaw_turns.BIN"


@contextlib.contextmanager
def _quiet() -> Iterator[None]:
    saved, devnull = os.dup(2), os.open(os.devnull, os.O_WRONLY)
    os.dup2(devnull, 2)
    try:
        with contextlib.redirect_stdout(open(os.devnull, "w")):
            yield
    finally:
        os.dup2(saved, 2)
        os.close(saved)
        os.close(devnull)


def _pymavlink(data: bytes, name: str) -> int | str:
    with tempfile.NamedTemporaryFile(suffix=".BIN") as fh:
        fh.write(data)
        fh.flush()
        count = 0
        try:
            with _quiet():
                df = DFReader.DFReader_binary(fh.name)
                while (m := df.recv_msg()) is not None:
                    count += m.get_type() == name
        except Exception as exc:  # pymavlink gives up on some damage: say so
            return f"raises {type(exc).__name__}"
        return count


def main() -> int:
    if not SOLO.is_file():
        print(f"{SOLO} not found")
        return 2
    src = SOLO.read_bytes()
    clean = parse_dataflash(src)
    fmt = clean.messages["FMT"]
    rows = []
    for name in ("IMU", "ATT", "RCOU"):
        o = int(fmt.offsets[list(fmt["Name"]).index(name)])
        comma = o + 25 + src[o + 25 : o + 89].index(b",")
        cases = {
            "unknown format char": (o + 10, ord("x")),
            "length byte": (o + 4, src[o + 4] ^ 1),
            "name byte": (o + 5, ord("#")),
            "column comma": (comma, ord("X")),
            "type byte": (o + 3, src[o + 3] ^ 1),
        }
        for label, (pos, value) in cases.items():
            data = bytearray(src)
            data[pos] = value
            ours = parse_dataflash(bytes(data))
            n_ours = len(ours.messages[name]) if name in ours.messages else 0
            rows.append(
                {
                    "type": name,
                    "damage": label,
                    "clean": len(clean.messages[name]),
                    "mavctl": n_ours,
                    "pymavlink": _pymavlink(bytes(data), name),
                }
            )
            r = rows[-1]
            print(
                f"{name:5} {label:20} clean {r['clean']:5} mavctl {n_ours:5} pymavlink "
                f"{r['pymavlink']}"
            )
    out = Path(__file__).with_name("results_fmt_damage.json")
    out.write_text(json.dumps(rows, indent=2) + "\n", encoding="utf-8")
    print(f"wrote {out}")
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
