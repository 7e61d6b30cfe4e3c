"""``mavctl log``: inspect flight logs (DataFlash .BIN and MAVLink .tlog).

Subcommands: ``info FILE``, ``manoeuvres FILE``, ``export FILE --to csv|mcap --out DIR``.
Bad input gives one line on stderr and exit code 2.
"""

from __future__ import annotations

import argparse
import csv
import importlib.util
import json
import sys
from collections import Counter
from pathlib import Path
from typing import Any, TextIO

import numpy as np

from tools.anomalies import find_anomalies
from tools.attitude_view import NoAttitudeError, attitude_view
from tools.logtypes import FlightLog, LogError, MessageTable, read_log
from tools.manoeuvres import AXES, DEFAULT_MIN_DEG, Axis, airborne_evidence, find_manoeuvres

EXIT_OK = 0
EXIT_BAD_INPUT = 2


class _Parser(argparse.ArgumentParser):
    def error(self, message: str) -> Any:  # one line, exit 2 (argparse's own code)
        self.exit(EXIT_BAD_INPUT, f"{self.prog}: error: {message}\n")


def _parser() -> argparse.ArgumentParser:
    p = _Parser(
        prog="mavctl log",
        description="Read ArduPilot DataFlash (.BIN) and MAVLink telemetry (.tlog) logs: "
        "summary, airborne attitude manoeuvres with their logged response, export.",
        epilog="Damaged logs are read as far as possible; what could not be decoded is "
        "listed under 'damage' by 'info'. Exit code 2 means the input could not be used.",
    )
    sub = p.add_subparsers(dest="command", required=True, parser_class=_Parser)
    info = sub.add_parser("info", help="firmware, frame, duration, messages, modes, arming")
    info.add_argument("file", type=Path, help="a .BIN or .tlog file")
    man = sub.add_parser(
        "manoeuvres",
        help="airborne manoeuvres (armed and flying) with time to 90 %%, overshoot, IAE",
    )
    man.add_argument("file", type=Path)
    man.add_argument("--axis", choices=AXES, action="append", help="repeatable; default all")
    man.add_argument("--min-deg", type=float, default=DEFAULT_MIN_DEG, help="default 20")
    man.add_argument("--json", action="store_true", help="print a JSON list")
    exp = sub.add_parser("export", help="write one file per message type")
    exp.add_argument("file", type=Path)
    exp.add_argument("--to", choices=("csv", "mcap"), default="csv")
    exp.add_argument("--out", type=Path, required=True, help="output directory")
    return p


def main(argv: list[str] | None = None) -> int:
    args = _parser().parse_args(argv)
    try:
        log = read_log(args.file)
        if args.command == "info":
            _info(log, sys.stdout)
        elif args.command == "manoeuvres":
            axes: tuple[Axis, ...] = tuple(args.axis) if args.axis else AXES
            _manoeuvres(log, axes, args.min_deg, args.json, sys.stdout)
        else:
            _export(log, args.to, args.out)
    except LogError as exc:
        print(f"mavctl log: {exc}", file=sys.stderr)
        return EXIT_BAD_INPUT
    except KeyError as exc:
        print(f"mavctl log: {args.file}: no attitude data ({exc.args[0]})", file=sys.stderr)
        return EXIT_BAD_INPUT
    except BrokenPipeError:
        raise  # the reader of stdout went away (`| head`): mavctl's entry point ends quietly
    except OSError as exc:
        print(f"mavctl log: {exc.strerror or exc}: {exc.filename or ''}", file=sys.stderr)
        return EXIT_BAD_INPUT
    return EXIT_OK


def _info(log: FlightLog, out: TextIO) -> None:
    t0, t1 = log.time_range_s
    duration = t1 - t0
    out.write(f"file:      {log.path} ({log.kind}, {log.size_bytes} bytes)\n")
    out.write(f"firmware:  {log.firmware or 'unknown'}\n")
    out.write(f"board:     {log.board or 'unknown'}\n")
    out.write(f"frame:     {log.frame or 'unknown'}\n")
    out.write(f"duration:  {duration:.1f} s (log time {t0:.3f} to {t1:.3f} s)\n")
    out.write(f"messages:  {log.message_count} in {len(log.messages)} types\n")
    for name in sorted(log.messages):
        n = len(log.messages[name])
        rate = n / duration if duration > 0 else float("nan")
        out.write(f"  {name:<24} {n:>8} {rate:9.2f} Hz\n")
    out.write(f"parameters: {len(log.params)}\n")
    out.write("modes (s after log start):\n")
    for m in log.modes:
        out.write(f"  {m.time_s - t0:10.2f} s  {m.name}\n")
    out.write("arming (s after log start):\n")
    for a in log.arming:
        out.write(f"  {a.time_s - t0:10.2f} s  {'ARMED' if a.armed else 'DISARMED'}\n")
    out.write(f"damage:    {len(log.damage)} regions, {log.bytes_damaged} bytes skipped\n")
    kinds = Counter(d.kind for d in log.damage)
    for kind, count in sorted(kinds.items()):
        first = next(d for d in log.damage if d.kind == kind)
        out.write(f"  {kind:<16} {count:>5}  first at offset {first.offset}: {first.detail}\n")
    try:
        view = attitude_view(log)
    except NoAttitudeError as exc:
        out.write(f"attitude:  none ({exc})\n")
        return
    out.write(
        f"attitude:  {view.attitude_source} at {view.attitude_rate_hz:.1f} Hz; airborne from "
        f"{airborne_evidence(view)}\n"
    )
    anomalies = find_anomalies(view)
    out.write(f"anomalies: {len(anomalies)}\n")
    for anomaly in anomalies:
        out.write(
            f"  {anomaly.start_s - view.t0_s:10.2f} s to {anomaly.end_s - view.t0_s:8.2f} s  "
            f"{anomaly.kind:<21} {anomaly.detail}\n"
        )


