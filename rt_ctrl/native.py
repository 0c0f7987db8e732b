"""The tick's modules compiled to C by mypyc: loaded only from a build of the sources installed.

The lockstep tick is Python calls on floats: the shell's intake and limits, the law,
the reference, the virtual rig. :data:`NATIVE_MODULES` are those modules; mypyc (part
of mypy, the extra ``native``) compiles the same source files to C extension modules,
so there is one implementation of every rule, the safety shell's included, whether it
runs interpreted or compiled. ``rt-ctrl native build`` (:mod:`rt_ctrl.app.native_build`)
compiles them into the per-user cache, under a key of this Python and the modules'
sources; nothing is compiled at install time and nothing in the package is written.

On ``import rt_ctrl`` :func:`install` puts a finder on ``sys.meta_path``. The first
time one of the modules is imported, it computes the key of the sources installed now
and loads every module of the set from the build with that key; with no such build (none
made, a source edited since, another Python) every module is the pure one. All or
none: the compiled modules call each other directly, so a mix would be two copies of
one module. ``RT_CTRL_NATIVE=0`` or ``RT_CTRL_KERNEL=python`` keeps the pure modules
whatever is built (the tests run pure, tests/conftest.py). :func:`status` says which
ran and why.

Compiled, the modules check the annotated types of their arguments at run time (an
``int`` parameter refuses a numpy integer with a TypeError, which the loop turns into
``Fault.INTERNAL`` and a safe stop); results are the pure modules' bit for bit
(tests/test_native.py runs the golden digests of tests/test_speed_golden.py both ways).
"""

from __future__ import annotations

import hashlib
import importlib.abc
import importlib.machinery
import importlib.util
import json
import os
import sys
import sysconfig
from importlib.machinery import ModuleSpec
from pathlib import Path
from types import ModuleType
from typing import Any

#: The modules compiled, in the package's import names.
NATIVE_MODULES = (
    "rt_ctrl.control.safety",
    "rt_ctrl.control.firmware",
    "rt_ctrl.control.observer",
    "rt_ctrl.control.reference",
    "rt_ctrl.control.laws.pd_fc",
    "rt_ctrl.friction.stribeck_dry",
    "rt_ctrl.friction.stribeck_slip",
    "rt_ctrl.sim_plant.stribeck_substeps",
    "rt_ctrl.sim_plant.plant",
    "rt_ctrl.sim_plant.rig",
    "rt_ctrl.sim_plant.encoder",
    "rt_ctrl.analysis.motion_blocks",
    "rt_ctrl.runtime.loop",
    "rt_ctrl.drivers.can_hub",
    "rt_ctrl.drivers.can_frame",
    "rt_ctrl.drivers.cia402_supervision",
    "rt_ctrl.drivers.cia402_freshness",
    "rt_ctrl.drivers.sdo_codec",
    "rt_ctrl.sim_plant.virtual_drive",
    "rt_ctrl.sim_plant.drive_objects",
    "rt_ctrl.sim_plant.sdo_server",
    "rt_ctrl.drivers.canopen_codec",
    "rt_ctrl.drivers.cia402",
    "rt_ctrl.drivers.base",
    "rt_ctrl.drivers.cia402_driver",
    "rt_ctrl.drivers.inprocess",
    "rt_ctrl.sim_plant.object_dictionary",
    "rt_ctrl.sim_plant.can_stack",
)

#: Modules written in C for the compiled tick, built and served with it (all or none):
#: each is ``<name>.c`` beside its package's Python modules, and each has a Python twin
#: the pure modules use (drivers/_can_message.c: :func:`rt_ctrl.drivers.can_frame.frame`).
NATIVE_C_MODULES = ("rt_ctrl.drivers._can_message",)

#: ``0`` keeps the pure modules; so does ``RT_CTRL_KERNEL=python`` (rt_ctrl.sim_plant.kernel).
NATIVE_ENV = "RT_CTRL_NATIVE"
#: Where the builds are kept (default ``$XDG_CACHE_HOME/rt-ctrl/native`` or ``~/.cache/...``).
NATIVE_DIR_ENV = "RT_CTRL_NATIVE_DIR"
MANIFEST = "manifest.json"


def cache_root() -> Path:
    """The directory that holds one build per key."""
    where = os.environ.get(NATIVE_DIR_ENV)
    if where:
        return Path(where)
    base = os.environ.get("XDG_CACHE_HOME") or os.path.join(os.path.expanduser("~"), ".cache")
    return Path(base) / "rt-ctrl" / "native"


def disabled_by() -> str:
    """The environment setting that keeps the pure modules, or ''."""
    if os.environ.get(NATIVE_ENV, "").strip() == "0":
        return f"{NATIVE_ENV}=0"
    if os.environ.get("RT_CTRL_KERNEL", "").strip().lower() == "python":
        return "RT_CTRL_KERNEL=python"
    return ""


