"""Fault campaign: every injected fault class against the controller, and what it did about it.

In process (always): the firmware and the CiA 402 driver against the virtual
rig over the in-process protocol stack (driver.kind sim_can, lockstep), one
short run per case, from q0 = 0.5 rad (the arm moving when the fault hits at
tick 300), with the fault plan of the case (docs/faults.md). Across processes
(``--cross-process``): ``sim-plant serve --mode wall --inject ...`` and
``rt-ctrl run --config configs/hil.yaml`` on the wall clock, through
sim_plant.serve.spawn.

Every figure is read from what the run reports, never assumed:

* detected: control ticks from the fault's first hit (the injector's record) to
  the first tick the firmware's log shows a latched fault; ``-`` if none latched.
  ``bad`` is the run's count of bad samples (tolerated, not latched); ``warn``
  the warnings it logged (in process: stdlib logging records >= WARNING; across:
  the controller's stderr lines saying "warn", tracebacks left out), the first
  shown below the table;
* zero after: ms from the first hit until the torque the drive applies is 0 and
  stays 0 (the injector watches the virtual rig); ``end`` if that only happened
  with the normal end of the run (the fault was not what stopped the torque);
  ``never`` if the torque was not 0 when the rig stopped (the arm's time is frozen
  in process when the rig stops answering: no SYNC, no time);
* |dq|: the arm's true position (the virtual plant) against the firmware's last
  position, in counts (131072 a turn);
* max|T|: the largest torque magnitude the drive applied during the run [Nm],
  ``!`` beyond controller.torque_limit_nm;
* exit: in process, what ``rt-ctrl run`` returns for that result (0 ok, 1 fault;
  an exception is shown by name: the CLI would print a traceback); across
  processes, the controller's real exit status; summary: whether a summary
  came back (in process: the RunResult was returned; across: the --json output).

    python benchmarks/fault_campaign.py [--cross-process] [--only SUBSTR] [--json FILE]
"""

from __future__ import annotations

import argparse
import contextlib
import csv
import json
import logging
import math
import subprocess
import sys
import tempfile
import time
from dataclasses import dataclass
from pathlib import Path
from typing import Any

from rt_ctrl.app import cia402_driver, run_config, stack_encoder_client
from rt_ctrl.config import load_config
from rt_ctrl.config.checks import plausible_step_counts
from rt_ctrl.errors import ConfigError, DriverInitError, RtCtrlError
from rt_ctrl.runtime.summary import exit_status, summarize
from rt_ctrl.sim_plant.can_stack import build_can_stack
from rt_ctrl.sim_plant.serve import spawn

ROOT = Path(__file__).resolve().parent.parent
HIL = ROOT / "configs" / "hil.yaml"
AT = 300  #: the tick faults start at (0.3 s into the control phase)
RUN_ON_S = 0.5  #: in process: the drive's own time after the run (a dead controller)
CPR = 131072


@dataclass(frozen=True)
class Case:
    name: str
    faults: tuple[str, ...]
    source: str = "drive"  #: driver.position_source
    overrides: tuple[str, ...] = ()  #: for both the rig and the controller
    prepare: str = ""  #: in process: a change to the rig before the run (PREPARE)
    benign: bool = False  #: nothing the controller can or need see: exit 0 is right


def _c(
    name: str,
    *faults: str,
    source: str = "drive",
    over: tuple[str, ...] = (),
    prepare: str = "",
    benign: bool = False,
) -> Case:
    at = tuple(f.replace("@", f"start={AT}") for f in faults)
    return Case(name, at, source, over, prepare, benign)


def _reset_turns(stack: Any) -> None:
    stack.encoder.turn_offset = -1  # the encoder's multi-turn count reset before the run


#: changes to the in-process rig before a run, by name
PREPARE = {"mt_reset": _reset_turns}
OFF = ("safety.cycle_counter_object=0",)  # a drive without a mappable cycle counter
#: the three objects of the drive's own reaction to a dead controller, turned off
REACTION_OFF = ("0x6007,value=0,size=2", "0x1400,sub=5,value=0,size=2", "0x1016,sub=1,value=0")


