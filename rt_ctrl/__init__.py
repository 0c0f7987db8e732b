"""rt-ctrl firmware: reduced-order observer, PD control and friction compensation.

The package never imports ``sim_plant``: it runs on encoder counts, whatever
produces them (the virtual rig, the lab's drive, a replayed log).
"""

__version__ = "0.1.0"

from rt_ctrl import native as _native

_native.install()  # the compiled tick where a build of these sources exists (rt_ctrl.native)
