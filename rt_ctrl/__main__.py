"""``python -m rt_ctrl``: the same as the ``rt-ctrl`` command."""

import sys

from rt_ctrl.cli import main

sys.exit(main())
