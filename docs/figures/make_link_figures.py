"""Figures and numbers of docs/link.md (the closed loop through a faulty link).

    python docs/figures/make_link_figures.py            # all figures + link_results.json
    python docs/figures/make_link_figures.py --udp      # also the real-socket runs

Every run is the in-process loop through the simulated network (``mavctl.run.netloop``,
deterministic, seeded) unless it says UDP. Writes PNGs and ``link_results.json`` next to
this script.
"""

from __future__ import annotations

import argparse
import asyncio
import json
import math
import sys
from dataclasses import replace
from pathlib import Path
from typing import Any

import matplotlib

matplotlib.use("Agg")
import matplotlib.pyplot as plt
import numpy as np

from mavctl.link.faults import TO_BRIDGE, TO_VEHICLE, DirectionFaults, LinkFaults
from mavctl.run.netloop import NetLoopResult, SimulationStalled, run_simulated
from mavctl.run.runner import RunSpec, make_session, run_metrics, trace_arrays
from mavctl.study.paper import SETTLE_TARGET_S as LIMIT_S
from sitl_plant.scenario import load_scenario

HERE = Path(__file__).resolve().parent
AXES = ("roll", "pitch", "yaw")
OUTAGE = (1.5, 3.5)
SEEDS = range(10)


def spec(
    timing: str = "realtime", controller: str = "aqcsm", compensation: str = "auto"
) -> RunSpec:
    return RunSpec(
        load_scenario("paper-nominal"),
        controller=controller,
        timing=timing,
        latency_compensation=compensation,
    )


def settle(r: NetLoopResult) -> dict[str, float | None]:
    return {a: r.metrics["axes"][a]["settling_time_s"] for a in AXES}


def _settle_or_none(sp: RunSpec, faults: LinkFaults) -> dict[str, float | None]:
    """Settling times, or all None when the run never got flying (the handshake kept
    failing: each configuration round needs four datagrams through)."""
    try:
        return settle(run_simulated(sp, faults))
    except SimulationStalled:
        return dict.fromkeys(AXES)


def all_settle(times: dict[str, float | None]) -> bool:
    return all(t is not None and t <= LIMIT_S for t in times.values())


def sweep(
    base: DirectionFaults,
    losses: list[float],
    controller: str = "aqcsm",
    compensation: str = "auto",
) -> list[dict[str, Any]]:
    rows = []
    for loss in losses:
        f = DirectionFaults(**{**_as_dict(base), "loss": loss})
        sp = spec(controller=controller, compensation=compensation)
        runs = [_settle_or_none(sp, LinkFaults.both(f, s)) for s in SEEDS]
        ok = sum(all_settle(t) for t in runs)
        worst = {
            a: (max(t[a] for t in runs) if all(t[a] is not None for t in runs) else None)
            for a in AXES
        }
        rows.append({"loss": loss, "settled_runs": ok, "runs": len(runs), "worst_settle_s": worst})
        print(f"  loss {loss:.2f}: {ok}/{len(runs)} settle every axis <= {LIMIT_S} s; {worst}")
    return rows


def _as_dict(f: DirectionFaults) -> dict[str, Any]:
    return {k: getattr(f, k) for k in f.__slots__}  # type: ignore[attr-defined]


def largest_settling_loss(rows: list[dict[str, Any]]) -> float | None:
    best = None
    for row in rows:
        if row["settled_runs"] == row["runs"]:
            best = row["loss"]
        else:
            break
    return best


def fig_sweep(
    clean: list[dict[str, Any]],
    jittery: list[dict[str, Any]],
    label: str,
    bare: list[dict[str, Any]],
) -> None:
    fig, axs = plt.subplots(1, 3, figsize=(9, 3), sharey=True)
    for ax, name in zip(axs, AXES, strict=True):
        for rows, style, text in (
            (clean, "o-", "loss only"),
            (jittery, "s--", label),
            (bare, "x:", label + ", no latency compensation"),
        ):
            x = [r["loss"] * 100 for r in rows]
            y = [
                r["worst_settle_s"][name] if r["worst_settle_s"][name] is not None else np.nan
                for r in rows
            ]
            ax.plot(x, y, style, ms=3, label=text)
        ax.axhline(LIMIT_S, color="k", lw=0.8, ls=":")
        ax.set_title(name)
        ax.set_xlabel("independent loss, % (both ways)")
    axs[0].set_ylabel("worst settling time of 10 seeds, s")
    axs[0].legend(fontsize=7)
    fig.suptitle("paper-nominal, AQCSM, realtime 1 kHz (missing point: did not settle)", fontsize=9)
    fig.tight_layout()
    fig.savefig(HERE / "link_settling_vs_loss.png", dpi=80)
    plt.close(fig)


