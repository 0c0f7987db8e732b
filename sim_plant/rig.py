"""The virtual rig as a synchronous device: plant + drive timing + encoder.

Timing is that of a CiA 402 drive in cyclic synchronous torque mode: at each
sync the drive first integrates the arm up to the sync instant with the torque
it has been applying, then latches the command received since the last sync
(it is applied from now on) and samples the encoder. A command written in tick
k therefore acts over [t_k+1, t_k+2]: one period of transport delay, as on the rig.
"""

from __future__ import annotations

from rt_ctrl.config import Config
from rt_ctrl.friction.law import DynamicFrictionLaw
from rt_ctrl.sim_plant.encoder import Encoder
from rt_ctrl.sim_plant.plant import Plant, PlantParams


class VirtualRig:
    """Plant and encoder behind ``sync(t_s) -> raw counts`` and ``command(torque_nm)``."""

    def __init__(self, plant: Plant, encoder: Encoder) -> None:
        self.plant = plant
        self.encoder = encoder
        self.t = plant.t
        self.applied_nm = 0.0  #: command the drive is applying now [Nm]
        self.pending_nm = 0.0  #: command received, applied at the next sync [Nm]

    def sync(self, t_s: float) -> int:
        dt = t_s - self.t
        if dt > 0.0:
            self.plant.advance(dt, self.applied_nm)
            self.t = t_s
        self.applied_nm = self.pending_nm
        return self.encoder.raw(self.plant.q)

    def command(self, torque_nm: float) -> None:
        self.pending_nm = torque_nm


def plant_params(cfg: Config) -> PlantParams:
    """The virtual arm's parameters from a run configuration."""
    p = cfg.plant
    return PlantParams(
        inertia_kgm2=cfg.model.inertia_kgm2,
        friction=cfg.plant_friction(),
        torque_limit_nm=p.torque_limit_nm,
        torque_lag_s=p.torque_lag_s,
    )


def build_rig(cfg: Config) -> VirtualRig:
    """A virtual rig from a run configuration, at its initial state."""
    p = cfg.plant
    params = plant_params(cfg)
    # the dynamic laws' implicit substep is second order: fewer substeps are as exact
    n = p.substeps
    if isinstance(params.friction, DynamicFrictionLaw):
        n = p.dynamic_substeps or params.friction.substeps
    plant = Plant(params, q0_rad=p.q0_rad, v0_rad_s=p.v0_rad_s, substeps=n)
    enc = Encoder(cfg.encoder.counts_per_rev, cfg.encoder.wrap_bits, p.noise_counts, p.seed)
    return VirtualRig(plant, enc)