def _manoeuvres(
    log: FlightLog, axes: tuple[Axis, ...], min_deg: float, as_json: bool, out: TextIO
) -> None:
    view = attitude_view(log)
    anomalies = find_anomalies(view)
    found = find_manoeuvres(view, axes=axes, min_deg=min_deg, anomalies=anomalies)
    if as_json:
        json.dump([{"number": i, **m.to_dict()} for i, m in enumerate(found, 1)], out, indent=2)
        out.write("\n")
        return
    out.write(
        f"{'#':>3} {'axis':<5} {'start s':>8} {'end s':>8} {'deg':>7} {'peak deg/s':>10} "
        f"{'mode':<10} {'t90 s':>6} {'overshoot %':>11} {'settle s':>8} {'IAE deg·s':>9} note\n"
    )
    for i, m in enumerate(found, 1):
        t90 = "-" if m.time_to_90pct_s is None else f"{m.time_to_90pct_s:.2f}"
        over = "-" if m.overshoot_pct is None else f"{m.overshoot_pct:.1f}"
        settle = "-" if m.settling_time_s is None else f"{m.settling_time_s:.2f}"
        note = f"cut by {m.ended_by}" if m.ended_by else ("" if m.settled else "not settled (cap)")
        out.write(
            f"{i:>3} {m.axis:<5} {m.start_rel_s:8.2f} {m.end_rel_s:8.2f} {m.magnitude_deg:+7.1f} "
            f"{m.peak_demanded_rate_deg_s:10.1f} {m.mode:<10} {t90:>6} {over:>11} {settle:>8} "
            f"{m.tracking_iae_deg_s:9.1f} {note}\n"
        )
    out.write(
        f"{len(found)} manoeuvres (times relative to the first attitude sample; airborne from "
        f"{airborne_evidence(view)}; # is the number `mavctl compare --manoeuvre` takes)\n"
    )
    for a in anomalies:
        out.write(
            f"anomaly {a.kind} from {a.start_s - view.t0_s:.2f} s to {a.end_s - view.t0_s:.2f} s:"
            f" {a.detail}\n"
        )


def _cells(values: np.ndarray[Any, Any]) -> list[Any]:
    """A column as CSV cells: float32 values in their shortest float32 form (1235.4, not
    1235.4000244140625); everything else as Python gives it."""
    if values.dtype == np.float32:
        return [float(np.format_float_positional(v, unique=True, trim="-")) for v in values]
    return list(values.tolist())


def _flat_columns(table: MessageTable) -> dict[str, list[Any]]:
    # times to the microsecond: the resolution of every log clock mavctl reads
    cols: dict[str, list[Any]] = {"time_s": [round(t, 6) for t in table.time_s.tolist()]}
    for name, values in table.columns.items():
        if values.ndim == 1:
            cols[name] = _cells(values)
        else:
            for j in range(values.shape[1]):
                cols[f"{name}[{j}]"] = _cells(values[:, j])
    return cols


# DataFlash format characters whose values the readers scale (centi-units, 1e-7 degrees):
# their MULT is already applied to the numbers exported
_SCALED_FORMATS = frozenset("cCeEL")


def _pairs(table: MessageTable, key: str, value: str) -> dict[Any, Any]:
    return dict(zip(table[key].tolist(), table[value].tolist(), strict=True))


def column_units(log: FlightLog) -> dict[str, dict[str, str]]:
    """Message -> column -> unit, from what the log says of itself: DataFlash FMTU/UNIT/MULT
    records (ArduPilot 3.6 and later), MAVLink's message definitions for a tlog. A unit
    with a multiplier other than 1 is written "1e-06 s" (the value times it is in s)."""
    if log.kind == "tlog":
        from mavctl.link.codec import field_units

        return {name: field_units(name) for name in log.messages}
    try:
        return _dataflash_units(log)
    except (KeyError, ValueError, TypeError, IndexError):
        return {}  # FMTU/UNIT/MULT records damaged: units unknown, the numbers still export


