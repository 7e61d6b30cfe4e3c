"""A campaign's folder: its manifest, the journal of finished rows (resume), and the result
table (Parquet or CSV) (``mavctl.campaign`` re-exports every public name).
"""

from __future__ import annotations

import importlib
import json
import os
from collections.abc import Iterable
from pathlib import Path
from typing import IO, Any

from mavctl.campaign.spec import (
    LINK_COLUMNS,
    VERDICT_COLUMNS,
    CampaignError,
    CampaignSpec,
    Row,
    columns,
)

JOURNAL = "results.jsonl"
MANIFEST = "campaign.json"


def prepare_folder(folder: Path, spec: CampaignSpec) -> None:
    """Create ``folder`` with the spec's manifest, or check that it holds this spec's."""
    try:
        folder.mkdir(parents=True, exist_ok=True)
    except OSError as exc:
        raise CampaignError(f"cannot create {folder}: {exc.strerror or exc}") from None
    manifest = folder / MANIFEST
    record = {
        "campaign": spec.name,
        "source": spec.source,
        "fingerprint": spec.fingerprint(),
        "seed": spec.seed,
        "controllers": list(spec.controllers),
        "timing": spec.timing,
        "settle_within_s": spec.settle_within_s,
        "latency_compensation": spec.latency_compensation,
        "parameters": {p.name: p.describe() for p in spec.parameters},
    }
    if manifest.exists():
        try:
            old = json.loads(manifest.read_text(encoding="utf-8"))
        except (OSError, json.JSONDecodeError) as exc:
            raise CampaignError(f"{manifest}: unreadable ({exc}); use a new --out") from None
        if old.get("fingerprint") != record["fingerprint"]:
            raise CampaignError(
                f"{folder} holds results of a different campaign (spec fingerprint "
                f"{old.get('fingerprint')}, this spec {record['fingerprint']}); use a new --out"
            )
        return
    if (folder / JOURNAL).exists():
        raise CampaignError(f"{folder} has {JOURNAL} but no {MANIFEST}; use a new --out")
    tmp = manifest.with_suffix(".json.tmp")
    tmp.write_text(json.dumps(record, indent=2) + "\n", encoding="utf-8")
    os.replace(tmp, manifest)


# ---------------------------------------------------------------------------------------
# The journal on disk


def read_journal(path: Path, spec: CampaignSpec) -> tuple[dict[tuple[int, str], Row], int]:
    """Rows on disk by (sample, controller), first one wins; and the byte length of the
    complete lines (a torn last line from an interrupted write is left out)."""
    rows: dict[tuple[int, str], Row] = {}
    if not path.exists():
        return rows, 0
    data = path.read_bytes()
    good = data.rfind(b"\n") + 1
    for n, line in enumerate(data[:good].splitlines(), 1):
        if not line.strip():
            continue
        try:
            row = json.loads(line)
        except json.JSONDecodeError:
            raise CampaignError(f"{path}:{n}: not a JSON row; the journal is damaged") from None
        if not isinstance(row, dict) or row.get("controller") not in spec.controllers:
            raise CampaignError(f"{path}:{n}: not a row of this campaign")
        rows.setdefault((int(row["sample"]), str(row["controller"])), row)
    return rows, good


def done_samples(rows: dict[tuple[int, str], Row], spec: CampaignSpec) -> set[int]:
    """Samples whose rows are there for every controller."""
    count: dict[int, int] = {}
    for sample, _ in rows:
        count[sample] = count.get(sample, 0) + 1
    return {s for s, n in count.items() if n == len(spec.controllers)}


class Journal:
    """Append-only rows file; each batch is written and flushed to disk at once."""

    def __init__(self, path: Path, valid_bytes: int) -> None:
        with open(path, "ab") as fh:
            fh.truncate(valid_bytes)
        self._fh: IO[bytes] = open(path, "ab")  # noqa: SIM115 (closed in close())

    def append(self, rows: Iterable[Row]) -> None:
        text = "".join(json.dumps(r, allow_nan=False) + "\n" for r in rows)
        self._fh.write(text.encode())
        self._fh.flush()
        os.fsync(self._fh.fileno())

    def close(self) -> None:
        self._fh.close()


# ---------------------------------------------------------------------------------------
# Result tables


def sorted_rows(rows: Iterable[Row], spec: CampaignSpec, samples: int) -> list[Row]:
    order = {c: i for i, c in enumerate(spec.controllers)}
    cols = columns(spec)
    kept = [r for r in rows if int(r["sample"]) < samples]
    kept.sort(key=lambda r: (int(r["sample"]), order[r["controller"]]))
    return [{c: r.get(c) for c in cols} for r in kept]


def _column_type(name: str) -> str:
    if name == "sample" or name in LINK_COLUMNS:
        return "int"
    if name in ("controller", "failure", *VERDICT_COLUMNS):
        return "str"
    if name == "settled":
        return "bool"
    return "float"


def have_pyarrow() -> bool:
    try:
        importlib.import_module("pyarrow.parquet")
    except ImportError:
        return False
    return True


def write_table(
    rows: list[Row], cols: list[str], folder: Path, parquet: bool | None = None
) -> Path:
    """``results.parquet`` (if pyarrow is there and ``parquet`` is not False) or
    ``results.csv``; written to a temporary name and renamed into place."""
    use_parquet = have_pyarrow() if parquet is None else parquet
    if use_parquet:
        pa: Any = importlib.import_module("pyarrow")
        pq: Any = importlib.import_module("pyarrow.parquet")

        types = {"int": pa.int64(), "str": pa.string(), "bool": pa.bool_(), "float": pa.float64()}
        schema = pa.schema([(c, types[_column_type(c)]) for c in cols])
        table = pa.Table.from_pylist(rows, schema=schema)
        path = folder / "results.parquet"
        tmp = path.with_suffix(".parquet.tmp")
        pq.write_table(table, tmp)
    else:
        import csv

        path = folder / "results.csv"
        tmp = path.with_suffix(".csv.tmp")
        with open(tmp, "w", newline="", encoding="utf-8") as fh:
            w = csv.writer(fh)
            w.writerow(cols)
            for r in rows:
                w.writerow(["" if r[c] is None else _csv_cell(r[c]) for c in cols])
    os.replace(tmp, path)
    return path


def _csv_cell(value: Any) -> str:
    if isinstance(value, bool):
        return "true" if value else "false"
    if isinstance(value, float):
        return repr(value)
    return str(value)


def read_table(folder: Path) -> list[Row]:
    """The result table written by ``write_table`` (Parquet preferred), as rows."""
    parquet = folder / "results.parquet"
    if parquet.exists():
        pq: Any = importlib.import_module("pyarrow.parquet")
        out: list[Row] = pq.read_table(parquet).to_pylist()
        return out
    import csv

    rows = []
    with open(folder / "results.csv", newline="", encoding="utf-8") as fh:
        for raw in csv.DictReader(fh):
            row: Row = {}
            for c, text in raw.items():
                kind = _column_type(c)
                if kind == "str":
                    row[c] = text
                elif text == "":
                    row[c] = None
                elif kind == "int":
                    row[c] = int(text)
                elif kind == "bool":
                    row[c] = text == "true"
                else:
                    row[c] = float(text)
            rows.append(row)
    return rows
