"""``rt-ctrl config``: list the packaged configurations, print a resolved one to start from."""

from __future__ import annotations

import argparse
import dataclasses
from typing import Any

import yaml

from rt_ctrl import configs
from rt_ctrl.cli.args import add_config_args, config_from_args
from rt_ctrl.config import Config, load_config
from rt_ctrl.config.loader import entries
from rt_ctrl.errors import ConfigError

HELP = "list the packaged configurations or print a resolved one (every key, with its doc)"

_COMMENT_COLUMN = 40


def _scalar(value: Any) -> str:
    if isinstance(value, float):
        return repr(value)  # round-trips exactly; safe_dump would write 1.0e-05 as a string-y float
    return yaml.safe_dump(value, default_flow_style=True).strip().removesuffix("...").strip()


def format_config(cfg: Config, header: str = "") -> str:
    """The whole configuration as YAML, every key with its doc (unit, meaning) as a comment.

    Loading the text back with :func:`rt_ctrl.config.load_config` gives ``cfg`` again.
    """
    lines = [f"# {h}" for h in header.splitlines()] if header else []

    def walk(inst: Any, indent: int) -> None:
        for name, doc, value in entries(cfg, inst):
            pad = "  " * indent
            if dataclasses.is_dataclass(value):
                if indent == 0 and lines:
                    lines.append("")
                lines.append(f"{pad}{name}:".ljust(_COMMENT_COLUMN) + f"# {doc}")
                walk(value, indent + 1)
            else:
                text = f"{pad}{name}: {_scalar(value)}"
                lines.append(text.ljust(_COMMENT_COLUMN) + f"# {doc}" if doc else text)

    walk(cfg, 0)
    return "\n".join(lines) + "\n"


def register(sub: argparse._SubParsersAction) -> None:
    p = sub.add_parser("config", help=HELP, description=HELP)
    csub = p.add_subparsers(dest="config_command", metavar="ACTION")
    csub.required = True
    ls = csub.add_parser("list", help="the configurations shipped with rt-ctrl")
    ls.set_defaults(func=cmd_list)
    show = csub.add_parser(
        "show",
        help="print a resolved configuration as YAML (a file to start from)",
        description=(
            "Print every key of a configuration, with its unit and meaning as a comment: "
            "NAME is a packaged configuration (see `rt-ctrl config list`, e.g. hil), "
            "--config a file of yours; --set overrides apply; nothing given prints the "
            "defaults. Redirect it into a file and edit that file."
        ),
    )
    show.add_argument("name", nargs="?", metavar="NAME", help="a packaged configuration")
    add_config_args(show, "a YAML run configuration of yours")
    show.add_argument("--defaults", action="store_true", help="the documented defaults")
    show.set_defaults(func=cmd_show)


def cmd_list(args: argparse.Namespace) -> int:
    for name in configs.names():
        first = configs.path(name).read_text(encoding="utf-8").splitlines()[:1]
        what = first[0].lstrip("# ").strip() if first and first[0].startswith("#") else ""
        print(f"{name.removesuffix('.yaml'):<10} {what}")
    return 0


def cmd_show(args: argparse.Namespace) -> int:
    if args.defaults and (args.name or args.config or args.overrides):
        raise ConfigError("rt-ctrl config show", "--defaults", "expected alone")
    if args.name and args.config:
        raise ConfigError("rt-ctrl config show", "NAME", "expected NAME or --config, not both")
    if args.name:
        name = args.name if args.name.endswith(".yaml") else f"{args.name}.yaml"
        if name not in configs.names():
            known = ", ".join(n.removesuffix(".yaml") for n in configs.names())
            raise ConfigError("rt-ctrl config show", args.name, f"expected one of {known}")
        cfg = load_config(str(configs.path(name)), args.overrides)
        header = f"rt-ctrl configuration, resolved from the packaged {name}"
    elif args.defaults:
        cfg = Config()
        header = "rt-ctrl configuration: the documented defaults"
    else:
        cfg = config_from_args(args)
        header = f"rt-ctrl configuration, resolved from {args.config or 'the defaults'}"
    if args.overrides:
        header += "\nwith " + " ".join(f"--set {o}" for o in args.overrides)
    print(format_config(cfg, header), end="")
    return 0
