"""Command-line arguments shared by every tool that reads a run configuration."""

from __future__ import annotations

import argparse
from collections.abc import Iterable

from rt_ctrl.config import Config, load_config


def add_config_args(p: argparse.ArgumentParser, config_help: str) -> None:
    """``--config FILE`` and the repeatable ``--set SECTION.KEY=VALUE`` (into ``overrides``)."""
    p.add_argument("--config", metavar="FILE", help=config_help)
    add_set_arg(
        p,
        "override one config value, validated like the file (repeatable), "
        "e.g. --set controller.L=40",
    )


def add_set_arg(p: argparse.ArgumentParser, set_help: str) -> None:
    """The repeatable ``--set SECTION.KEY=VALUE`` alone, into ``args.overrides``."""
    p.add_argument(
        "--set",
        dest="overrides",
        action="append",
        default=[],
        metavar="SECTION.KEY=VALUE",
        help=set_help,
    )


def config_from_args(args: argparse.Namespace, extra: Iterable[str] = ()) -> Config:
    """The file of ``--config`` (or the defaults), then ``--set`` overrides, then ``extra``."""
    return load_config(args.config, [*args.overrides, *extra])
