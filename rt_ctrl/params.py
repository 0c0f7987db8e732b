"""Typed parameters: a dataclass field with its unit, default and allowed range.

The one field factory of the configuration's sections (:mod:`rt_ctrl.config.schema`)
and of every law's own parameters (a law's ``Params``), so that a law's parameters
are validated, documented and reached with ``--set`` exactly like the rest.
"""

from __future__ import annotations

import dataclasses
from dataclasses import field
from typing import Any


def spec(
    default: Any,
    doc: str,
    *,
    gt: float | None = None,
    ge: float | None = None,
    le: float | None = None,
    lt: float | None = None,
    why: str = "",
) -> Any:
    """A field: default, one-line doc with its unit, its allowed range and why that range.

    ``why`` is printed with a refusal of an out-of-range value (README lists every bound).
    """
    meta = {"doc": doc, "gt": gt, "ge": ge, "le": le, "lt": lt, "why": why}
    if dataclasses.is_dataclass(default):
        return field(default_factory=lambda: default, metadata=meta)
    return field(default=default, metadata=meta)


def describe_range(meta: Any) -> str:
    """The range of a field's metadata in words: ``>= 0 and <= 10``, or ``""``."""
    parts = []
    for k, sym in (("gt", ">"), ("ge", ">="), ("lt", "<"), ("le", "<=")):
        if meta.get(k) is not None:
            v = meta[k]
            parts.append(f"{sym} {v}" if isinstance(v, int) else f"{sym} {v:g}")
    return " and ".join(parts)


def fields_of(params: type | None) -> list[tuple[str, str, Any, Any]]:
    """(key, doc with its unit, default, metadata) of each field of a ``Params`` dataclass."""
    if params is None:
        return []
    out = []
    for f in dataclasses.fields(params):
        if f.default is not dataclasses.MISSING:
            default: Any = f.default
        elif f.default_factory is not dataclasses.MISSING:
            default = f.default_factory()
        else:
            default = None
        out.append((f.name, f.metadata.get("doc", ""), default, f.metadata))
    return out
