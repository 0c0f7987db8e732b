"""Analysis of the closed loop of docs/model.md: critical observer gain and equilibrium sets.

Pure math on :mod:`rt_ctrl.model` (the one friction model); the simulation of
the continuous closed loop lives in :mod:`sim_plant.closed_loop`.
"""
