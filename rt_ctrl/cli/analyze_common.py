"""Shared pieces of ``rt-ctrl analyze``: options, config loading, units, the firmware run."""

from __future__ import annotations

import argparse
import math
from typing import Any

import numpy as np

from rt_ctrl.analysis.behaviour import classify as classify_behaviour
from rt_ctrl.analysis.behaviour import window_stats
from rt_ctrl.analysis.critical_gain import verdict_gain  # noqa: F401  (used by the commands)
from rt_ctrl.analysis.equilibrium import ClosedLoopParams
from rt_ctrl.app import run_config
from rt_ctrl.cli.args import add_config_args, config_from_args
from rt_ctrl.config import Config, apply_overrides
from rt_ctrl.errors import ConfigError, LawError
from rt_ctrl.record.csv_table import write_records
from rt_ctrl.simulation import continuous as cl

EXIT_OK, EXIT_CHECK = 0, 1

#: Swept parameters: the config key each one overrides.
PARAM_KEYS = {
    "L": "controller.L",
    "r": "controller.r",
    "kp": "controller.kp",
    "kd": "controller.kd",
}

MODEL_NOTE = (
    "The closed loop (docs/model.md): J q'' + b q' = u - Ff(q'), stiction set-valued at q' = 0; "
    "u = -kp q - kd qhat + r Ffhat(qhat); qhat from the reduced-order observer with gain L. "
    "x1 = q - q_ref = q (q_ref = 0; the error q_ref - q of rt-ctrl run is -x1), x2 = qhat, "
    "x3 = q' - qhat."
)

JSON_KEYS = {
    "critical-gain": "inertia_kgm2, sets[{name, beta, lambda_nms_rad, lambda_closed_form_nms_rad, "
    "speed_at_min_rad_s, b_nms_rad, critical_gain_per_s, critical_gain_closed_form_per_s}], "
    "L_per_s, observer_b_nms_rad, decay_rate_per_s, verdict_set, critical_gain_per_s, "
    "margin_per_s, margin_percent, above",
    "equilibrium": "params, k_s, counts_per_rev, positive/negative{x2_intervals_rad_s, "
    "x1_min_rad, x1_max_rad, stiction_nm}, max_abs_x1_rad, max_abs_x1_counts, origin_only, "
    "no_compensation{max_abs_x1_rad, max_abs_x1_counts}, firmware{..., final_error_rad, "
    "final_error_counts (q_ref - q), continuous{...}} with --firmware",
    "sweep": "param, params, counts_per_rev, rows[{value, x1_min_rad, x1_max_rad, "
    "x1_inner_neg_rad, x1_inner_pos_rad, max_abs_x1_rad, max_abs_x1_counts, "
    "x1_min_nocomp_rad, x1_max_nocomp_rad, max_abs_x1_nocomp_rad}]",
    "bifurcation": "param, params, step_s, transient_s, record_s, q0_rad[], rows[{value, label, "
    "amplitude_rad, amplitude_counts, period_s, stick_fraction, rest_min_rad, rest_max_rad, "
    "n_cycling, n_rest, set_x1_min_rad, set_x1_max_rad, rest_in_set, firmware{...}}], wall_s",
}


# --------------------------------------------------------------------------- shared


def common_args(p: argparse.ArgumentParser, gains: bool = True) -> None:
    add_config_args(p, "YAML run configuration (default: built-in)")
    if gains:
        p.add_argument("--kp", type=float, help="proportional gain kp [Nm/rad] (controller.kp)")
        p.add_argument("--kd", type=float, help="derivative gain kd [Nm s/rad] (controller.kd)")
        p.add_argument("--L", type=float, help="observer gain L [1/s] (controller.L)")
        p.add_argument("--r", type=float, help="compensation scale r [-] (controller.r)")
    p.add_argument("--json", action="store_true", help="print one JSON object (keys: see epilog)")


def analysis_config(args: argparse.Namespace, extra: tuple[str, ...] = ()) -> Config:
    gains = []
    for name in ("kp", "kd", "L", "r"):
        value = getattr(args, name, None)
        if value is not None and not (name == "L" and value == 0.0):
            gains.append(f"{PARAM_KEYS[name]}={value!r}")
    return config_from_args(args, [*gains, *extra])