NEG = ("plant.q0_rad=-0.5",)  # the arm in turn -1: a multi-turn reset moves the reading a turn

CASES: list[Case] = [
    _c("none (plan never fires)", "can_lose:start=1000000", benign=True),
    _c("none (plan never fires)", "can_lose:start=1000000", source="encoder", benign=True),
    # encoder line
    _c("enc req 0x02->0x62 once", "enc_bit:@,dir=request,mask=0x60", source="encoder", over=NEG),
    _c("enc req bit noise 2%", "enc_bit:@,dir=request,rate=0.02,duration=0", source="encoder"),
    _c("enc reply bit noise 2%", "enc_bit:@,dir=reply,rate=0.02,duration=0", source="encoder"),
    _c(
        "enc line noise both 5% 2bit",
        "enc_bit:@,dir=both,rate=0.05,bits=2,duration=0",
        source="encoder",
        over=NEG,
    ),
    _c("enc req byte dropped", "enc_drop:@,dir=request", source="encoder"),
    _c("enc reply byte dropped", "enc_drop:@,dir=reply", source="encoder"),
    # CAN frames
    _c("TPDO lost once", "can_lose:@,cob=0x181"),
    _c("TPDO lost 5 in a row", "can_lose:@,cob=0x181,duration=5"),
    _c("TPDO lost 5 in a row", "can_lose:@,cob=0x181,duration=5", source="encoder"),
    _c("RPDO lost 20 in a row", "can_lose:@,cob=0x201,duration=20"),
    _c("SYNC lost 5 in a row", "can_lose:@,cob=0x080,duration=5"),
    _c("TPDO delayed 1 period, all", "can_delay:@,cob=0x181,periods=1,duration=0"),
    _c("TPDO delayed 20 periods", "can_delay:@,cob=0x181,periods=20"),
    _c("TPDO duplicated once", "can_dup:@,cob=0x181"),
    _c("TPDO duplicated once", "can_dup:@,cob=0x181", source="encoder"),
    _c("RPDO duplicated once", "can_dup:@,cob=0x201", benign=True),  # the same command twice
    _c("TPDO 1 bit garbled 1%", "can_garble:@,cob=0x181,bits=1,rate=0.01,duration=0"),
    _c("TPDO DLC 8->4 once", "can_garble:@,cob=0x181,bits=0,dlc=4"),
    _c("RPDO 1 bit garbled 1%", "can_garble:@,cob=0x201,bits=1,rate=0.01,duration=0"),
    # a second SYNC producer
    _c("extra SYNC burst of 20", "extra_sync:@,n=20"),
    _c("extra SYNC burst of 20", "extra_sync:@,n=20", source="encoder"),
    _c("extra SYNC at loop rate", "extra_sync:@,duration=0"),
    # a second tool writes drive objects
    _c("SDO 0x6060 = 0", "sdo_write:@,index=0x6060,value=0,size=1"),
    _c("SDO 0x6072 = 0", "sdo_write:@,index=0x6072,value=0,size=2"),
    _c(
        "SDO 0x6072=65535 0x6071=32767",
        "sdo_write:@,index=0x6072,value=65535,size=2",
        "sdo_write:@,index=0x6071,value=32767,size=2",
    ),
    _c(
        "SDO 0x6072/0x6071 + RPDO lost",  # the second tool's 0x6071 is not overwritten
        "sdo_write:@,index=0x6072,value=65535,size=2",
        "sdo_write:@,index=0x6071,value=32767,size=2",
        f"can_lose:start={AT - 1},cob=0x201",
    ),
    _c("SDO 0x6076 = 0xFFFFFFFF", "sdo_write:@,index=0x6076,value=0xFFFFFFFF"),
    _c("SDO 0x6007 = 0 (none)", "sdo_write:@,index=0x6007,value=0,size=2"),
    _c("SDO 0x1400.5 = 0", "sdo_write:@,index=0x1400,sub=5,value=0,size=2"),
    # the drive restarts
    _c("drive power cycle", "drive_restart:@,how=power"),
    _c("drive power cycle", "drive_restart:@,how=power", source="encoder"),
    _c("NMT reset node", "drive_restart:@,how=reset_node"),
    _c("NMT reset communication", "drive_restart:@,how=reset_comm"),
    # the rig dies
    _c("rig stops answering", "rig_dies:@,how=hang"),
    # issue 17: a wrong but valid encoder reading (the drive's 0x6064 beside it)
    _c("enc stuck", "enc_stuck:@", source="encoder"),
    _c("enc step +5000 (enc_offset)", "enc_offset:@,counts=5000", source="encoder"),
    _c("enc step -300 (enc_offset)", "enc_offset:@,counts=-300", source="encoder"),
    _c("enc drift +100/tick", "enc_drift:@,counts_per_tick=100", source="encoder"),
    _c("enc drift -7/tick", "enc_drift:@,counts_per_tick=-7", source="encoder"),
    _c(
        "enc mt reset before the run",
        "can_lose:start=1000000",
        source="encoder",
        over=NEG,
        prepare="mt_reset",
    ),
    # issue 17: a persistent step on the one source (plausibility that does not drift)
    _c("drive pos step +5000 (1 source)", "enc_offset:@,counts=5000,sensor=drive"),
    _c(
        "drive pos step +2000 (1 source)",
        "enc_offset:@,counts=2000,sensor=drive",
        over=("controller.max_bad_samples=10",),
    ),  # hil.yaml's tolerance
    # issue 17: freshness a replay cannot fool
    _c("TPDO1 replayed, age 20", "can_replay:@,cob=0x181,age=20"),
    _c("TPDO1 replayed, age 50", "can_replay:@,cob=0x181,age=50"),
    _c("TPDO1 replayed, age 20", "can_replay:@,cob=0x181,age=20", source="encoder"),
    _c("TPDO1 replayed, no counter", "can_replay:@,cob=0x181,age=35", over=OFF),
    _c("TPDO delayed 1 period, no counter", "can_delay:@,cob=0x181,periods=1,duration=0", over=OFF),
    # issue 17: the supervision's blind window, the torque off after a controller death
    _c("controller dies", "ctrl_dies:@"),
    _c(
        "controller dies, heartbeat only",
        "ctrl_dies:@",
        over=("driver.rpdo_deadline_ms=0", "safety.coast_travel_max_rad=2"),
    ),
    _c(
        "SDO reaction off + crash +2",
        *(f"sdo_write:@,index={o}" for o in REACTION_OFF),
        f"ctrl_dies:start={AT + 2}",
    ),
    _c(
        "0x6007 off behind bus + crash +10",
        "obj_change:@,index=0x6007,value=0",
        f"ctrl_dies:start={AT + 10}",
    ),
    _c(
        "0x6076 x4e6 behind bus + crash +10",
        "obj_change:@,index=0x6076,value=0xFFFFFFFF",
        f"ctrl_dies:start={AT + 10}",
    ),
    _c(
        "reaction off behind bus + crash +0",
        *(f"obj_change:@,index={o.replace(',size=2', '')}" for o in REACTION_OFF),
        "ctrl_dies:@",
    ),
]

