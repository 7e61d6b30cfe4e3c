"""Many vehicles at once: the plant, the sensors and every controller as numpy arrays.

``simulate_batch(scenario, controller, params_list)`` flies one lockstep run per entry of
``params_list`` (or per scenario of a list) in one process, stepping all of them together,
and returns the metrics record ``mavctl.run.loop.run_inprocess`` would give for each. The
equations, and their order of floating-point operations, are the scalar path's (including
the float32 rounding of every telemetry and command field on the link), so a batched run
equals the scalar one (tests/test_batch.py; docs/performance.md). Runs that need the
per-message link (link faults, realtime timing) stay on the message path.
"""

from mavctl.batch.engine import BatchUnsupported, simulate_batch, supports

__all__ = ["BatchUnsupported", "simulate_batch", "supports"]
