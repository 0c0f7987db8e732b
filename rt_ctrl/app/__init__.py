"""The composition roots: a configuration in, a configured run, replay or identification out.

The Python API of a run::

    from rt_ctrl.app import run_config
    from rt_ctrl.config import load_config

    cfg = load_config(None, ["plant.q0_rad=0.3", "loop.duration_s=10"])  # None: the defaults
    result = run_config(cfg)  # record="run.mcap" streams the ticks to a file (read back below)
    print(result.summary["final_error_counts"], result.summary["settling_time_s"])
    q_rad = result.log.ticks["q_rad"]  # one value per tick, by field name

``rt-ctrl run`` makes the same call (README.md "Python API"; tests/test_readme.py
runs both examples). :mod:`.run` builds runs, :mod:`.replay` steps the firmware on a
record, :mod:`.identify` runs the identification's experiments.
"""

from rt_ctrl.app.run import (
    cia402_actuator,
    cia402_driver,
    encoder_client,
    make_clock,
    make_driver,
    make_recorder,
    open_can_bus,
    open_encoder,
    run_config,
    run_metadata,
    stack_encoder_client,
)

__all__ = [
    "cia402_actuator",
    "cia402_driver",
    "encoder_client",
    "make_clock",
    "make_driver",
    "make_recorder",
    "open_can_bus",
    "open_encoder",
    "run_config",
    "run_metadata",
    "stack_encoder_client",
]
