"""Controller options (``--option KEY=VALUE``): names, types and ranges, checked in one place.

Every controller's options are the fields of its parameter dataclass (``AqcsmParams``,
``SmcParams``) or, for the PID, ArduCopter's parameter names. Each value is checked for its
name, its type and its range before a controller is built, and a wrong one is refused with
one line that names the option and what it accepts::

    aqcsm option epsilon: must be >= 0 (rad/s, one number or [roll, pitch, yaw]), got -1
    pid option ATC_RAT_RLL_PP: unknown; did you mean ATC_RAT_RLL_P? (mavctl controllers ...)

The ranges are the ones the laws need to be defined (a positive surface slope, a
non-negative adaptation band, ...), not tuning advice.
"""

from __future__ import annotations

import difflib
import math
from collections.abc import Mapping
from dataclasses import dataclass, fields, replace
from typing import Any

from mavctl.errors import ConfigError


class OptionError(ConfigError, ValueError):
    """A controller option with an unknown name, a wrong type or a value out of range."""


@dataclass(frozen=True, slots=True)
class Range:
    """An interval of accepted numbers, with its unit for the message."""

    low: float = -math.inf
    high: float = math.inf
    low_open: bool = False  # True: low itself is refused
    high_open: bool = False
    unit: str = ""

    def contains(self, value: float) -> bool:
        if math.isnan(value):
            return False
        above = value > self.low if self.low_open else value >= self.low
        below = value < self.high if self.high_open else value <= self.high
        return above and below

    def describe(self) -> str:
        parts = []
        if self.low != -math.inf:
            parts.append(f"{'>' if self.low_open else '>='} {_number(self.low)}")
        if self.high != math.inf:
            parts.append(f"{'<' if self.high_open else '<='} {_number(self.high)}")
        text = " and ".join(parts) if parts else "a finite number"
        if self.low != -math.inf and self.high == math.inf and not self.high_open:
            text += " (inf allowed)"
        return text


POSITIVE = Range(0.0, math.inf, low_open=True, high_open=True)
NON_NEGATIVE = Range(0.0, math.inf, high_open=True)


def _number(value: float) -> str:
    return f"{value:g}"


# Ranges of the AQCSM and SMC parameters (units as in their dataclasses). A field that is
# not listed here is accepted as any finite number of its type.
FIELD_RANGES: dict[str, Range] = {
    "lambda_": Range(0.0, math.inf, low_open=True, high_open=True, unit="1/s"),
    "epsilon": Range(0.0, math.inf, high_open=True, unit="rad/s"),
    "alpha0": Range(0.0, math.inf, low_open=True, high_open=True, unit="N·m or N·m/s"),
    "omega_bar": Range(0.0, math.inf, low_open=True, high_open=True),
    "alpha_min": Range(0.0, math.inf, low_open=True, high_open=True, unit="N·m or N·m/s"),
    "eta": Range(0.0, math.inf, high_open=True, unit="per second"),
    "alpha_max": Range(0.0, math.inf, low_open=True, high_open=True, unit="N·m or N·m/s"),
    "beta": Range(0.0, math.inf, low_open=True, high_open=True),
    "max_step_periods": Range(1.0, math.inf, unit="control periods"),
    # aqcsm-tde: b̄ = b_bar_scale / I_ii (stability needs eig(I_true⁻¹ I0) / s in (0, 2))
    "b_bar_scale": Range(0.0, math.inf, low_open=True, high_open=True, unit="× 1/I_ii"),
    "gain_nm": Range(0.0, math.inf, low_open=True, high_open=True, unit="N·m"),
    "boundary_layer": Range(0.0, math.inf, low_open=True, high_open=True, unit="rad/s"),
}

# The string-valued fields and the words they take.
FIELD_CHOICES: dict[str, tuple[str, ...]] = {
    "variant": ("integral", "tde", "direct", "sign", "boundary"),
    "kinematics": ("full", "small-angle"),
}

AXES = ("roll", "pitch", "yaw")


@dataclass(frozen=True, slots=True)
class OptionSpec:
    """One option as the CLI shows it: name, kind, range and default."""

    name: str
    kind: str  # "vec3", "number", "bool", "choice"
    accepted: str
    default: str


