"""Benchmarks (``python -m bench``, ``python -m bench.NAME``): never timed tests.

Every benchmark is an entry point: importing this package installs the compiled hot path
(``mavctl accel``) when one is built for these sources, before a benchmark module imports a
hot module, so the figures are those of what ``mavctl`` itself would run.
"""

from mavctl import accel as _accel

_accel.install()