CROSS_CASES: list[Case] = [
    _c("enc stuck", "enc_stuck:@", source="encoder"),
    _c("enc drift +100/tick", "enc_drift:@,counts_per_tick=100", source="encoder"),
    _c("TPDO1 replayed, age 20", "can_replay:@,cob=0x181,age=20"),
    _c("TPDO delayed 1 period, all", "can_delay:@,cob=0x181,periods=1,duration=0"),
    _c("controller dies", "ctrl_dies:@"),
    _c(
        "SDO reaction off + crash +2",
        *(f"sdo_write:@,index={o}" for o in REACTION_OFF),
        f"ctrl_dies:start={AT + 2}",
    ),
    _c("none (plan never fires)", "can_lose:start=1000000"),
    _c("enc req 0x02->0x62 once", "enc_bit:@,dir=request,mask=0x60", source="encoder", over=NEG),
    _c("TPDO lost 5 in a row", "can_lose:@,cob=0x181,duration=5"),
    _c("TPDO duplicated once", "can_dup:@,cob=0x181"),
    _c("TPDO DLC 8->4 once", "can_garble:@,cob=0x181,bits=0,dlc=4"),
    _c("extra SYNC burst of 20", "extra_sync:@,n=20"),
    _c("SDO 0x6060 = 0", "sdo_write:@,index=0x6060,value=0,size=1"),
    _c("SDO 0x6076 = 0xFFFFFFFF", "sdo_write:@,index=0x6076,value=0xFFFFFFFF"),
    _c("drive power cycle", "drive_restart:@,how=power"),
    _c("NMT reset node", "drive_restart:@,how=reset_node"),
    _c("rig stops answering", "rig_dies:@,how=hang"),
    _c("rig process exits", "rig_dies:@,how=exit"),
    _c("rig process killed", "rig_dies:@,how=kill"),
]