def _dataflash_units(log: FlightLog) -> dict[str, dict[str, str]]:
    fmt, fmtu, unit = (log.messages.get(n) for n in ("FMT", "FMTU", "UNIT"))
    if fmt is None or fmtu is None or unit is None:
        return {}
    labels = _pairs(unit, "Id", "Label")
    mult = log.messages.get("MULT")
    mults = _pairs(mult, "Id", "Mult") if mult is not None else {}
    names = _pairs(fmt, "Type", "Name")
    columns = _pairs(fmt, "Type", "Columns")
    formats = _pairs(fmt, "Type", "Format")
    mult_ids = fmtu["MultIds"].tolist() if "MultIds" in fmtu else [""] * len(fmtu)
    out: dict[str, dict[str, str]] = {}
    for ftype, unit_ids, mids in zip(
        fmtu["FmtType"].tolist(), fmtu["UnitIds"].tolist(), mult_ids, strict=True
    ):
        if ftype not in names:
            continue
        units: dict[str, str] = {}
        for j, col in enumerate(str(columns[ftype]).split(",")[: len(unit_ids)]):
            label = str(labels.get(ord(unit_ids[j]), ""))
            if not label or unit_ids[j] == "-":
                continue
            m = float(mults.get(ord(mids[j]), 1.0)) if j < len(mids) else 1.0
            fmt_chars = str(formats.get(ftype, ""))
            if j < len(fmt_chars) and fmt_chars[j] in _SCALED_FORMATS:
                m = 1.0  # the reader already applied the format's scale (as pymavlink does)
            units[col] = label if m in (0.0, 1.0) else f"{m:g} {label}"
        out[str(names[ftype])] = units
    return out


def _export(log: FlightLog, to: str, out_dir: Path) -> None:
    if to == "mcap":
        if importlib.util.find_spec("mcap") is None:
            raise LogError("--to mcap needs the 'mcap' package (pip install 'mavctl[logs]')")
        _export_mcap(log, out_dir)
        return
    out_dir.mkdir(parents=True, exist_ok=True)
    units = column_units(log)
    for name, table in sorted(log.messages.items()):
        cols = _flat_columns(table)
        known = units.get(name, {})
        # row 2: the unit of each column ("" where the log does not say); skip it when
        # reading the numbers (pandas: skiprows=[1])
        unit_row = ["s" if c == "time_s" else known.get(c.split("[")[0], "") for c in cols]
        with (out_dir / f"{_safe(name)}.csv").open("w", newline="") as fh:
            writer = csv.writer(fh)
            writer.writerow(cols)
            writer.writerow(unit_row)
            writer.writerows(zip(*cols.values(), strict=True))
    print(f"wrote {len(log.messages)} csv files to {out_dir}")


def _safe(name: str) -> str:
    return "".join(c if c.isalnum() or c in "_-" else "_" for c in name)


def _json_type(values: np.ndarray[Any, Any]) -> dict[str, Any]:
    kind = values.dtype.kind
    base = {"f": "number", "i": "integer", "u": "integer", "U": "string", "S": "string"}.get(
        kind, "string"
    )
    if values.ndim > 1:
        return {"type": "array", "items": {"type": base}}
    return {"type": base}


def _export_mcap(log: FlightLog, out_dir: Path) -> None:
    from mcap.writer import Writer

    out_dir.mkdir(parents=True, exist_ok=True)
    path = out_dir / (Path(log.path).stem + ".mcap")
    with path.open("wb") as fh:
        writer = Writer(fh)
        writer.start(profile="", library="mavctl")
        for name, table in sorted(log.messages.items()):
            props = {"time_s": {"type": "number"}}
            props.update({c: _json_type(v) for c, v in table.columns.items()})
            schema = {"type": "object", "title": name, "properties": props}
            schema_id = writer.register_schema(
                name=name, encoding="jsonschema", data=json.dumps(schema).encode()
            )
            channel_id = writer.register_channel(
                topic=f"/{name}", message_encoding="json", schema_id=schema_id
            )
            lists = {c: v.tolist() for c, v in table.columns.items()}
            for i, t in enumerate(table.time_s.tolist()):
                stamp_ns = int(t * 1e9) if np.isfinite(t) else 0
                row = {"time_s": t, **{c: col[i] for c, col in lists.items()}}
                writer.add_message(
                    channel_id=channel_id,
                    log_time=stamp_ns,
                    publish_time=stamp_ns,
                    data=json.dumps(row).encode(),
                )
        writer.finish()  # type: ignore[no-untyped-call]
    print(f"wrote {path}")
