"""Controllers by name (the names the CLI, scenarios and reports use)."""

from __future__ import annotations

from collections.abc import Callable, Mapping
from dataclasses import fields, replace
from typing import Any

from mavctl.control.aqcsm import AqcsmController, AqcsmParams
from mavctl.control.base import Controller, ControllerContext
from mavctl.control.smc import SmcController, SmcParams

Factory = Callable[[ControllerContext, Mapping[str, Any]], Controller]


def _with_options(params: Any, options: Mapping[str, Any], owner: str) -> Any:
    names = {f.name for f in fields(params)}
    changes: dict[str, Any] = {}
    for key, value in options.items():
        name = "lambda_" if key == "lambda" else key
        if name not in names:
            raise ValueError(f"unknown {owner} option {key!r}; known: {sorted(names)}")
        current = getattr(params, name)
        if isinstance(current, tuple) and not isinstance(value, (list, tuple)):
            value = (float(value),) * len(current)
        elif isinstance(current, tuple):
            value = tuple(float(v) for v in value)
        changes[name] = value
    return replace(params, **changes)


def _aqcsm(variant: str) -> Factory:
    def make(context: ControllerContext, options: Mapping[str, Any]) -> Controller:
        params = _with_options(AqcsmParams(variant=variant), options, "aqcsm")
        return AqcsmController(context, params)

    return make


def _smc(variant: str) -> Factory:
    def make(context: ControllerContext, options: Mapping[str, Any]) -> Controller:
        return SmcController(context, _with_options(SmcParams(variant=variant), options, "smc"))

    return make


def _pid(context: ControllerContext, options: Mapping[str, Any]) -> Controller:
    from mavctl.control.pid import PidController, PidGains

    # Options are ArduCopter parameter names (ATC_RAT_YAW_P=0.6, ...), as in a log's PARM.
    gains = PidGains.from_params({k: float(v) for k, v in options.items()}) if options else None
    return PidController(context, gains)


REGISTRY: dict[str, tuple[Factory, str]] = {
    "aqcsm": (_aqcsm("integral"), "AQCSM applied to the torque derivative (default variant)"),
    "aqcsm-tde": (_aqcsm("tde"), "AQCSM, algebraic loop solved with a time-delay estimate"),
    "aqcsm-integral": (_aqcsm("integral"), "AQCSM applied to the torque derivative"),
    "aqcsm-direct": (_aqcsm("direct"), "AQCSM as printed (finite-difference sigma-dot)"),
    "smc": (_smc("sign"), "first-order SMC, sign"),
    "smc-bl": (_smc("boundary"), "first-order SMC, boundary layer"),
    "pid": (_pid, "ArduCopter-style angle P + rate PID, real Solo gains"),
}


def controller_names() -> list[str]:
    return list(REGISTRY)


def make_controller(
    name: str, context: ControllerContext, options: Mapping[str, Any] | None = None
) -> Controller:
    try:
        factory, _ = REGISTRY[name]
    except KeyError:
        raise ValueError(
            f"unknown controller {name!r}; choose one of {', '.join(REGISTRY)}"
        ) from None
    return factory(context, options or {})