# ---------------------------------------------------------------------- measuring


def _detected(fault_col: list[float], hit: int | None, faulted: bool = False) -> Any:
    """Ticks from the first hit to the tick that latched the fault.

    Log row i is the rig's tick i: every control tick the loop runs sends one SYNC
    (a tick the realtime clock skipped has neither a row nor a SYNC). A fault the
    driver raises from a tick's read ends the run before that tick has a row: then
    the fault belongs to the tick after the last row.
    """
    if hit is None:
        return "-"
    for i, f in enumerate(fault_col):
        if f:
            return i - hit
    return len(fault_col) - hit if faulted else "-"


def _true_q(rep: dict[str, Any], tick: int, fallback: float | None) -> float | None:
    """The arm's true position at the SYNC of ``tick`` (the rig's record), else ``fallback``."""
    for t, q in rep.get("q_at_ticks", []):
        if t == tick:
            return q
    return fallback


def _zero_after(
    rep: dict[str, Any], control_ticks: int, period: float, faulted: bool, gone: str = "never"
) -> str:
    t0, z = rep.get("first_hit_t_s"), rep.get("zero_torque_since_t_s")
    hit = rep.get("first_hit_tick")
    if t0 is None or hit is None:
        return "-"
    if z is None:
        return gone
    ms = max(0.0, z - t0) * 1e3
    # no fault latched and the torque went to 0 only with the run's own end (its last
    # ticks, or the stop after it): the fault was not what stopped the torque
    if not faulted and ms >= (control_ticks - 1 - hit) * period * 1e3 - 1.5:
        return f"end ({ms:.0f})"
    return f"{ms:.1f}"


class _Events(logging.Handler):
    """Warnings and errors the run logs (a detection may be an event, not a fault)."""

    def __init__(self) -> None:
        super().__init__(logging.WARNING)
        self.messages: list[str] = []

    def emit(self, record: logging.LogRecord) -> None:
        self.messages.append(f"{record.name}: {record.getMessage()}"[:150])


