"""The exit status of every mavctl command: one table.

=====  ===================  ==============================================================
code   name                 meaning
=====  ===================  ==============================================================
0      ``OK``               done; a flight judged ``ok`` or ``degraded`` (degraded is said
                            on stderr), or ``failed`` under ``--allow-failed``
1      ``ERROR``            a runtime failure: link lost, I/O error, a peer misbehaved
2      ``USAGE``            bad arguments, configuration, scenario or input file
3      ``FLIGHT_FAILED``    the flight ran and the judge (``mavctl.judge``) said ``failed``
4      ``CONTRACT``         the vehicle's wire contract (``mavctl.link.contract``) is not
                            the bridge's (its torque full scale): the bridge did not fly
70     ``INTERNAL``         a bug in mavctl: the traceback is shown
130    ``INTERRUPTED``      interrupted (Ctrl-C / SIGINT)
=====  ===================  ==============================================================
"""

from __future__ import annotations

from enum import IntEnum


class ExitCode(IntEnum):
    OK = 0
    ERROR = 1
    USAGE = 2
    FLIGHT_FAILED = 3
    CONTRACT = 4
    INTERNAL = 70
    INTERRUPTED = 130


def for_verdict(verdict: str, *, allow_failed: bool = False) -> ExitCode:
    """The exit status of a flight judged ``verdict`` (``ok``, ``degraded``, ``failed``)."""
    if verdict == "failed" and not allow_failed:
        return ExitCode.FLIGHT_FAILED
    return ExitCode.OK
