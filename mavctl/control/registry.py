"""Controllers by name (the names the CLI, scenarios and reports use)."""

from __future__ import annotations

from collections.abc import Callable, Mapping
from typing import Any

from mavctl.control.aqcsm import VARIANTS as AQCSM_VARIANTS
from mavctl.control.aqcsm import AqcsmController, AqcsmParams
from mavctl.control.base import Controller, ControllerContext
from mavctl.control.options import (
    OptionSpec,
    apply_options,
    check_pid_options,
    pid_specs,
    specs_for,
)
from mavctl.control.smc import SmcController, SmcParams

Factory = Callable[[ControllerContext, Mapping[str, Any]], Controller]


def _aqcsm(variant: str) -> Factory:
    def make(context: ControllerContext, options: Mapping[str, Any]) -> Controller:
        params = apply_options(
            AqcsmParams(variant=variant),
            options,
            "aqcsm",
            command=_NAMES[("aqcsm", variant)],
            variant_choices=AQCSM_VARIANTS,
        )
        return AqcsmController(context, params)

    return make


def _smc(variant: str) -> Factory:
    def make(context: ControllerContext, options: Mapping[str, Any]) -> Controller:
        params = apply_options(
            SmcParams(variant=variant),
            options,
            "smc",
            command=_NAMES[("smc", variant)],
            variant_choices=SMC_VARIANTS,
        )
        return SmcController(context, params)

    return make


def _pid(context: ControllerContext, options: Mapping[str, Any]) -> Controller:
    from mavctl.control.pid import PidController, PidGains

    # Options are ArduCopter parameter names (ATC_RAT_YAW_P=0.6, ...), as in a log's PARM.
    gains = PidGains.from_params(check_pid_options(options)) if options else None
    return PidController(context, gains)


_NAMES = {
    ("aqcsm", "integral"): "aqcsm",
    ("aqcsm", "tde"): "aqcsm-tde",
    ("aqcsm", "direct"): "aqcsm-direct",
    ("smc", "sign"): "smc",
    ("smc", "boundary"): "smc-bl",
}
SMC_VARIANTS = ("sign", "boundary")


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


def option_specs(name: str) -> list[OptionSpec]:
    """The options ``name`` takes (``mavctl controllers --options NAME``)."""
    if name not in REGISTRY:
        raise ValueError(f"unknown controller {name!r}; choose one of {', '.join(REGISTRY)}")
    if name == "pid":
        return pid_specs()
    if name.startswith("aqcsm"):
        variant = {v: k for k, v in _NAMES.items()}[name if name != "aqcsm-integral" else "aqcsm"][
            1
        ]
        return specs_for(AqcsmParams(variant=variant), AQCSM_VARIANTS)
    variant = {v: k for k, v in _NAMES.items()}[name][1]
    return specs_for(SmcParams(variant=variant), SMC_VARIANTS)