def run_in_process(case: Case, duration_s: float, seed: int) -> dict[str, Any]:
    over = [
        "driver.kind=sim_can",
        f"driver.position_source={case.source}",
        f"loop.duration_s={duration_s}",
        f"inject.faults={';'.join(case.faults)}",
        f"inject.seed={seed}",
        *case.overrides,
    ]
    cfg = load_config(None, over)
    stack = build_can_stack(cfg)
    if case.prepare:
        PREPARE[case.prepare](stack)
    inj = stack.injector
    assert inj is not None
    row: dict[str, Any] = {"case": case.name, "source": case.source, "faults": list(case.faults)}
    period = 1.0 / cfg.loop.rate_hz
    events = _Events()
    root = logging.getLogger()
    root.addHandler(events)
    try:
        res = run_config(
            cfg, cia402_driver(cfg, stack.controller_bus, stack_encoder_client(cfg, stack))
        )
    except ConfigError as exc:
        row.update(exit="2", summary="no", reason=f"ConfigError: {exc}")
        res = None
    except DriverInitError as exc:
        row.update(exit="3", summary="no", reason=f"DriverInitError: {exc}")
        res = None
    except RtCtrlError as exc:
        row.update(exit="1", summary="no", reason=f"{type(exc).__name__}: {exc}")
        res = None
    except Exception as exc:  # what the CLI would show as a traceback
        row.update(exit=f"tb {type(exc).__name__}", summary="no", reason=f"{exc}")
        res = None
    finally:
        root.removeHandler(events)
    row["warnings"] = len(events.messages)
    if events.messages:
        row["first_warning"] = events.messages[0]
    q_run_end = stack.rig.plant.q
    at_ticks = {"q_at_ticks": [list(x) for x in inj.q_at_ticks]}  # the run's, not run_on's
    inj.run_on(RUN_ON_S)  # the drive's own time goes on: its reaction to a dead controller
    rep = inj.report()
    # a change made before the run is there from the start: one hit
    row.update(hits=sum(rep["hits"]) + bool(case.prepare), max_torque_nm=rep["max_torque_nm"])
    row["limit_nm"] = cfg.controller.torque_limit_nm
    row["benign"] = case.benign
    row["margin_counts"] = plausible_step_counts(cfg)
    if res is not None:
        s = summarize(res, cfg.encoder.counts_per_rev)
        row.update(exit=str(exit_status(s, res.enabled)), summary="yes", bad=s["bad_samples"])
        row["reason"] = s["fault_reason"] or ""
        log = res.log
        row["detected"] = _detected(
            list(log.column("fault")), rep["first_hit_tick"], bool(s["fault"])
        )
        q_fw = float(log.column("q_rad")[-1]) if log.n else float("nan")
        q_true = _true_q(at_ticks, log.n - 1, q_run_end)  # frozen rig: its last state
        row["dq_counts"] = (q_true - q_fw) / (2 * math.pi) * CPR
        # where the arm is once the drive's own time ran on, against the last belief
        row["end_dq_counts"] = (stack.rig.plant.q - q_fw) / (2 * math.pi) * CPR
        # in process the rig's time is its SYNCs: with none coming, it stands still
        gone = "frozen" if inj.dead or stack.drive.syncs == inj.syncs else "never"
        row["zero_after"] = _zero_after(rep, res.ticks, period, bool(s["fault"]), gone)
    else:
        row.update(detected="?", bad="?", dq_counts=float("nan"), zero_after="?")
    row["q_true_rad"] = stack.rig.plant.q
    row["det"] = _det(row)
    return row


def _det(row: dict[str, Any]) -> str:
    """Did the controller notice (a fault, a bad sample, any exit but 0)? yes / no / -."""
    if row.get("hits", 0) == 0:
        return "-"
    noticed = row.get("exit") not in ("0", None) or row.get("bad") not in (0, "?", None)
    return "yes" if noticed else ("ok" if row.get("benign") else "NO")


def _events(path: Path) -> list[dict[str, Any]]:
    if not path.exists():
        return []
    out = []
    for line in path.read_text().splitlines():
        with contextlib.suppress(ValueError):  # a line cut short by a kill
            out.append(json.loads(line))
    return out


def _outside_tracebacks(text: str) -> list[str]:
    """The lines of text that are not part of a Python traceback (those show in exit)."""
    out, inside = [], False
    for line in text.splitlines():
        if line.startswith("Traceback (most recent call last)"):
            inside = True
        elif inside:
            inside = line.startswith((" ", "\t"))  # the first line not indented: the exception
        else:
            out.append(line)
    return out


