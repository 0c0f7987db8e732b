"""What a command imports before it does its work: the heavy libraries only where used.

``rt-ctrl --version`` took 1.0 s because building the parser imported scipy.integrate
(through ``analyze friction``'s module), 0.4 s on every command and on every test that
starts the CLI in a subprocess; now 0.65 s.
"""

from __future__ import annotations

import subprocess
import sys

HEAVY = ("scipy", "matplotlib", "numba", "pandas", "distributed", "asammdf")


def test_commands_that_do_not_need_them_import_no_heavy_library():
    code = (
        "import contextlib, io, sys\n"
        "from rt_ctrl.cli import main\n"
        "for args in (['--version'], ['config', 'show', 'default'], ['analyze', '--help'],\n"
        "             ['laws'], ['run', '--help'], ['replay', '--help']):\n"
        "    try:\n"
        "        with contextlib.redirect_stdout(io.StringIO()):\n"
        "            main(args)\n"
        "    except SystemExit:\n"
        "        pass\n"
        f"heavy = {HEAVY!r}\n"
        "print(sorted({m.split('.')[0] for m, v in sys.modules.items() if v is not None}\n"
        "             & set(heavy)))\n"
    )
    out = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True, timeout=120)
    assert out.returncode == 0, out.stderr
    assert out.stdout.strip() == "[]", out.stdout