class _NoResume:
    """A controller with its resume rule switched off (the counterfactual)."""

    def __init__(self, inner: Any) -> None:
        self.inner = inner
        self.name = inner.name
        self.smooth_torque = inner.smooth_torque

    def reset(self) -> None:
        self.inner.reset()

    def resume(self) -> None:
        pass

    def update(self, *args: Any) -> Any:
        return self.inner.update(*args)

    def trace_row(self) -> Any:
        return self.inner.trace_row()

    @property
    def diagnostics(self) -> Any:
        return self.inner.diagnostics


def outage_runs() -> dict[str, Any]:
    faults = LinkFaults(to_bridge=DirectionFaults(outages=(OUTAGE,)))
    out: dict[str, Any] = {}
    fig, axs = plt.subplots(2, 2, figsize=(9, 5), sharex=True)
    for col, controller in enumerate(("aqcsm", "pid")):
        r = run_simulated(spec(controller=controller), faults)
        # the counterfactual: no resume rule, and for AQCSM no integration-step bound
        # either (decision 10; it alone would stop most of the kick)
        sp = spec(controller=controller)
        if controller == "aqcsm":
            sp = replace(sp, controller_options={"max_step_periods": math.inf})
        s = make_session(sp)
        s.control.controller = _NoResume(s.control.controller)
        bare = run_simulated(sp, faults, session=s)
        s2 = make_session(spec(controller=controller))
        s2.control.controller = _NoResume(s2.control.controller)
        rule_off = run_simulated(spec(controller=controller), faults, session=s2)
        for res, style, text in ((r, "-", "resume rule"), (bare, ":", "without it")):
            a = _with_gaps(trace_arrays(res.session.trace))
            axs[0, col].plot(
                a["time_s"], np.degrees(a["angle_rad"][:, 0]), style, lw=1, label=f"roll, {text}"
            )
            axs[1, col].plot(
                a["time_s"], a["torque_nm"][:, 0], style, lw=1, label=f"roll torque, {text}"
            )
        a = trace_arrays(r.session.trace)
        t = a["time_s"]
        first = int(np.argmax(t > OUTAGE[1] - 0.1))
        pre_peak = np.abs(a["torque_nm"][:first]).max(axis=0)
        after = np.abs(a["torque_nm"][first])
        b = trace_arrays(bare.session.trace)
        first_b = int(np.argmax(b["time_s"] > OUTAGE[1] - 0.1))
        out[controller] = {
            "bridge_events": r.session.stats.events,
            "stale_events": r.session.stats.stale_events,
            "resumes": r.session.stats.resumes,
            "gap_s": r.session.stats.longest_gap_s,
            "vehicle_failsafe_events": r.vehicle.stats.failsafe_events,
            "vehicle_levelling_s": r.vehicle.link.failsafe_seconds,
            "vehicle_said": [m for m in r.session.stats.statustexts if "failsafe" in m],
            "attitude_at_resume_deg": np.degrees(a["angle_rad"][first]).round(3).tolist(),
            "pre_outage_peak_torque_nm": pre_peak.round(4).tolist(),
            "first_torque_after_nm": after.round(4).tolist(),
            "first_torque_after_without_rule_nm": np.abs(b["torque_nm"][first_b]).round(4).tolist(),
            "first_torque_after_without_rule_with_step_bound_nm": np.abs(
                trace_arrays(rule_off.session.trace)["torque_nm"][first_b]
            )
            .round(4)
            .tolist(),
            "settling_s": settle(r),
        }
        for ax in axs[:, col]:
            ax.axvspan(*OUTAGE, color="0.85", label="telemetry outage")
        axs[0, col].set_title(f"{controller}: 2 s telemetry outage (realtime 1 kHz)", fontsize=9)
        axs[1, col].set_xlabel("scenario time, s")
    axs[0, 0].set_ylim(-25.0, 25.0)  # the run without the rule leaves the frame (clipped)
    axs[0, 0].set_ylabel("roll, deg")
    axs[1, 0].set_ylabel("roll torque, N·m")
    for ax in axs.flat:
        ax.legend(fontsize=6, loc="lower right")
    fig.tight_layout()
    fig.savefig(HERE / "link_outage.png", dpi=80)
    plt.close(fig)
    return out