#: the control law the seed's theory and its continuous loop are about
THEORY_LAW = "pd_fc"


def theory_covers(cfg: Config) -> bool:
    """The seed's theory (and the continuous loop) covers ``cfg``: pd_fc on Stribeck-type
    friction laws (stribeck, coulomb, coulomb_viscous) for plant and compensator."""
    return (
        cfg.controller.law == THEORY_LAW
        and cfg.plant_friction().stribeck_branches() is not None
        and cfg.compensator_friction().stribeck_branches() is not None
    )


def analysis_params(cfg: Config, args: argparse.Namespace, tool: str = "") -> ClosedLoopParams:
    """The closed loop of ``cfg``; ``--L 0`` (the analysis allows L >= 0) applied here.

    The run configuration needs L > 0 (the firmware's observer); the formulas and the
    simulators of the analysis take L = 0, so --L 0 bypasses the file's check. Any
    other control law than pd_fc is refused with one line naming ``tool``.
    """
    if cfg.controller.law != THEORY_LAW:
        raise LawError(
            f"controller.law: rt-ctrl analyze {tool or 'this tool'} is the seed's theory of "
            f"{THEORY_LAW} and its continuous loop, not {cfg.controller.law}; "
            "rt-ctrl analyze simulate (--method law) and bifurcation run any law"
        )
    L0 = 0.0 if getattr(args, "L", None) == 0.0 else None
    return ClosedLoopParams.from_config(cfg, L=L0)


def no_firmware_at_zero_gain(p: ClosedLoopParams) -> None:
    if p.L == 0.0:
        raise ConfigError("--L", "controller.L", "the firmware needs L > 0 (got --L 0)")


#: The simulators behind ``--method``: the continuous loop at a fixed step, its
#: event-driven reference, and any law stepped against the exact plant.
METHODS = ("moreau", "exact", "law")


def method_arg(p: argparse.ArgumentParser) -> None:
    p.add_argument(
        "--method",
        choices=METHODS,
        help="moreau: vectorised time stepping of the continuous loop (fast, the default for "
        "pd_fc); exact: its event-driven reference rt_ctrl/simulation/exact.py (slower, no "
        "step); law: any control and friction law stepped against the exact plant "
        "(rt_ctrl/simulation/law_loop.py; the default for the laws the theory does not cover)",
    )


def choose_method(cfg: Config, asked: str | None, default: str) -> str:
    """``asked``, or ``default`` where the theory covers ``cfg`` and ``law`` where not;
    a continuous-loop method asked for a law it does not cover is refused (LawError)."""
    covered = theory_covers(cfg)
    if asked is None:
        return default if covered else "law"
    if asked != "law" and not covered:
        raise LawError(
            f"--method {asked}: the continuous loop is the seed's {THEORY_LAW} on a "
            f"Stribeck-type friction law, not controller.law {cfg.controller.law} with "
            f"{cfg.plant.friction_law} / {cfg.controller.friction_law}; use --method law"
        )
    return asked


def simulate_cases(method: str, p: ClosedLoopParams, step_s: float, **kw: Any) -> cl.SimResult:
    """Run the cases with the chosen simulator (the same statistics either way)."""
    if method == "exact":
        from rt_ctrl.simulation import exact

        return exact.simulate(p, **kw)
    return cl.simulate(p, step_s=step_s, **kw)


def to_counts(cfg: Config, rad: float) -> float:
    return rad * cfg.encoder.counts_per_rev / (2.0 * math.pi)


def config_gains(cfg: Config) -> dict[str, float]:
    """kp, kd, L, r of the configuration (the shared gains, whichever law reads them)."""
    c = cfg.controller
    return {"kp": c.kp, "kd": c.kd, "L": c.L, "r": c.r}


def gains_of(p: ClosedLoopParams) -> dict[str, float]:
    return {"kp": p.kp, "kd": p.kd, "L": p.L, "r": p.r}