def _field_name(key: str) -> str:
    return "lambda_" if key == "lambda" else key


def _shown_name(name: str) -> str:
    return "lambda" if name == "lambda_" else name


def _kind(default: Any) -> str:
    if isinstance(default, bool):
        return "bool"
    if isinstance(default, tuple):
        return "vec3"
    if isinstance(default, str):
        return "choice"
    return "number"


def _accepted(name: str, kind: str, variant_choices: tuple[str, ...]) -> str:
    if kind == "bool":
        return "true or false"
    if kind == "choice":
        choices = variant_choices if name == "variant" else FIELD_CHOICES.get(name, ())
        return "one of " + ", ".join(choices)
    rng = FIELD_RANGES.get(name, Range())
    unit = f"{rng.unit}, " if rng.unit else ""
    shape = "one number or [roll, pitch, yaw]" if kind == "vec3" else "one number"
    return f"{rng.describe()} ({unit}{shape})"


def specs_for(params: Any, variant_choices: tuple[str, ...] = ()) -> list[OptionSpec]:
    """The options of a parameter dataclass instance, in field order."""
    out = []
    for f in fields(params):
        default = getattr(params, f.name)
        kind = _kind(default)
        if kind == "vec3":
            shown = "[" + ", ".join(_number(v) for v in default) + "]"
        elif kind == "bool":
            shown = "true" if default else "false"
        else:
            shown = str(default)
        out.append(
            OptionSpec(_shown_name(f.name), kind, _accepted(f.name, kind, variant_choices), shown)
        )
    return out


def _as_number(value: Any) -> float | None:
    if isinstance(value, bool):
        return None
    if isinstance(value, (int, float)):
        return float(value)
    if isinstance(value, str):
        try:
            return float(value)
        except ValueError:
            return None
    return None


def _as_bool(value: Any) -> bool | None:
    if isinstance(value, bool):
        return value
    if isinstance(value, (int, float)) and value in (0, 1):
        return bool(value)
    if isinstance(value, str) and value.lower() in ("true", "false", "yes", "no", "on", "off"):
        return value.lower() in ("true", "yes", "on")
    return None


def _refuse(owner: str, key: str, accepted: str, value: Any) -> OptionError:
    shown = value if isinstance(value, str) else _json_like(value)
    return OptionError(f"{owner} option {key}: must be {accepted}, got {shown}")


def _json_like(value: Any) -> str:
    if isinstance(value, (list, tuple)):
        return "[" + ", ".join(_json_like(v) for v in value) + "]"
    if isinstance(value, bool):
        return "true" if value else "false"
    return str(value)


def _unknown(owner: str, key: str, known: list[str], command: str) -> OptionError:
    close = difflib.get_close_matches(key, known, n=1, cutoff=0.6)
    hint = f"; did you mean {close[0]}?" if close else f"; known: {', '.join(known)}"
    return OptionError(
        f"{owner} option {key}: unknown{hint} (mavctl controllers --options {command})"
    )