def _with_gaps(a: dict[str, np.ndarray]) -> dict[str, np.ndarray]:
    """NaN rows where samples are missing, so that lines break across the outage."""
    t = a["time_s"]
    gaps = np.flatnonzero(np.diff(t) > 0.05) + 1
    return {
        "time_s": np.insert(t, gaps, np.nan),
        "angle_rad": np.insert(a["angle_rad"], gaps, np.nan, axis=0),
        "torque_nm": np.insert(a["torque_nm"], gaps, np.nan, axis=0),
    }


def lockstep_runs() -> dict[str, Any]:
    rows = []
    for loss in (0.0, 0.01, 0.05, 0.1, 0.2, 0.3):
        r = run_simulated(
            spec("lockstep"), LinkFaults.both(DirectionFaults(loss=loss), 1), max_sim_s=1e4
        )
        rows.append(
            {
                "loss": loss,
                "steps": r.metrics["steps"],
                "telemetry_resends": r.vehicle.link.telemetry_resends,
                "commands_resent": r.session.stats.commands_resent,
                "lost": r.faults[TO_VEHICLE]["lost_random"] + r.faults[TO_BRIDGE]["lost_random"],
                "simulated_s": r.sim_s,
                "settling_s": settle(r),
            }
        )
        print(f"  lockstep loss {loss}: {rows[-1]}")
    fig, ax = plt.subplots(figsize=(5, 3))
    x = [r["loss"] * 100 for r in rows]
    ax.plot(x, [r["telemetry_resends"] for r in rows], "o-", label="vehicle: telemetry resent")
    ax.plot(x, [r["commands_resent"] for r in rows], "s--", label="bridge: answer repeated")
    ax.set_xlabel("independent loss, % (both ways)")
    ax.set_ylabel("count in a 5 s run (5000 steps)")
    ax.set_title("lockstep: lost datagrams recovered, no deadlock", fontsize=9)
    ax.legend(fontsize=7)
    fig.tight_layout()
    fig.savefig(HERE / "link_lockstep_resends.png", dpi=80)
    plt.close(fig)
    return {"rows": rows}


def delay_margin(compensation: str = "auto") -> list[dict[str, Any]]:
    """The 10 % loss + 5 ms jitter + 1 % duplication case with a fixed extra one-way delay
    in both directions: how much the real link may add before seeds stop settling."""
    rows = []
    for extra_ms in (0.0, 0.05, 0.1, 0.2, 0.3, 0.4, 0.6, 1.0, 2.0):
        f = DirectionFaults(loss=0.1, jitter_ms=5.0, duplicate=0.01, delay_ms=extra_ms)
        runs = [
            _settle_or_none(spec(compensation=compensation), LinkFaults.both(f, s)) for s in SEEDS
        ]
        rows.append(
            {
                "extra_delay_ms": extra_ms,
                "settled_runs": sum(all_settle(t) for t in runs),
                "runs": len(runs),
            }
        )
        print(f"  extra delay {extra_ms} ms: {rows[-1]}")
    return rows


def jitter_only(compensation: str = "auto") -> list[dict[str, Any]]:
    rows = []
    for j in (0.0, 0.5, 1.0, 2.0, 3.0, 4.0, 5.0, 8.0, 10.0):
        sp = spec(compensation=compensation)
        runs = [
            _settle_or_none(sp, LinkFaults.both(DirectionFaults(jitter_ms=j), s)) for s in SEEDS
        ]
        rows.append(
            {"jitter_ms": j, "settled_runs": sum(all_settle(t) for t in runs), "runs": len(runs)}
        )
        print(f"  jitter {j} ms: {rows[-1]}")
    return rows


