"""A faster ``__init__`` for the small frozen dataclasses built on every control step.

The ``__init__`` a frozen dataclass gets stores each field with ``object.__setattr__``;
:func:`direct_init` replaces it with one that calls each slot's own setter, which is what
``object.__setattr__`` ends in. Same signature, defaults, equality, hashing, immutability
and resulting object, built in about half the time.
"""

from __future__ import annotations

from dataclasses import MISSING, fields, is_dataclass
from typing import Any, TypeVar

T = TypeVar("T", bound=type)


def direct_init(cls: T) -> T:
    """Give the frozen, slotted dataclass ``cls`` a slot-setting ``__init__``; returns ``cls``.

    Refuses classes it cannot reproduce exactly: not a slotted dataclass, a
    ``__post_init__``, a default factory or a field left out of ``__init__``.
    """
    if not is_dataclass(cls) or "__slots__" not in cls.__dict__:
        raise TypeError(f"{cls.__name__} is not a slotted dataclass")
    if hasattr(cls, "__post_init__"):
        raise TypeError(f"{cls.__name__} has a __post_init__")
    names = [f.name for f in fields(cls)]
    ns: dict[str, Any] = {f"_set_{n}": getattr(cls, n).__set__ for n in names}
    params = []
    for f in fields(cls):
        if not f.init or f.kw_only is True or f.default_factory is not MISSING:
            raise TypeError(f"{cls.__name__}.{f.name} is not a plain __init__ argument")
        if f.default is MISSING:
            params.append(f.name)
        else:
            ns[f"_default_{f.name}"] = f.default
            params.append(f"{f.name}=_default_{f.name}")
    body = "".join(f"    _set_{n}(self, {n})\n" for n in names) or "    pass\n"
    exec(f"def __init__(self, {', '.join(params)}):\n{body}", ns)
    init = ns["__init__"]
    init.__qualname__ = f"{cls.__qualname__}.__init__"
    init.__doc__ = cls.__init__.__doc__
    setattr(cls, "__init__", init)  # noqa: B010
    return cls