def run_cross_process(case: Case, duration_s: float, seed: int, keep: Path) -> dict[str, Any]:
    work = Path(tempfile.mkdtemp(prefix="fault-xproc-", dir=keep))
    status = work / "status.jsonl"
    inject: list[str] = []
    for f in case.faults:
        inject += ["--inject", f]
    sets: list[str] = []
    for o in case.overrides:
        sets += ["--set", o]
    rig_args = (*inject, "--inject-seed", str(seed), *sets)
    row: dict[str, Any] = {"case": case.name, "source": case.source, "faults": list(case.faults)}
    proc, paths = spawn(HIL, work, "wall", status_file=status, extra_args=rig_args)
    log = work / "run.csv"
    try:
        cmd = [
            sys.executable, "-m", "rt_ctrl", "run", "--config", str(HIL),
            "--set", f"driver.can.channel={paths['can_link']}",
            "--set", f"driver.encoder.port={paths['encoder_link']}",
            "--set", f"driver.position_source={case.source}",
            *sets, "--duration", str(duration_s), "--json", "--log", str(log),
        ]  # fmt: skip
        try:
            out = subprocess.run(cmd, cwd=ROOT, capture_output=True, text=True, timeout=60)
            row["exit"] = str(out.returncode)
            stdout, stderr = out.stdout, out.stderr
        except subprocess.TimeoutExpired as exc:
            row["exit"] = "timeout"
            stdout = (exc.stdout or b"").decode(errors="replace")
            stderr = (exc.stderr or b"").decode(errors="replace")
    finally:
        if proc.poll() is None:
            proc.terminate()
        try:
            proc.wait(10)
        except subprocess.TimeoutExpired:
            proc.kill()
    row["rig_exit"] = proc.returncode
    warned = [x for x in _outside_tracebacks(stderr) if "warn" in x.lower()]
    row["warnings"] = len(warned)
    if warned:
        row["first_warning"] = warned[0][:150]
    try:
        s = json.loads(stdout)
        row.update(summary="yes", bad=s["bad_samples"], reason=s["fault_reason"] or "")
    except ValueError:
        s = None
        tail = stderr.strip().splitlines()[-1:] or [""]
        row.update(summary="no", bad="?", reason=f"stderr: {tail[0][:120]}")
    ev = _events(status)
    reps = [e for e in ev if e.get("event") == "inject_report"]
    rep = reps[-1] if reps else {}
    exits = [e for e in ev if e.get("event") == "exit"]
    row.update(hits=sum(rep.get("hits", [])), max_torque_nm=rep.get("max_torque_nm", float("nan")))
    row["limit_nm"] = load_config(HIL).controller.torque_limit_nm
    q_true = exits[-1]["q_rad"] if exits else rep.get("q_rad")
    row["q_true_rad"] = q_true
    period = 1.0 / load_config(HIL).loop.rate_hz
    rows = []
    if log.exists():
        with open(log, encoding="utf-8") as fh:
            rows = list(csv.DictReader(fh))
    if rows and q_true is not None:
        q_at = _true_q(rep, len(rows) - 1, None)
        row["dq_exact"] = q_at is not None  # else: the rig's last position (it went on moving)
        q_at = q_true if q_at is None else q_at
        row["dq_counts"] = (q_at - float(rows[-1]["q_rad"])) / (2 * math.pi) * CPR
        row["detected"] = _detected([float(r["fault"]) for r in rows], rep.get("first_hit_tick"))
    else:
        row.update(dq_counts=float("nan"), detected="?")
    ticks = s["ticks"] if s else len(rows)
    faulted = bool(s["fault"]) if s else row["exit"] != "0"
    gone = "rig gone" if rep.get("dead") and "how=hang" not in ";".join(case.faults) else "never"
    row["zero_after"] = _zero_after(rep, ticks, period, faulted, gone) if rep else "?"
    if rows and q_true is not None:  # the rig's last position: it went on after the run
        row["end_dq_counts"] = (q_true - float(rows[-1]["q_rad"])) / (2 * math.pi) * CPR
    row["benign"] = case.benign
    row["margin_counts"] = plausible_step_counts(load_config(HIL))
    row["det"] = _det(row)
    return row


# ---------------------------------------------------------------------- the table


COLS = (
    ("case", 34, "fault"),
    ("source", 7, "source"),
    ("hits", 5, "hits"),
    ("det", 4, "det"),
    ("detected", 8, "ticks"),
    ("bad", 4, "bad"),
    ("warnings", 5, "warn"),
    ("zero_after", 11, "zero after"),
    ("dq_counts", 9, "|dq| cnt"),
    ("end_dq_counts", 9, "end |dq|"),
    ("max_torque_nm", 11, "max|T| Nm"),
    ("exit", 7, "exit"),
    ("summary", 7, "summary"),
)


