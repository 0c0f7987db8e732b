"""Building the compiled tick (:mod:`rt_ctrl.native`): mypyc on the installed sources.

:func:`build` copies the package's sources as installed into a scratch tree in the
package's shape, runs ``python -m mypyc`` on :data:`~rt_ctrl.native.NATIVE_MODULES` there
(mypy's own type check first: a module mypyc cannot type is refused, never compiled
loosely), compiles :data:`~rt_ctrl.native.NATIVE_C_MODULES` beside them, and moves the
extension modules into the per-user cache under the key of those sources, with a
manifest written last: a build that stopped half way has no manifest and is never
loaded. It needs mypy (the extra ``native``), setuptools, a C compiler and this
Python's headers; each missing one is named in the error.
"""

from __future__ import annotations

import importlib
import importlib.util
import json
import logging
import os
import shlex
import shutil
import subprocess
import sys
import sysconfig
import tempfile
import time
from collections.abc import Callable
from pathlib import Path
from typing import Any

import rt_ctrl
from rt_ctrl.errors import HostError
from rt_ctrl.native import (
    MANIFEST,
    NATIVE_C_MODULES,
    NATIVE_DIR_ENV,
    NATIVE_MODULES,
    cache_root,
    read_manifest,
    source_key,
)

_logger = logging.getLogger(__name__)

#: Subpackages the installed tree may keep elsewhere (an editable install maps them).
_MAPPED = ("drivers", "sim_plant", "configs")
#: mypy's settings for the build: the compiled modules are checked, what they import is
#: only read (its own checks are .ci/typecheck.sh's)
_MYPY_INI = "[mypy]\nfollow_imports = silent\nignore_missing_imports = True\n"


def requirements() -> list[str]:
    """What this machine lacks to build, one phrase each (empty: it can build)."""
    missing = []
    if importlib.util.find_spec("mypyc") is None:
        missing.append("mypyc (pip install 'rt-ctrl[native]', or mypy)")
    if importlib.util.find_spec("setuptools") is None:
        missing.append("setuptools (pip install setuptools), which builds the extensions")
    cc = shlex.split(str(sysconfig.get_config_var("CC") or "cc"))[:1] or ["cc"]
    if shutil.which(cc[0]) is None:
        missing.append(f"a C compiler ({cc[0]}, as this Python was built with)")
    include = Path(sysconfig.get_paths()["include"]) / "Python.h"
    if not include.is_file():
        missing.append(f"this Python's headers ({include}; Debian: apt install python3-dev)")
    return missing


def _package_tree(dest: Path) -> None:
    """The package's .py sources, as installed, at dest/rt_ctrl."""
    ignore = shutil.ignore_patterns("__pycache__", "*.so", "*.pyc", "build")
    root = dest / "rt_ctrl"
    shutil.copytree(Path(rt_ctrl.__file__).parent, root, ignore=ignore)
    for sub in _MAPPED:
        if (root / sub).exists():
            continue
        pkg = importlib.import_module(f"rt_ctrl.{sub}")
        shutil.copytree(Path(next(iter(pkg.__path__))), root / sub, ignore=ignore)