def source_path(name: str) -> Path:
    """The installed .py file of module ``name``, found without importing it or its
    package (an editable install maps subpackages elsewhere: the meta path finds them)."""
    parts = name.split(".")
    spec = importlib.util.find_spec(".".join(parts[:2]))
    for i in range(3, len(parts) + 1):
        locations = spec.submodule_search_locations if spec is not None else None
        if not locations:
            break
        spec = importlib.machinery.PathFinder.find_spec(".".join(parts[:i]), list(locations))
    origin = spec.origin if spec is not None else None
    if origin is None or not origin.endswith(".py"):
        raise FileNotFoundError(f"no Python source for {name} (found {origin})")
    return Path(origin)


def c_source_path(name: str) -> Path:
    """The installed .c file of C module ``name`` (:data:`NATIVE_C_MODULES`)."""
    package, _, leaf = name.rpartition(".")
    sibling = next(m for m in NATIVE_MODULES if m.rpartition(".")[0] == package)
    path = source_path(sibling).with_name(leaf + ".c")
    if not path.is_file():
        raise FileNotFoundError(f"no C source for {name} (expected {path})")
    return path


def source_key() -> str:
    """The key of a build: this Python's version and ABI, and the modules' sources."""
    h = hashlib.sha256()
    h.update(sys.version.encode())
    h.update(str(sysconfig.get_config_var("EXT_SUFFIX")).encode())
    for name in NATIVE_MODULES:
        h.update(name.encode() + b"\0")
        h.update(source_path(name).read_bytes())
    for name in NATIVE_C_MODULES:
        h.update(name.encode() + b"\0")
        h.update(c_source_path(name).read_bytes())
    return h.hexdigest()[:24]


def read_manifest(build: Path) -> dict[str, Any] | None:
    """A build's manifest, or None where there is no complete one, or where another user
    could have written it (its directory or a module group- or world-writable)."""
    try:
        doc = json.loads((build / MANIFEST).read_text(encoding="utf-8"))
    except (OSError, ValueError):
        return None
    mods = doc.get("modules") if isinstance(doc, dict) else None
    if not isinstance(mods, dict):
        return None
    if set(mods) != {*NATIVE_MODULES, *NATIVE_C_MODULES, doc.get("group")}:
        return None
    if not all(isinstance(p, str) and _own(build / p) for p in mods.values()):
        return None
    return doc if _own(build) else None


def _own(path: Path) -> bool:
    """The path is this user's and nobody else may write it: code is loaded from it."""
    try:
        st = path.stat()
    except OSError:
        return False
    return st.st_uid == os.getuid() and not st.st_mode & 0o022


class _Finder(importlib.abc.MetaPathFinder):
    """Serves the compiled modules of the matching build, or nothing (see the module doc)."""

    def __init__(self) -> None:
        self.files: dict[str, Path] | None = None  # None: not resolved yet
        self.reason = "no module of the set imported yet"
        self.build: Path | None = None

    def _resolve(self) -> dict[str, Path]:
        self.files = {}  # first: the imports below must not come back here
        why = disabled_by()
        if why:
            self.reason = f"off ({why})"
            return self.files
        try:
            key = source_key()
        except (OSError, ImportError) as exc:
            self.reason = f"pure: the sources cannot be read ({exc})"
            return self.files
        build = cache_root() / key
        doc = read_manifest(build)
        if doc is None:
            self.reason = (
                f"pure: no build for these sources in {cache_root()} (rt-ctrl native build)"
            )
            return self.files
        self.files = {name: build / rel for name, rel in doc["modules"].items()}
        self.build = build
        self.reason = (
            f"compiled: {len(NATIVE_MODULES)} modules and {len(NATIVE_C_MODULES)} in C from {build}"
        )
        return self.files

    def find_spec(
        self, fullname: str, path: Any = None, target: ModuleType | None = None
    ) -> ModuleSpec | None:
        if self.files is None:
            if fullname not in NATIVE_MODULES:
                return None
            self._resolve()
        files = self.files or {}
        so = files.get(fullname)
        if so is None:
            return None
        loader = importlib.machinery.ExtensionFileLoader(fullname, str(so))
        return importlib.machinery.ModuleSpec(fullname, loader, origin=str(so))


_FINDER = _Finder()


def install() -> None:
    """Put the finder first on ``sys.meta_path`` (once; called by ``import rt_ctrl``)."""
    if _FINDER not in sys.meta_path:
        sys.meta_path.insert(0, _FINDER)


def status() -> dict[str, Any]:
    """Which modules run compiled in this process, and why (for ``rt-ctrl native status``)."""
    loaded = {n: getattr(sys.modules.get(n), "__file__", None) for n in NATIVE_MODULES}
    imported = sorted(n for n, f in loaded.items() if f)
    compiled = [n for n in imported if not str(loaded[n]).endswith(".py")]
    return {
        "compiled": bool(imported) and compiled == imported,
        "modules_compiled": compiled,
        "modules_imported": imported,
        "c_modules": sorted(n for n in NATIVE_C_MODULES if n in sys.modules),
        "reason": _FINDER.reason,
        "build": str(_FINDER.build) if _FINDER.build else None,
        "cache": str(cache_root()),
    }