def _fmt(key: str, row: dict[str, Any]) -> str:
    v = row.get(key, "?")
    if key in ("dq_counts", "end_dq_counts"):
        approx = "" if row.get("dq_exact", True) else "~"
        ok = isinstance(v, (int, float)) and v == v
        return f"{approx}{abs(v):.0f}" if ok else "?"
    if key == "max_torque_nm":
        if v is None or v != v:
            return "?"
        flag = "!" if v > row["limit_nm"] + 1e-9 else ""
        return f"{v:.4g}{flag}"
    return str(v)


def print_table(title: str, rows: list[dict[str, Any]]) -> None:
    print(title)
    print("  ".join(h.ljust(w) for _, w, h in COLS))
    for r in rows:
        print("  ".join(_fmt(k, r).ljust(w) for k, w, _ in COLS))
    print()
    print(verdict(rows))
    print()
    for i, r in enumerate(rows, 1):
        if r.get("reason"):
            print(f"  [{i}] {r['case']} ({r['source']}): {r['reason'][:150]}")
        if r.get("first_warning"):
            print(f"  [{i}] logged: {r['first_warning']}")
    print()


def verdict(rows: list[dict[str, Any]]) -> str:
    """The goals: none undetected, |dq| within the plausibility margin, a non-zero exit
    wherever a fault hit (unless it is benign)."""
    hit = [r for r in rows if r.get("hits", 0) and not r.get("benign")]
    undetected = [r["case"] for r in hit if r.get("det") == "NO"]
    zero_exit = [r["case"] for r in hit if r.get("exit") == "0"]
    beyond = [
        f"{r['case']} ({abs(r['dq_counts']):.0f} > {r['margin_counts']:.0f})"
        for r in rows
        if r.get("margin_counts") and r.get("dq_counts") == r.get("dq_counts")
        and abs(r["dq_counts"]) > r["margin_counts"]
    ]  # fmt: skip
    return (
        f"goals: {len(hit)} cases where a fault hit; undetected {len(undetected)}"
        f"{': ' + ', '.join(undetected) if undetected else ''}; exit 0 {len(zero_exit)}"
        f"{': ' + ', '.join(zero_exit) if zero_exit else ''}; |dq| beyond the plausibility "
        f"margin (a tick's plausible step) {len(beyond)}"
        f"{': ' + ', '.join(beyond) if beyond else ''}"
    )


def main(argv: list[str] | None = None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--cross-process", action="store_true", help="also run across processes")
    ap.add_argument("--duration", type=float, default=2.0, help="in-process run length [s]")
    ap.add_argument("--cross-duration", type=float, default=1.5, help="cross-process [s]")
    ap.add_argument("--seed", type=int, default=1, help="the plans' seed")
    ap.add_argument("--only", metavar="SUBSTR", help="only cases whose name contains SUBSTR")
    ap.add_argument("--json", metavar="FILE", help="write every row as JSON here")
    args = ap.parse_args(argv)
    want = [c for c in CASES if not args.only or args.only in c.name]
    t0 = time.perf_counter()
    rows = [run_in_process(c, args.duration, args.seed) for c in want]
    wall = time.perf_counter() - t0
    print_table(
        f"in process (sim_can, lockstep, {args.duration:g} s, faults from tick {AT}, "
        f"seed {args.seed}; {wall:.1f} s wall)",
        rows,
    )
    out = {"in_process": rows}
    if args.cross_process:
        keep = Path(tempfile.mkdtemp(prefix="fault-campaign-"))
        want = [c for c in CROSS_CASES if not args.only or args.only in c.name]
        t0 = time.perf_counter()
        xrows = [run_cross_process(c, args.cross_duration, args.seed, keep) for c in want]
        wall = time.perf_counter() - t0
        print_table(
            f"across processes (sim-plant serve --mode wall + rt-ctrl run configs/hil.yaml, "
            f"{args.cross_duration:g} s; {wall:.1f} s wall; files in {keep})",
            xrows,
        )
        out["cross_process"] = xrows
    if args.json:
        Path(args.json).write_text(json.dumps(out, indent=1, default=str) + "\n")
    return 0


if __name__ == "__main__":
    sys.exit(main())
