"""``rt-ctrl native [status|build|clean]``: the tick compiled by mypyc (rt_ctrl/native.py)."""

from __future__ import annotations

import argparse
import importlib
import json
import sys

from rt_ctrl import native
from rt_ctrl.app import native_build

HELP = "build, show or remove the compiled tick (mypyc; the extra native)"


def register(sub: argparse._SubParsersAction) -> None:
    p = sub.add_parser(
        "native",
        help=HELP,
        description=(
            "The tick's modules (" + ", ".join(native.NATIVE_MODULES) + ") compiled to C by "
            "mypyc from the installed sources, kept in the per-user cache and loaded only "
            "while those sources are unchanged; the same results bit for bit, faster. "
            "status: which modules run compiled here and why; build: compile them (needs "
            "mypy, a C compiler and this Python's headers); clean: remove every build. "
            f"{native.NATIVE_ENV}=0 or RT_CTRL_KERNEL=python runs the pure modules."
        ),
    )
    p.add_argument("action", nargs="?", choices=("status", "build", "clean"), default="status")
    p.add_argument("--force", action="store_true", help="build again where a build exists")
    p.add_argument("--json", action="store_true", help="one JSON object")
    p.set_defaults(func=cmd_native)


def cmd_native(args: argparse.Namespace) -> int:
    if args.action == "build":
        out = native_build.build(
            force=args.force, say=lambda line: print(f"rt-ctrl: {line}", file=sys.stderr)
        )
        if args.json:
            print(json.dumps(out))
        elif out["built"]:
            print(f"built in {out['seconds']:.1f} s: {out['build']}")
        else:
            print(f"already built for these sources: {out['build']} (--force builds again)")
        return 0
    if args.action == "clean":
        gone = native_build.clean()
        if args.json:
            print(json.dumps({"removed": gone}))
        else:
            print("\n".join(gone) if gone else f"nothing to remove in {native.cache_root()}")
        return 0
    for name in native.NATIVE_MODULES:
        importlib.import_module(name)
    st = native.status()
    st["can_build"] = not native_build.requirements()
    st["missing"] = native_build.requirements()
    if args.json:
        print(json.dumps(st))
        return 0
    print(st["reason"])
    if st["missing"]:
        print("to build here: missing " + "; ".join(st["missing"]))
    return 0