def apply_options(
    params: Any,
    options: Mapping[str, Any],
    owner: str,
    *,
    command: str | None = None,
    variant_choices: tuple[str, ...] = (),
) -> Any:
    """``params`` with ``options`` applied, each checked for name, type and range.

    ``owner`` names the controller in messages; ``command`` is the controller name that
    ``mavctl controllers --options`` takes. Cross-field rules (``alpha_min <= alpha0 <=
    alpha_max``) stay in the dataclass's own ``__post_init__``; its ValueError is reworded as
    an OptionError naming the options given.
    """
    by_name = {f.name: f for f in fields(params)}
    known = [_shown_name(n) for n in by_name]
    changes: dict[str, Any] = {}
    for key, value in options.items():
        name = _field_name(key)
        if name not in by_name:
            raise _unknown(owner, key, known, command or owner)
        default = getattr(params, name)
        kind = _kind(default)
        accepted = _accepted(name, kind, variant_choices)
        if kind == "bool":
            flag = _as_bool(value)
            if flag is None:
                raise _refuse(owner, key, accepted, value)
            changes[name] = flag
        elif kind == "choice":
            choices = variant_choices if name == "variant" else FIELD_CHOICES.get(name, ())
            if not isinstance(value, str) or (choices and value not in choices):
                raise _refuse(owner, key, accepted, value)
            changes[name] = value
        else:
            rng = FIELD_RANGES.get(name, Range())
            if kind == "vec3" and isinstance(value, (list, tuple)):
                if len(value) != len(default):
                    raise OptionError(
                        f"{owner} option {key}: takes one number or {len(default)} values "
                        f"[roll, pitch, yaw], got {len(value)} values {_json_like(value)}"
                    )
                numbers = [_as_number(v) for v in value]
            else:
                numbers = [_as_number(value)]
            checked = [n for n in numbers if n is not None and rng.contains(n)]
            if len(checked) != len(numbers):
                raise _refuse(owner, key, accepted, value)
            if kind == "vec3":
                changes[name] = tuple(checked) * (len(default) if len(checked) == 1 else 1)
            else:
                changes[name] = checked[0]
    try:
        return replace(params, **changes)
    except ValueError as exc:
        given = ", ".join(f"{k}={_json_like(v)}" for k, v in options.items())
        raise OptionError(f"{owner} options {given}: {exc}") from None


# ---------------------------------------------------------------------------- the PID


def pid_ranges() -> dict[str, Range]:
    """ArduCopter parameter name -> accepted range, for every name the PID uses."""
    from mavctl.control.pid import PidGains

    out: dict[str, Range] = {}
    for name in PidGains.param_names():
        if name.endswith("_IMAX"):
            out[name] = Range(0.0, 1.0, unit="normalised output")
        elif name == "ATC_RATE_FF_ENAB":
            out[name] = Range(0.0, 1.0, unit="0 or 1")
        elif name == "ATC_INPUT_TC":
            out[name] = Range(0.0, 1.0, unit="s")
        else:
            out[name] = Range(0.0, math.inf, high_open=True)
    return out


def pid_specs() -> list[OptionSpec]:
    from mavctl.control.pid import SOLO_GAINS, PidGains

    ranges = pid_ranges()
    out = []
    units = (("_cdeg_s2", "cdeg/s²"), ("_cdeg_s", "cdeg/s"), ("_deg_s", "deg/s"), ("_hz", "Hz"))
    for name, path in PidGains.param_names().items():
        value: Any = SOLO_GAINS
        for part in path.split("."):
            value = getattr(value, part)
        shown = str(int(value)) if isinstance(value, bool) else _number(float(value))
        rng = ranges[name]
        unit = rng.unit or next((u for suffix, u in units if path.endswith(suffix)), "")
        shown_unit = f" ({unit})" if unit else ""
        out.append(OptionSpec(name, "number", rng.describe() + shown_unit, shown))
    return out


def check_pid_options(options: Mapping[str, Any]) -> dict[str, float]:
    """``{ArduCopter name: value}`` from ``--option`` pairs, each checked.

    Names are ArduCopter's (``ATC_RAT_RLL_P``); lower case is accepted and upper-cased, as
    ground stations do. Parameter sets of the older attitude controller (``RATE_RLL_P``,
    ``STB_RLL_P``) are refused by ``PidGains.from_params`` with their own message.
    """
    from mavctl.control.pid import LEGACY_PARAM_NAMES

    ranges = pid_ranges()
    out: dict[str, float] = {}
    for key, value in options.items():
        name = key.upper()
        if name in LEGACY_PARAM_NAMES:
            raise OptionError(
                f"pid option {key}: a parameter of ArduCopter 3.3 and older; this PID takes "
                "the ATC_* names of ArduCopter 3.4 and later (docs/pid.md)"
            )
        if name not in ranges:
            raise _unknown("pid", key, list(ranges), "pid")
        rng = ranges[name]
        number = _as_bool(value) if name == "ATC_RATE_FF_ENAB" else None
        numeric = float(number) if number is not None else _as_number(value)
        if numeric is None or math.isinf(numeric) or not rng.contains(numeric):
            unit = f" ({rng.unit})" if rng.unit else ""
            raise _refuse("pid", key, rng.describe() + unit, value)
        out[name] = numeric
    return out
