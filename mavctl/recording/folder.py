"""One run folder: manifest + recorder, for every command that flies."""

from __future__ import annotations

import contextlib
import os
from pathlib import Path
from typing import Any

from mavctl.atomic import write_json_atomic
from mavctl.recording import MANIFEST_NAME, RecordingError
from mavctl.recording.batch import LiveSink
from mavctl.recording.manifest import finish_manifest
from mavctl.recording.recorder import RecordedSession, Recorder


def check_writable(folder: Path) -> None:
    """Raise ``RecordingError`` unless ``folder`` can be created and written."""
    try:
        folder.mkdir(parents=True, exist_ok=True)
        probe = folder / ".write-test"
        probe.write_bytes(b"")
        probe.unlink()
    except OSError as exc:
        raise RecordingError(
            f"cannot write the run folder {folder}: {exc.strerror or exc}"
        ) from None


# Space set aside in the run folder while a flight runs (a file of zeros, allocated at the
# start) and freed just before metrics.json and the final manifest are written: a disk
# that fills up mid-run still has room for them.
RESERVE_NAME = ".space-reserve"
RESERVE_BYTES = 1 << 20


class RunRecording:
    """The run folder's manifest and (unless ``record`` is false) its recorder.

    ``start`` writes ``manifest.json`` with status "running" and opens the recorder (a
    clear ``RecordingError`` if it cannot); ``finish`` closes the recorder and completes
    the manifest. Commands that fly (``sitl``, ``run`` and any other) use it the same way.
    """

    def __init__(
        self,
        folder: Path,
        manifest: dict[str, Any],
        *,
        record: bool = True,
        live: LiveSink | None = None,
        compression: str | None = None,
    ) -> None:
        self.folder = Path(folder)
        self.manifest = manifest
        self.record = record
        self.live = live
        self.compression = compression
        self.recorder: Recorder | None = None
        self.error: str | None = None
        self.lost: list[str] = []  # what could not be written, said in the manifest
        self.exit_code: int | None = None  # as finally recorded in the manifest

    def reserve_space(self) -> None:
        """Set ``RESERVE_BYTES`` aside for the files written at the end (best effort)."""
        path = self.folder / RESERVE_NAME
        try:
            fd = os.open(path, os.O_CREAT | os.O_WRONLY | os.O_TRUNC, 0o600)
        except OSError:
            return
        try:
            os.posix_fallocate(fd, 0, RESERVE_BYTES)
        except (OSError, AttributeError):
            with contextlib.suppress(OSError):
                os.unlink(path)
        finally:
            os.close(fd)

    def release_space(self) -> None:
        """Free the reserved space (before the final files are written)."""
        with contextlib.suppress(OSError):
            os.unlink(self.folder / RESERVE_NAME)

    def start(self) -> Recorder | None:
        check_writable(self.folder)
        self.reserve_space()
        self.manifest["recording"] = {"enabled": self.record}
        try:
            write_json_atomic(self.folder / MANIFEST_NAME, self.manifest)
        except OSError as exc:
            raise RecordingError(f"cannot write the manifest: {exc.strerror or exc}") from None
        if self.record:
            self.recorder = Recorder(self.folder, compression=self.compression, live=self.live)
        return self.recorder

    def finish(
        self,
        session: RecordedSession | None,
        *,
        status: str,
        exit_code: int,
        error: str | None = None,
    ) -> None:
        summary: dict[str, Any] = {"enabled": self.record}
        if self.recorder is not None:
            self.recorder.close(session)
            summary.update(self.recorder.summary())
            self.error = self.recorder.error
        elif self.live is not None:
            self.live.close()
        self.release_space()
        if self.error and exit_code == 0:
            exit_code = 1  # the flight flew but its recording is incomplete: a failure
        self.exit_code = exit_code
        self.manifest = finish_manifest(
            self.manifest, status=status, exit_code=exit_code, recording=summary, error=error
        )
        if self.lost:
            self.manifest["lost"] = list(self.lost)
        try:
            write_json_atomic(self.folder / MANIFEST_NAME, self.manifest)
        except OSError as exc:
            lost = f"manifest.json not completed (it still says 'running'): {exc.strerror or exc}"
            self.error = f"{self.error}; {lost}" if self.error else lost
