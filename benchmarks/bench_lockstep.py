"""Lockstep closed loop speed (simulated s per wall s) and the plant's integration accuracy.

Speed: the default configuration (10 s from q0 = 0.5 rad, default substeps) run
``--repeats`` times in lockstep; prints each run and the median real-time factor.
Goal: >= 50x real time.

Accuracy: the torques the drive applied in that run are replayed open-loop into
the plant at the default substeps and into the event-driven reference
(sim_plant/plant_reference.py; ``--fine`` Moreau substeps when the drive has a lag)
over the slip transient (``--window``, default the first 0.8 s, before the first
velocity reversal); prints the
largest position difference in rad and in encoder counts. Replaying the same
torque isolates the integrator's error; it is limited to the transient because
once the arm rests, the compensator holds it at exactly the breakaway torque
(u = -Fs), where an open-loop replay is ill-conditioned. The closed-loop runs at
both resolutions are compared too (transient and final position).

    python benchmarks/bench_lockstep.py [--repeats 5] [--fine 512] [--set k=v ...]
"""

from __future__ import annotations

import argparse
import math
import statistics

import numpy as np

from rt_ctrl.app import run_config
from rt_ctrl.config import load_config
from rt_ctrl.sim_plant import plant_reference
from rt_ctrl.sim_plant.plant import Plant
from rt_ctrl.sim_plant.rig import plant_params


def replay_positions(cfg, applied: np.ndarray, substeps: int) -> np.ndarray:
    plant = Plant(
        plant_params(cfg), q0_rad=cfg.plant.q0_rad, v0_rad_s=cfg.plant.v0_rad_s, substeps=substeps
    )
    dt = 1.0 / cfg.loop.rate_hz
    out = np.empty(len(applied))
    for k, u in enumerate(applied):
        plant.advance(dt, float(u))
        out[k] = plant.q
    return out


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--repeats", type=int, default=5)
    ap.add_argument("--fine", type=int, default=512, help="substeps of the reference")
    ap.add_argument(
        "--window", type=float, default=0.8, help="seconds compared (the slip transient) [s]"
    )
    ap.add_argument("--set", dest="overrides", action="append", default=[])
    args = ap.parse_args()
    cfg = load_config(None, args.overrides)
    factors = []
    for rep in range(args.repeats):
        res = run_config(cfg)
        f = res.ticks * res.period_s / res.wall_s
        factors.append(f)
        sim_s = res.ticks * res.period_s
        print(f"run {rep}: {sim_s:.1f} s simulated in {res.wall_s:.3f} s: {f:.1f}x")
    print(
        f"lockstep closed loop ({cfg.plant.substeps} substeps, {cfg.loop.rate_hz:g} Hz): "
        f"median {statistics.median(factors):.1f}x real time (goal >= 50x)"
    )
    # the command of tick k acts over [t_k+1, t_k+2] (CiA 402 timing): shift by one
    u = res.log.column("u_nm")
    applied = np.concatenate(([0.0], u[:-1]))
    n = int(args.window * cfg.loop.rate_hz)
    q_def = replay_positions(cfg, applied[:n], cfg.plant.substeps)
    params = plant_params(cfg)
    if params.torque_lag_s == 0.0:
        ref_name = "the event-driven reference"
        out = plant_reference.simulate(
            params, applied[:n], 1.0 / cfg.loop.rate_hz, cfg.plant.q0_rad, cfg.plant.v0_rad_s
        )
        q_ref = np.array([q for q, _ in out])
    else:  # the event-driven reference has no drive lag: fall back to fine Moreau steps
        ref_name = f"{args.fine} substeps"
        q_ref = replay_positions(cfg, applied[:n], args.fine)
    err = np.max(np.abs(q_def - q_ref))
    per_count = cfg.encoder.counts_per_rev / (2 * math.pi)
    print(
        f"accuracy (open-loop replay of the applied torques, first {args.window:g} s): "
        f"{cfg.plant.substeps} substeps vs {ref_name}: max |dq| = {err:.3e} rad "
        f"({err * per_count:.2f} counts)"
    )
    fine = run_config(load_config(None, [*args.overrides, f"plant.substeps={args.fine}"]))
    qa, qb = res.log.column("q_rad"), fine.log.column("q_rad")
    print(
        f"accuracy (closed loop, {cfg.plant.substeps} vs {args.fine} substeps): max |dq| over the "
        f"first {args.window:g} s = {np.max(np.abs(qa[:n] - qb[:n])) * per_count:.1f} counts; "
        f"final position {qa[-1] * per_count:+.0f} vs {qb[-1] * per_count:+.0f} counts"
    )


if __name__ == "__main__":
    main()
