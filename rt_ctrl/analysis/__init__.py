"""Analysis of the closed loop of docs/model.md: critical observer gain, equilibrium sets
and the one classifier of simulated or measured behaviour (:mod:`.behaviour`).

Pure math on :mod:`rt_ctrl.model` (the one friction model); the simulators of the
continuous closed loop live in :mod:`sim_plant.closed_loop` (fixed step, vectorised)
and :mod:`sim_plant.event_loop` (the event-driven reference).
"""