def sweep_values(args: argparse.Namespace) -> np.ndarray:
    if args.steps < 1:
        raise ConfigError("--steps", "steps", f"expected an integer >= 1, got {args.steps}")
    if args.steps == 1:
        return np.array([args.start])
    return np.linspace(args.start, args.stop, args.steps)


def check_value(cfg: Config, param: str, value: float) -> None:
    # Validate every swept value like the file would (r >= 0, ...); L = 0 is allowed
    # in the analysis (the thesis' Fig. 4.4 starts there), the firmware needs L > 0.
    if param == "L" and value == 0.0:
        return
    apply_overrides(cfg, [f"{PARAM_KEYS[param]}={float(value)!r}"])


def finite(x: float) -> float | None:
    return None if x is None or not math.isfinite(x) else float(x)


def fmt(x: float, spec: str = ".5g") -> str:
    return "-" if x is None or (isinstance(x, float) and math.isnan(x)) else format(x, spec)


def sweep_args(p: argparse.ArgumentParser, default_param: str, choices: tuple[str, ...]) -> None:
    p.add_argument("--param", choices=choices, default=default_param, help="swept parameter")
    p.add_argument(
        "--from", dest="start", type=float, required=True, metavar="A", help="first value"
    )
    p.add_argument("--to", dest="stop", type=float, required=True, metavar="B", help="last value")
    p.add_argument("--steps", type=int, default=50, metavar="N", help="values (default 50)")
    p.add_argument("--csv", metavar="FILE.csv", help="write the rows as CSV")
    p.add_argument("--png", metavar="FILE.png", help="plot them")


def firmware_run(cfg: Config, duration_s: float, transient_s: float) -> dict[str, Any]:
    """Run the firmware against the virtual plant and reduce its log like the simulator's."""
    if cfg.reference.kind != "hold":
        raise ConfigError("--firmware", "reference.kind", "the analysis needs a hold reference")
    cfg = apply_overrides(cfg, [f"loop.duration_s={float(duration_s)!r}"])
    res = run_config(cfg)
    log = res.log
    t = log.column("t_s")
    x1 = log.column("q_rad") - log.column("q_ref_rad")
    counts = log.column("counts")
    rpc = 2.0 * math.pi / cfg.encoder.counts_per_rev
    # a tick without a count change is a stuck tick; the first has no predecessor
    stuck = np.concatenate([[False], np.diff(counts) == 0])
    stats = window_stats(t, x1, stuck, transient_s)
    # the one classifier of the simulators, at the firmware's resolution (1 count)
    label = str(classify_behaviour(stats, origin_tol_rad=rpc)[()])
    rec = t >= transient_s if transient_s < t[-1] else np.ones_like(t, dtype=bool)
    cr = counts[rec]
    tail = cr[-max(1, len(cr) // 10) :]
    at_rest = label in (cl.ORIGIN, cl.EQUILIBRIUM_SET)
    x1r = x1[rec]
    period = float(stats.period_s[()])
    return {
        "rate_hz": cfg.loop.rate_hz,
        "counts_per_rev": cfg.encoder.counts_per_rev,
        "duration_s": float(t[-1] + res.period_s),
        "final_x1_rad": float(x1[-1]),
        "final_x1_counts": float(x1[-1] / rpc),
        # the error of rt-ctrl run's summary: q_ref - q, counts an integer (the encoder's)
        "final_error_rad": float(-x1[-1]) + 0.0,
        "final_error_counts": round(float(-x1[-1] / rpc)),
        "label": label,
        "amplitude_rad": float(stats.amplitude_rad[()]) if not at_rest else float(abs(x1r[-1])),
        "ptp_counts_last_tenth": int(tail.max() - tail.min()),
        "period_s": period if math.isfinite(period) else None,
        "stick_fraction": float(stats.stick_fraction[()]),
        "fault": None if not res.fault else res.fault.name,
    }


def write_csv(path: str, rows: list[dict]) -> None:
    """The rows of a sweep or diagram (the nested ``firmware`` results left out)."""
    write_records(path, rows, "--csv", skip=("firmware",))
