"""The plant constants a comparison flies with: the Solo's defaults, a log's
parameters, a fitted JSON file."""

from __future__ import annotations

import json
import math
from dataclasses import asdict, dataclass, replace
from pathlib import Path
from typing import Any

from mavctl.airframe import SOLO, Airframe, FrameLayout
from sitl_plant.scenario import (
    AIRFRAME_OVERRIDE_KEYS,
)
from tools.compare import CompareError
from tools.legacy_params import modern_params
from tools.logtypes import FlightLog


@dataclass(frozen=True, slots=True)
class PlantConstants:
    """The airframe constants the log does not give, with where each value came from."""

    yaw_torque_per_thrust_m: float
    motor_time_constant_s: float
    motor_max_thrust_n: float
    source: str = "defaults"
    layout: str = "x"
    airframe_name: str = "3DR Solo"

    def overrides(self) -> tuple[tuple[str, float], ...]:
        return tuple((k, float(getattr(self, k))) for k in AIRFRAME_OVERRIDE_KEYS)

    def airframe(self) -> Airframe:
        try:
            return replace(
                SOLO,
                name=self.airframe_name,
                layout=FrameLayout.PLUS if self.layout == "plus" else FrameLayout.X,
                yaw_torque_per_thrust_m=self.yaw_torque_per_thrust_m,
                motor_time_constant_s=self.motor_time_constant_s,
                motor_max_thrust_n=self.motor_max_thrust_n,
            )
        except ValueError as exc:
            raise CompareError(f"bad plant constants: {exc}") from None

    def to_dict(self) -> dict[str, Any]:
        return asdict(self)


def default_constants(log: FlightLog) -> PlantConstants:
    """The project's Solo assumptions; the motor maximum from the log's hover throttle.

    ``MOT_THST_HOVER`` is the hover thrust as a fraction of the maximum (ArduCopter
    linearises thrust with MOT_THST_EXPO), so one motor's maximum is ``m g / (4 hover)``.
    """
    hover = modern_params(log.params)[0].get("MOT_THST_HOVER")
    fmax = SOLO.motor_max_thrust_n
    source = "airframe defaults"
    if hover is not None and 0.05 < hover < 0.95:
        fmax = SOLO.mass_kg * SOLO.gravity_m_s2 / (4.0 * hover)
        source = f"airframe defaults; motor_max_thrust_n from MOT_THST_HOVER {hover:.3f}"
    name = "3DR Solo" if is_solo(log) else f"quad {layout_of(log)} (Solo mass and inertia)"
    return PlantConstants(
        SOLO.yaw_torque_per_thrust_m,
        SOLO.motor_time_constant_s,
        fmax,
        source=source,
        layout=layout_of(log),
        airframe_name=name,
    )


def constants_from_json(path: Path, base: PlantConstants) -> PlantConstants:
    """Constants from a compare.json (its fitted values if any, else the ones it used)."""
    try:
        data = json.loads(path.read_text(encoding="utf-8"))
    except (OSError, UnicodeDecodeError) as exc:
        raise CompareError(f"{path}: cannot read: {exc}") from None
    except json.JSONDecodeError as exc:
        raise CompareError(f"{path}: not JSON: {exc}") from None
    block: Any = None
    if isinstance(data, dict):
        fit = data.get("fit")
        block = fit.get("fitted") if isinstance(fit, dict) else None
        if block is None:
            block = data.get("plant")
    if not isinstance(block, dict):
        raise CompareError(f"{path}: no 'fit.fitted' or 'plant' constants in it")
    values: dict[str, Any] = {}
    for key in AIRFRAME_OVERRIDE_KEYS:
        v = block.get(key, getattr(base, key))
        if isinstance(v, bool) or not isinstance(v, (int, float)) or not math.isfinite(v):
            raise CompareError(f"{path}: {key} must be a number, not {v!r}")
        values[key] = float(v)
    return replace(base, **values, source=f"from {path}")


def layout_of(log: FlightLog) -> str:
    typ = int(log.params.get("FRAME_TYPE", log.params.get("FRAME", 1)))
    return "plus" if typ == 0 else "x"


def airframe_notes(log: FlightLog) -> list[str]:
    """What the plant assumes about this log's airframe; raises for frames it cannot fly."""
    frame = log.frame or ""
    params = log.params
    cls = int(params.get("FRAME_CLASS", 1))
    if cls != 1 or (frame and not frame.upper().startswith("QUAD")):
        raise CompareError(f"{log.path}: frame {frame or cls!r}: the plant flies quadcopters only")
    if is_solo(log):
        return []
    return [
        f"not a Solo log (frame {frame or 'unknown'}): the plant uses the Solo's mass, "
        "inertia and arm length (assumptions); the motor maximum comes from the log's hover "
        "throttle"
    ]


def is_solo(log: FlightLog) -> bool:
    """The log is a 3DR Solo's (board CubeSolo, or Solo/OpenSolo firmware text)."""
    text = " ".join(s for s in (log.board, log.firmware) if s).lower()
    return "solo" in text
