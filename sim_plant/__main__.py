"""``python -m rt_ctrl.sim_plant``: the same as the ``sim-plant`` command."""

import sys

from rt_ctrl.cli.sim_plant_cli import main

sys.exit(main())
