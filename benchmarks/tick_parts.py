"""Where a lockstep tick's time goes: each part replayed alone on the inputs of a real run.

    python benchmarks/tick_parts.py [--cases rest,moving,stack] [--repeats 5]

Per case (ab_speed.py's three, shortened: rest 60 s, moving 20 s, stack 5 s) one
``run_config`` gives the whole tick (CPU per tick of the run, and the loop's wall time
per tick); then each part runs alone, fed the run's own recorded inputs, and its CPU
time per tick is printed (the least of ``--repeats`` rounds: the figure least blurred by
other load):

* ``firmware.step``: the shell, the law and the reference on the recorded raw counts;
  inside it ``safety.take_sample`` (the intake: plausibility, unwrap, stuck sensor),
  ``law.update`` (pd_fc: observer and compensation) and ``reference``;
* ``driver read+write``: the driver on the recorded commands (for ``sim``: the rig,
  the plant and the encoder behind the driver interface; for ``sim_can``: the whole
  protocol stack, CANopen codec, hub, virtual drive and plant), and for ``sim`` the rig
  and the plant's ``advance`` alone;
* ``record tick``: the recorder's tick on the recorded rows (chunk hand-overs and the
  scorecard's metrics included).

What the parts leave of the whole is the loop itself (clock, the calls between the
parts). The replay of a part gives it the same inputs, so it does the same work, but
not in the same cache state as inside the loop: the parts need not add up exactly.
PYTHONPATH can point at another revision's package tree (.ci/package_tree.sh) to
measure it the same way.
"""

from __future__ import annotations

import argparse
import time
from collections.abc import Callable

from ab_speed import CASES as AB_CASES  # the same directory: run as a script

from rt_ctrl.app import run_config
from rt_ctrl.app.run import make_driver, make_recorder
from rt_ctrl.config import load_config
from rt_ctrl.control.firmware import Firmware
from rt_ctrl.runtime.loop import tick_layout
from rt_ctrl.sim_plant.rig import build_rig

#: ab_speed.py's cases, shortened (a later duration overrides the earlier one)
SHORT_S = {"rest": 60, "moving": 20, "stack": 5}
CASES = {name: [*sets, f"loop.duration_s={SHORT_S[name]}"] for name, sets in AB_CASES.items()}

cpu = time.process_time


def parts(case: str) -> dict[str, float]:
    """One round: the CPU time per tick [s] of the whole run and of each part alone."""
    sets = CASES[case]
    cfg = load_config(None, sets)
    out: dict[str, float] = {}
    c0 = cpu()
    r = run_config(cfg)
    ticks = r.log.ticks
    n = len(ticks)
    out["whole run (CPU)"] = (cpu() - c0) / n
    out["the loop (wall)"] = r.wall_s / n
    raw = [int(x) for x in ticks["raw_counts"]]
    tt = [float(x) for x in ticks["t_s"]]
    uu = [float(x) for x in ticks["u_nm"]]
    qq = [float(x) for x in ticks["q_rad"]]
    qr = [float(x) for x in ticks["q_ref_rad"]]

    step = Firmware.from_config(cfg).step
    c0 = cpu()
    for i in range(n):
        step(raw[i], tt[i])
    out["firmware.step"] = (cpu() - c0) / n

    s = Firmware.from_config(cfg).safety  # the intake, with the recorded command
    take = s.take_sample
    c0 = cpu()
    for i in range(n):
        take(raw[i], tt[i])
        s.u = uu[i]
    c1 = cpu()
    for i in range(n):
        s.u = uu[i]
    out["  safety.take_sample"] = ((c1 - c0) - (cpu() - c1)) / n

    law = Firmware.from_config(cfg).law
    upd = law.update
    law.reset(qq[0], 0.0)
    c0 = cpu()
    upd(qq[0], qr[0], tt[0], 0.0)
    for i in range(1, n):
        upd(qq[i], qr[i], tt[i], tt[i] - tt[i - 1])
    out["  law.update"] = (cpu() - c0) / n

    ref = Firmware.from_config(cfg)._ref
    c0 = cpu()
    for i in range(n):
        ref(tt[i])
    out["  reference"] = (cpu() - c0) / n

    period = 1.0 / cfg.loop.rate_hz
    drv = make_driver(cfg)
    drv.open()
    k = 0
    while True:
        drv.read(k * period, cfg.loop.read_timeout_s)
        if drv.enable_step(k * period):
            break
        k += 1
    read, write, timeout = drv.read, drv.write, cfg.loop.read_timeout_s
    c0 = cpu()
    for i in range(n):
        write(uu[i])
        read((k + i + 1) * period, timeout)
    out["driver read+write"] = (cpu() - c0) / n
    drv.close()
    if cfg.driver.kind == "sim":
        rig = build_rig(cfg)
        sync, command = rig.sync, rig.command
        c0 = cpu()
        for i in range(n):
            command(uu[i])
            sync((i + 1) * period)
        out["  rig (plant + encoder)"] = (cpu() - c0) / n
        adv = build_rig(cfg).plant.advance
        c0 = cpu()
        for i in range(n):
            adv(period, uu[i - 1] if i else 0.0)
        out["    plant.advance"] = (cpu() - c0) / n

    fw = Firmware.from_config(cfg)
    rec, _ = make_recorder(cfg, layout=tick_layout(fw))
    tick: Callable[..., None] = rec.ticker(fw.law, [sg.attr for sg in fw.signals])
    n_core = len(ticks.dtype.names) - len(fw.signals)
    rows = [tuple(x.item() for x in row)[:n_core] for row in ticks]
    c0 = cpu()
    for row in rows:
        tick(*row)
    rec.flush()
    out["record tick"] = (cpu() - c0) / n
    return out


def main() -> int:
    ap = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    ap.add_argument("--cases", default=",".join(CASES))
    ap.add_argument("--repeats", type=int, default=5)
    args = ap.parse_args()
    for case in args.cases.split(","):
        cfg = load_config(None, [*CASES[case], "loop.duration_s=0.001"])
        run_config(cfg)  # imports, caches, the compiled kernel's load
        best: dict[str, float] = {}
        for _ in range(args.repeats):
            for name, v in parts(case).items():
                best[name] = min(best.get(name, v), v)
        print(f"{case}: us per tick, least of {args.repeats} rounds")
        for name, v in best.items():
            print(f"  {name:30s} {v * 1e6:7.2f}")
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
