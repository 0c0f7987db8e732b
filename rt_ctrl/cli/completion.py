"""Shell completion: ``--print-completion bash|zsh`` prints a script generated from the parser.

shtab writes a static script from the argparse parser (no Python runs when TAB is
pressed), so every subcommand and option, present and future, completes.
"""

from __future__ import annotations

import argparse


def add_completion_option(parser: argparse.ArgumentParser) -> None:
    """``--print-completion {bash,zsh}`` on ``parser`` (prints the script, exits 0)."""
    import shtab

    shtab.add_argument_to(
        parser,
        "--print-completion",
        help="print a bash or zsh completion script (README: shell completion)",
    )
