"""A child started with the default signal dispositions, as from a terminal or a systemd unit.

A test runner started in the background of a script (``cmd &`` in a non-interactive
shell) ignores SIGINT and SIGQUIT, and a child inherits that; rt-ctrl keeps a signal
ignored at its start ignored (as ``nohup`` asks), so a test that stops a child with
SIGINT passes ``preexec_fn=default_signals`` to subprocess.Popen.
"""

from __future__ import annotations

import signal


def default_signals() -> None:
    """Reset SIGINT, SIGTERM and SIGHUP to their defaults (in the child, before exec)."""
    for s in (signal.SIGINT, signal.SIGTERM, signal.SIGHUP):
        signal.signal(s, signal.SIG_DFL)
