"""Lockstep speed per plant friction law and per compensator, and the dynamic laws' order.

Speed: the default closed loop (pd_fc, 1 kHz, the default substeps: 8 for the static
laws, the dynamic laws' own, 20 s from q0 = 0.5 rad) with
each friction law in the virtual arm, and each compensator (control law) against the
Stribeck and the LuGre arm; ``--repeats`` rounds, the cases interleaved within each
round (so a load change on this shared machine hits them alike); prints the median
real-time factor of each and its median ratio to the Stribeck arm of the same round.
Goal: LuGre at least 20x real time in the scalar loop.

Order: each dynamic law's plant, open loop under a 10 Hz torque sine (breakaway, slip,
reversals; 0.1 s), against the Radau reference (sim_plant/plant_reference.py) at
1, 2, 4, 8, 16 substeps per 1 ms: the largest position error and the order fitted to
it (2 = second order), at the default sigma0 = 1e4 and, for LuGre, at sigma0 = 1e5.

    python benchmarks/bench_friction_laws.py [--repeats 5] [--duration 20] [--no-order]
"""

from __future__ import annotations

import argparse
import math
import statistics
import time

import numpy as np

from rt_ctrl.app import run_config
from rt_ctrl.config import load_config
from rt_ctrl.sim_plant import plant_reference
from rt_ctrl.sim_plant.plant import Plant
from rt_ctrl.sim_plant.rig import plant_params

PLANT_LAWS = ("stribeck", "coulomb", "coulomb_viscous", "karnopp", "dahl", "lugre", "bliman_sorine")
COMPENSATORS = ("pd_fc", "pd_fc_rest", "lugre_fc")
STIFF = ("model.dynamic.sigma0_nm_rad=1e5", "model.dynamic.sigma1_nms_rad=51")


def cases() -> list[tuple[str, list[str]]]:
    out = [(f"plant {law:15s} pd_fc", [f"plant.friction_law={law}"]) for law in PLANT_LAWS]
    for arm in ("stribeck", "lugre"):
        for law in COMPENSATORS:
            out.append((f"{law:10s} vs {arm} arm", [f"plant.friction_law={arm}",
                                                     f"controller.law={law}"]))  # fmt: skip
    return out


def speed(repeats: int, duration: float) -> None:
    runs = cases()
    factors: dict[str, list[float]] = {name: [] for name, _ in runs}
    ratios: dict[str, list[float]] = {name: [] for name, _ in runs}
    for rnd in range(repeats):
        this: dict[str, float] = {}
        for name, over in runs:
            cfg = load_config(None, [*over, f"loop.duration_s={duration}"])
            t0 = time.perf_counter()
            res = run_config(cfg, keep_ticks=False)
            wall = time.perf_counter() - t0
            this[name] = res.ticks * res.period_s / wall
        base = this[runs[0][0]]
        for name in this:
            factors[name].append(this[name])
            ratios[name].append(this[name] / base)
        print(f"round {rnd + 1}/{repeats} done", flush=True)
    print(f"lockstep speed, {duration:g} s runs, median of {repeats} (x real time):")
    print(f"  {'case':34s} {'median':>8s} {'min':>7s} {'max':>7s} {'/ stribeck':>11s}")
    for name, _ in runs:
        f = factors[name]
        print(
            f"  {name:34s} {statistics.median(f):8.1f} {min(f):7.1f} {max(f):7.1f} "
            f"{statistics.median(ratios[name]):11.3f}"
        )


def order() -> None:
    torques = [0.7 * math.sin(2.0 * math.pi * k / 100) for k in range(100)]
    subs = np.array([1, 2, 4, 8, 16])
    print("integration order: max |q - q_ref| [rad] over 0.1 s of a 10 Hz torque sine, "
          "vs the Radau reference (rtol 1e-11)")  # fmt: skip
    print(f"  {'law':26s}" + "".join(f"{f'{n} sub':>11s}" for n in subs) + f"{'order':>8s}")
    for law, extra in (("dahl", ()), ("lugre", ()), ("lugre", STIFF), ("bliman_sorine", ())):
        cfg = load_config(None, [f"plant.friction_law={law}", "plant.friction_set=asymmetric",
                                 *extra])  # fmt: skip
        p = plant_params(cfg)
        ref = np.array(plant_reference.simulate_states(p, torques, 1e-3))[:, 0]
        err = []
        for n in subs:
            pl = Plant(p, substeps=int(n))
            q = []
            for u in torques:
                pl.advance(1e-3, u)
                q.append(pl.q)
            err.append(float(np.max(np.abs(np.array(q) - ref))))
        slope = -np.polyfit(np.log(subs), np.log(err), 1)[0]
        label = law + (" sigma0=1e5" if extra else "")
        print(f"  {label:26s}" + "".join(f"{e:11.2e}" for e in err) + f"{slope:8.2f}")


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--repeats", type=int, default=5)
    ap.add_argument("--duration", type=float, default=20.0)
    ap.add_argument("--no-order", action="store_true", help="skip the order against Radau")
    ap.add_argument("--no-speed", action="store_true", help="skip the lockstep speeds")
    a = ap.parse_args()
    if not a.no_order:
        order()
    if not a.no_speed:
        speed(a.repeats, a.duration)


if __name__ == "__main__":
    main()