def build(
    *, force: bool = False, say: Callable[[str], None] = lambda _line: None
) -> dict[str, Any]:
    """Compile the modules for the sources installed now; returns what was built.

    ``force`` builds again where a build of this key exists. Raises HostError when this
    machine cannot build (what is missing) or mypyc fails (the end of its output)."""
    missing = requirements()
    if missing:
        raise HostError("cannot build the compiled tick: missing " + "; ".join(missing))
    key = source_key()
    root = cache_root()
    dest = root / key
    try:  # before a minute of compiling, not after
        root.mkdir(parents=True, exist_ok=True)
        probe = Path(tempfile.mkdtemp(prefix=".probe-", dir=root))
        probe.rmdir()
    except OSError as exc:
        raise HostError(
            f"cannot build the compiled tick: its cache {root} cannot be written ({exc}); "
            f"{NATIVE_DIR_ENV} names another"
        ) from exc
    if read_manifest(dest) is not None and not force:
        return {"key": key, "build": str(dest), "built": False, "seconds": 0.0}
    ext = str(sysconfig.get_config_var("EXT_SUFFIX"))
    t0 = time.monotonic()
    with tempfile.TemporaryDirectory(prefix="rt-ctrl-native-") as tmp:
        work = Path(tmp)
        _package_tree(work)
        (work / "mypy.ini").write_text(_MYPY_INI, encoding="utf-8")
        files = [str(Path(*n.split(".")).with_suffix(".py")) for n in NATIVE_MODULES]
        say(f"compiling {len(files)} modules with mypyc (a minute or two) in {work}")
        env = {**os.environ, "MYPY_CACHE_DIR": str(work / ".mypy_cache")}
        cc = str(sysconfig.get_config_var("CC") or "")
        if "gcc" in cc or "clang" in cc:
            # no fused multiply-add: GCC fuses a*b + c by default where the target has
            # FMA (aarch64), which would part the compiled arithmetic from the
            # interpreter's by an ulp; the compiled tick must give the pure one's bits
            env["CFLAGS"] = (os.environ.get("CFLAGS", "") + " -ffp-contract=off").strip()
        _compile("mypyc", [sys.executable, "-m", "mypyc", *files], work, env)
        _build_c(work, env)
        groups = sorted(p.name for p in work.glob(f"*__mypyc{ext}"))
        if len(groups) != 1:
            raise HostError(f"mypyc left {len(groups)} shared libraries in {work}, expected 1")
        group = groups[0][: -len(ext)]
        modules = {n: str(Path(*n.split("."))) + ext for n in (*NATIVE_MODULES, *NATIVE_C_MODULES)}
        modules[group] = groups[0]
        staging = Path(tempfile.mkdtemp(prefix=f".{key}-", dir=root))
        for rel in modules.values():
            (staging / rel).parent.mkdir(parents=True, exist_ok=True)
            shutil.copy2(work / rel, staging / rel)
    manifest = {
        "key": key,
        "group": group,
        "modules": modules,
        "python": sys.version.split()[0],
        "mypy": _mypy_version(),
        "built_utc": time.strftime("%Y-%m-%dT%H:%M:%SZ", time.gmtime()),
    }
    (staging / MANIFEST).write_text(json.dumps(manifest, indent=1) + "\n", encoding="utf-8")
    if dest.exists():
        shutil.rmtree(dest)
    os.replace(staging, dest)
    seconds = time.monotonic() - t0
    _logger.info("compiled tick built in %.1f s: %s", seconds, dest)
    return {"key": key, "build": str(dest), "built": True, "seconds": round(seconds, 1)}


#: builds the C modules in place, with this Python's compiler and flags (setuptools,
#: which mypyc's own build uses too)
_SETUP_C = """
import sys
from setuptools import Extension, setup
names = sys.argv[1:]
sys.argv[1:] = ["build_ext", "--inplace", "--quiet"]
setup(
    name="rt-ctrl-native-c",
    ext_modules=[Extension(n, [n.replace(".", "/") + ".c"]) for n in names],
)
"""


def _compile(what: str, argv: list[str], work: Path, env: dict[str, str]) -> None:
    """Run one compiling step in the scratch tree ``work``; HostError with the end of its
    output (its error lines first) if it fails."""
    proc = subprocess.run(argv, cwd=work, env=env, capture_output=True, text=True, check=False)
    if proc.returncode != 0:
        out = (proc.stdout + proc.stderr).strip().splitlines()
        errors = [ln for ln in out if "error" in ln.lower()] or out
        raise HostError(
            f"{what} failed (exit {proc.returncode}): " + " | ".join(errors[-3:])[-600:]
        )


def _build_c(work: Path, env: dict[str, str]) -> None:
    """Compile :data:`~rt_ctrl.native.NATIVE_C_MODULES` in the scratch tree ``work``."""
    _compile("compiling the C modules", [sys.executable, "-c", _SETUP_C, *NATIVE_C_MODULES],
             work, env)  # fmt: skip


def clean() -> list[str]:
    """Remove every build in the cache; returns the directories removed."""
    root = cache_root()
    gone = []
    if root.is_dir():
        for d in sorted(root.iterdir()):
            if d.is_dir() and ((d / MANIFEST).is_file() or d.name.startswith(".")):
                shutil.rmtree(d)
                gone.append(str(d))
    return gone


def _mypy_version() -> str:
    try:
        from importlib.metadata import version

        return version("mypy")
    except Exception:  # only informative
        return "unknown"
