"""The plug-ins by name: friction laws and control laws, built-in and others' packages'.

As python-can finds its interfaces: a table of the built-ins (name -> "module:attr",
imported on first use) and, for a name it does not hold, the Python entry points of
a group (``rt_ctrl.friction_laws``, ``rt_ctrl.control_laws``), so that a lab adds its
own law in its own package::

    [project.entry-points."rt_ctrl.control_laws"]
    my_law = "my_lab.laws:MyLaw"

A refusal is one :class:`~rt_ctrl.errors.RegistryError` line naming the kind, the
name and the names there are.
"""

from __future__ import annotations

import importlib
import importlib.metadata
from collections.abc import Callable, Mapping
from typing import Generic, TypeVar

from rt_ctrl.errors import RegistryError

T = TypeVar("T")


class Registry(Generic[T]):
    """Plug-ins of one ``kind`` by name; ``check`` validates what a name resolves to."""

    def __init__(
        self,
        kind: str,
        group: str,
        builtins: Mapping[str, str],
        check: Callable[[str, object], T],
    ) -> None:
        self.kind = kind
        self.group = group
        self._builtins = dict(builtins)
        self._check = check
        self._loaded: dict[str, T] = {}
        self._plugins: dict[str, importlib.metadata.EntryPoint] | None = None

    def _entry_points(self) -> dict[str, importlib.metadata.EntryPoint]:
        if self._plugins is None:
            found = importlib.metadata.entry_points(group=self.group)
            self._plugins = {ep.name: ep for ep in found if ep.name not in self._builtins}
        return self._plugins

    def builtin_names(self) -> list[str]:
        """The names this package brings, in their table's order."""
        return list(self._builtins)

    def names(self) -> list[str]:
        """Every name: the built-ins, then the entry points' (sorted)."""
        return [*self._builtins, *sorted(self._entry_points())]

    def __contains__(self, name: object) -> bool:
        return isinstance(name, str) and (name in self._builtins or name in self._entry_points())

    def get(self, name: str) -> T:
        """What ``name`` stands for, imported on first use; RegistryError if unknown or broken."""
        if name in self._loaded:
            return self._loaded[name]
        if name in self._builtins:
            where = self._builtins[name]
            module, _, attr = where.partition(":")
            try:
                obj: object = getattr(importlib.import_module(module), attr)
            except (ImportError, AttributeError) as exc:  # a broken install, not a user error
                raise RegistryError(f"{self.kind} {name!r}: cannot load {where}: {exc}") from exc
        else:
            ep = self._entry_points().get(name)
            if ep is None:
                raise RegistryError(
                    f"unknown {self.kind} {name!r} (known: {', '.join(self.names())})"
                )
            try:
                obj = ep.load()
            except Exception as exc:  # a third party's module may fail in any way
                raise RegistryError(
                    f"{self.kind} {name!r} from entry point {ep.value!r} "
                    f"({self.group}): {type(exc).__name__}: {exc}"
                ) from exc
        out = self._check(name, obj)
        self._loaded[name] = out
        return out


def _check_class(kind: str, needed: tuple[str, ...]) -> Callable[[str, object], type]:
    def check(name: str, obj: object) -> type:
        if not isinstance(obj, type) or any(not hasattr(obj, a) for a in needed):
            raise RegistryError(
                f"{kind} {name!r}: {obj!r} is not a {kind} class (it needs "
                f"{', '.join(needed)}: docs/extending.md)"
            )
        own = getattr(obj, "name", None)
        if own != name:
            raise RegistryError(f"{kind} {name!r}: its class says its name is {own!r}")
        return obj

    return check


#: Every friction law by name (``plant.friction_law``, ``controller.friction_law``):
#: rt_ctrl.friction.law.FrictionLaw classes. One line per built-in law.
FRICTION_LAWS: Registry[type] = Registry(
    "friction law",
    "rt_ctrl.friction_laws",
    {
        "coulomb": "rt_ctrl.friction.coulomb:Coulomb",
        "coulomb_viscous": "rt_ctrl.friction.coulomb_viscous:CoulombViscous",
        "stribeck": "rt_ctrl.friction.stribeck:Stribeck",
        "karnopp": "rt_ctrl.friction.karnopp:Karnopp",
        "dahl": "rt_ctrl.friction.dahl:Dahl",
        "lugre": "rt_ctrl.friction.lugre:LuGre",
        "bliman_sorine": "rt_ctrl.friction.bliman_sorine:BlimanSorine",
    },
    _check_class(
        "friction law", ("name", "summary", "n_states", "model_keys", "Params", "from_model")
    ),
)

#: Every control law by name (``controller.law``): rt_ctrl.control.law.ControlLaw
#: classes. One line per built-in law.
CONTROL_LAWS: Registry[type] = Registry(
    "control law",
    "rt_ctrl.control_laws",
    {
        "pd_fc": "rt_ctrl.control.laws.pd_fc:PdFc",
        "pd_fc_rest": "rt_ctrl.control.laws.pd_fc_rest:PdFcRest",
        "pid": "rt_ctrl.control.laws.pid:Pid",
        "pid_reset": "rt_ctrl.control.laws.pid_reset:PidReset",
        "dither": "rt_ctrl.control.laws.dither:Dither",
        "impulsive": "rt_ctrl.control.laws.impulsive:Impulsive",
        "adaptive": "rt_ctrl.control.laws.adaptive:Adaptive",
        "dob": "rt_ctrl.control.laws.dob:Dob",
        "learning": "rt_ctrl.control.laws.learning:Learning",
        "robust": "rt_ctrl.control.laws.robust:Robust",
        "fuzzy_pi": "rt_ctrl.control.laws.fuzzy_pi:FuzzyPi",
        "lugre_fc": "rt_ctrl.control.laws.lugre_fc:LugreFc",
        "robust_impulsive": "rt_ctrl.control.laws.robust_impulsive:RobustImpulsive",
    },
    _check_class("control law", ("name", "summary", "Params", "uses", "signals", "build")),
)
