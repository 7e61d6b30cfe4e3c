"""Reading TOML files that are either bundled package data (by name) or a path."""

from __future__ import annotations

import tomllib
from importlib import resources
from pathlib import Path
from typing import Any

# A spec or scenario file is a few kilobytes; a larger one is refused before it is parsed.
MAX_TOML_BYTES = 1 << 20


def bundled_names(package: str, folder: str) -> list[str]:
    """The names (file stems) of the TOML files shipped in ``package/folder``."""
    root = resources.files(package) / folder
    return sorted(p.name[:-5] for p in root.iterdir() if p.name.endswith(".toml"))


def read_named_toml(
    package: str, folder: str, name_or_path: str, what: str, error: type[Exception]
) -> tuple[dict[str, Any], str]:
    """(table, source) for a bundled name or a file; every failure is ``error`` in one line.

    ``source`` is ``"bundled:NAME"`` or the path as given.
    """
    candidate = resources.files(package) / folder / f"{name_or_path}.toml"
    try:
        if candidate.is_file():
            return tomllib.loads(candidate.read_text(encoding="utf-8")), f"bundled:{name_or_path}"
        path = Path(name_or_path)
        if not path.is_file():
            known = ", ".join(bundled_names(package, folder))
            raise error(f"{what} {name_or_path!r} is neither a bundled {what} ({known}) nor a file")
        size = path.stat().st_size
        if size > MAX_TOML_BYTES:
            raise error(
                f"{what} {name_or_path}: {size} bytes is more than the cap of "
                f"{MAX_TOML_BYTES} bytes for a {what} file"
            )
        return tomllib.loads(path.read_text(encoding="utf-8")), str(path)
    except tomllib.TOMLDecodeError as exc:
        raise error(f"{what} {name_or_path}: invalid TOML: {exc}") from None
    except (OSError, UnicodeDecodeError) as exc:
        raise error(f"{what} {name_or_path}: cannot read: {exc}") from None


def bundled_text(package: str, folder: str, name: str, what: str, error: type[Exception]) -> str:
    """The text of the bundled TOML ``name`` (``error`` naming the bundled ones if absent)."""
    candidate = resources.files(package) / folder / f"{name}.toml"
    if not candidate.is_file():
        known = ", ".join(bundled_names(package, folder))
        raise error(f"{what} {name!r} is not a bundled {what} ({known})")
    return candidate.read_text(encoding="utf-8")