def udp_runs() -> dict[str, Any]:
    from mavctl.run.sitl import run_sitl

    out: dict[str, Any] = {}
    cases = {
        "realtime_clean": ("realtime", {}),
        "realtime_10loss_5jitter_1dup": (
            "realtime",
            {"loss": 0.1, "jitter_ms": 5.0, "duplicate": 0.01},
        ),
        "lockstep_5loss": ("lockstep", {"loss": 0.05}),
    }
    for name, (timing, faults) in cases.items():
        sp = spec(timing)
        session = make_session(sp)
        f = LinkFaults.both(DirectionFaults(**faults), 1)
        flags: list[str] = []
        for k, v in faults.items():
            flags += ["--" + k.replace("_", "-"), str(v)]
        result = asyncio.run(
            run_sitl(
                sp,
                session=session,
                plant_args=flags,
                faults=f.injector(TO_VEHICLE) if f.active else None,
            )
        )
        m = run_metrics(sp, session, result.wall_s)
        plant = [line for line in result.plant_stderr.splitlines() if "link" in line]
        out[name] = {
            "settling_s": {a: m["axes"][a]["settling_time_s"] for a in AXES},
            "steps": m["steps"],
            "commands_resent": session.stats.commands_resent,
            "samples_skipped": session.stats.stale_samples_skipped,
            "plant": plant[-1] if plant else "",
        }
        print(f"  UDP {name}: {out[name]}")
    return out


def main(argv: list[str] | None = None) -> int:
    p = argparse.ArgumentParser()
    p.add_argument("--udp", action="store_true", help="also fly the real-socket cases")
    args = p.parse_args(argv)
    out = HERE / "link_results.json"
    results: dict[str, Any] = json.loads(out.read_text()) if out.exists() else {}
    print("outage")
    results["outage"] = outage_runs()
    print("lockstep")
    results["lockstep"] = lockstep_runs()
    print("realtime sweeps")
    losses = [0.0, 0.05, 0.1, 0.2, 0.3, 0.4, 0.5, 0.6, 0.7]
    clean = sweep(DirectionFaults(), losses)
    jittery = DirectionFaults(jitter_ms=5.0, duplicate=0.01)
    mixed = sweep(jittery, [0.0, 0.05, 0.1, 0.2, 0.3, 0.4])
    small_jitter = sweep(DirectionFaults(jitter_ms=1.0, duplicate=0.01), [0.0, 0.05, 0.1, 0.2, 0.3])
    results["realtime"] = {
        "loss_only": clean,
        "with_5ms_jitter_1pct_dup": mixed,
        "with_1ms_jitter_1pct_dup": small_jitter,
        "largest_settling_loss": {
            "loss_only": largest_settling_loss(clean),
            "with_5ms_jitter_1pct_dup": largest_settling_loss(mixed),
            "with_1ms_jitter_1pct_dup": largest_settling_loss(small_jitter),
        },
    }
    results["realtime"]["jitter_only"] = jitter_only()
    pid = sweep(DirectionFaults(jitter_ms=5.0, duplicate=0.01), [0.1], controller="pid")
    results["realtime"]["pid_10loss_5jitter_1dup"] = pid
    results["realtime"]["delay_margin_10loss_5jitter_1dup"] = delay_margin()
    print("realtime, latency compensation off")
    bare = sweep(jittery, [0.0, 0.05, 0.1, 0.2, 0.3, 0.4], compensation="off")
    results["realtime_uncompensated"] = {
        "with_5ms_jitter_1pct_dup": bare,
        "largest_settling_loss": {"with_5ms_jitter_1pct_dup": largest_settling_loss(bare)},
        "jitter_only": jitter_only("off"),
        "delay_margin_10loss_5jitter_1dup": delay_margin("off"),
    }
    fig_sweep(clean, mixed, "+ 5 ms jitter, 1 % dup", bare)
    if args.udp:
        print("UDP")
        results["udp"] = udp_runs()
    out.write_text(json.dumps(results, indent=1, default=_json) + "\n")
    return 0


def _json(x: Any) -> Any:
    if isinstance(x, float) and not math.isfinite(x):
        return None
    if isinstance(x, np.generic):
        return x.item()
    return str(x)


if __name__ == "__main__":
    sys.exit(main())
