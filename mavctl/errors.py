"""The root of the errors a user can cause or meet (as opposed to bugs).

Every command-line entry point catches :class:`MavctlError`, prints one line (``error:
<message>``) and exits with the error's ``exit_code`` (``mavctl.exitcodes``). Any other
exception is a bug: its traceback is shown and the exit status is ``ExitCode.INTERNAL``.

- ``UsageError`` (2): bad arguments.
- ``ConfigError`` (2): a bad configuration, scenario or campaign file.
- ``InputError`` (2): a bad input file (a flight log, a recording).
- ``LinkError`` (1): the link to the vehicle failed (lost, timed out).
- ``PeerError`` (1): the peer (vehicle, plant, ground station) misbehaved or died.
"""

from __future__ import annotations

from typing import ClassVar

from mavctl.exitcodes import ExitCode


class MavctlError(Exception):
    """An error mavctl reports in one line, exiting with ``exit_code``."""

    exit_code: ClassVar[ExitCode] = ExitCode.ERROR


class UsageError(MavctlError):
    exit_code = ExitCode.USAGE


class ConfigError(MavctlError):
    exit_code = ExitCode.USAGE


class InputError(MavctlError):
    exit_code = ExitCode.USAGE


class LinkError(MavctlError):
    exit_code = ExitCode.ERROR


class PeerError(MavctlError):
    exit_code = ExitCode.ERROR
