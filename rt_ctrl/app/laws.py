"""The catalogue of laws: every friction and control law, its parameters, units and defaults.

What ``rt-ctrl laws`` prints. The laws come from :data:`rt_ctrl.plugins.FRICTION_LAWS`
and :data:`rt_ctrl.plugins.CONTROL_LAWS`: the built-ins and those of installed
packages (entry points ``rt_ctrl.friction_laws`` and ``rt_ctrl.control_laws``).
"""

from __future__ import annotations

import re
from typing import Any

from rt_ctrl.errors import RegistryError
from rt_ctrl.params import describe_range, fields_of
from rt_ctrl.plugins import CONTROL_LAWS, FRICTION_LAWS, Registry

_UNIT = re.compile(r"\[([^\]]*)\]")


def _params(section: str, params_cls: type | None) -> list[dict[str, Any]]:
    out = []
    for name, doc, default, meta in fields_of(params_cls):
        unit = _UNIT.search(doc)
        out.append(
            {
                "key": f"{section}.{name}",
                "default": default,
                "unit": unit.group(1) if unit else "",
                "range": describe_range(meta),
                "doc": doc,
            }
        )
    return out


def _entry(registry: Registry[type], name: str, section: str) -> dict[str, Any]:
    try:
        law: Any = registry.get(name)
    except RegistryError as exc:  # a broken plug-in is listed with why, not dropped
        return {"name": name, "error": str(exc)}
    out: dict[str, Any] = {
        "name": name,
        "summary": law.summary,
        "builtin": name in registry.builtin_names(),
        "params": _params(f"{section}.{name}", law.Params),
    }
    if getattr(law, "shared_params", None) == "dynamic":  # its part of model.dynamic
        from rt_ctrl.friction.dynamic import DynamicParams

        mine = {f"model.{k}" for k in law.model_keys}
        out["params"] = [p for p in _params("model.dynamic", DynamicParams) if p["key"] in mine]
    if registry is FRICTION_LAWS:
        out["internal_states"] = law.n_states
        out["reads"] = [f"model.{k}" if "." in k else f"model.*.{k}" for k in law.model_keys]
    else:
        out["uses"] = list(law.uses)
        out["signals"] = [{"name": s.name, "doc": s.doc} for s in law.signals]
        out["vectorisable"] = bool(getattr(law, "vectorisable", False))
    return out


def catalogue() -> dict[str, list[dict[str, Any]]]:
    """Every law: ``friction_laws`` and ``control_laws``, each a list of entries with
    name, summary, params (key, default, unit, range, doc) and what it reads or uses."""
    return {
        "friction_laws": [_entry(FRICTION_LAWS, n, "model") for n in FRICTION_LAWS.names()],
        "control_laws": [_entry(CONTROL_LAWS, n, "controller") for n in CONTROL_LAWS.names()],
    }
