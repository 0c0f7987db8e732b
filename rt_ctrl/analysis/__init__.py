"""Analysis of the closed loop of docs/model.md: critical observer gain, equilibrium sets
and the one classifier of simulated or measured behaviour (:mod:`.behaviour`).

Pure math on :mod:`rt_ctrl.friction.stribeck` (the one friction model); the simulators of the
continuous closed loop live in :mod:`rt_ctrl.simulation.continuous` (fixed step, vectorised)
and :mod:`rt_ctrl.simulation.exact` (the event-driven reference).
"""
