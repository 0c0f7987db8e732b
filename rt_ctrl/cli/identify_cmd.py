"""``rt-ctrl identify``: friction and inertia of the arm through the configured driver.

A thin wrapper over :func:`rt_ctrl.app.identify.identify` and :func:`rt_ctrl.app.identify.refit`
(docs/identify.md). Exit status: 0 identified; 1 an experiment ended early (a limit,
a fault, Ctrl-C), the fit refused its data, or ticks were skipped or samples missing
(the results are still written); 2 bad configuration or usage; 3 the drive could
not be brought up.
"""

from __future__ import annotations

import argparse
import json
import sys
from pathlib import Path

import yaml

from rt_ctrl.cli.args import add_config_args, config_from_args
from rt_ctrl.errors import ConfigError
from rt_ctrl.identify.plan import EXPERIMENTS, Plan, plan_from_mapping, quick_plan

HELP = "identify the arm's friction and inertia (breakaway, constant-velocity, inertia)"


def register(sub: argparse._SubParsersAction) -> None:
    p = sub.add_parser(
        "identify",
        help=HELP,
        description=(
            "Run the identification experiments through the configured driver (the virtual "
            "rig by default, the HIL rig or the lab drive by config), each bounded by the "
            "plan's torque, speed and travel limits and kept as a run record in --out; fit "
            "the friction per direction and the inertia; write model.yaml (a model: section "
            "that rt-ctrl run --config takes as it is), report.json, report.md and PNGs; "
            "print L_c and the equilibrium-set bound beside the old config's. With --from "
            "DIR, fit again from the records in DIR without the rig."
        ),
    )
    add_config_args(p, "YAML run configuration: driver, loop, limits and the prior model")
    p.add_argument("--out", metavar="DIR", help="directory for records, model, report, PNGs")
    p.add_argument(
        "--from",
        dest="from_dir",
        metavar="DIR",
        help="fit again from the records in DIR (no experiments run)",
    )
    p.add_argument(
        "--experiments",
        default=",".join(EXPERIMENTS),
        metavar="LIST",
        help=f"comma-separated subset of {','.join(EXPERIMENTS)} (default: all)",
    )
    p.add_argument(
        "--plant-set",
        dest="plant_set",
        action="append",
        default=[],
        metavar="SECTION.KEY=VALUE",
        help="override one value of the virtual arm only (repeatable): --set model.* changes "
        "the prior, not the arm; e.g. --plant-set model.inertia_kgm2=0.05 (driver.kind sim "
        "or sim_can)",
    )
    p.add_argument("--plan", metavar="FILE", help="YAML plan: limits, loop and experiments")
    p.add_argument(
        "--quick",
        action="store_true",
        help="the short plan (about 40 s of experiment time) instead of the full",
    )
    p.add_argument("--no-plots", action="store_true", help="do not write the PNGs")
    p.add_argument("--json", action="store_true", help="print the report as JSON on stdout")
    p.set_defaults(func=cmd_identify)


def load_plan(path: str | None, quick: bool) -> Plan:
    """The plan of ``--plan FILE`` on top of the full (or ``--quick``) defaults."""
    base = quick_plan() if quick else Plan()
    if path is None:
        return base
    try:
        text = Path(path).read_text(encoding="utf-8")
    except OSError as exc:
        raise ConfigError(path, "(file)", f"cannot read: {exc.strerror or exc}") from None
    try:
        data = yaml.safe_load(text)
    except yaml.YAMLError as exc:
        raise ConfigError(path, "(file)", f"expected valid YAML: {exc}") from None
    return plan_from_mapping(data, path, base)


def cmd_identify(args: argparse.Namespace) -> int:
    from rt_ctrl.app.identify import (
        identify,
        next_step_text,
        refit,
        timing_problems,
        virtual_arm_config,
    )
    from rt_ctrl.app.run import make_driver
    from rt_ctrl.cli.identify_plot import plot_identification

    plots = None if args.no_plots else plot_identification
    if args.from_dir is not None:
        cfg = config_from_args(args) if (args.config or args.overrides) else None
        outcome = refit(args.from_dir, args.out, plots=plots, cfg=cfg)
    else:
        if args.out is None:
            raise ConfigError(
                "rt-ctrl identify",
                "--out",
                "expected a directory for the records and results (or --from DIR to refit)",
            )
        cfg = config_from_args(args)
        arm = virtual_arm_config(args.config, args.overrides, args.plant_set)
        plan = load_plan(args.plan, args.quick)
        names = [n.strip() for n in args.experiments.split(",") if n.strip()]
        outcome = identify(
            cfg, plan, args.out, names, progress=sys.stderr, plots=plots,
            driver_factory=lambda _c: make_driver(arm),
        )  # fmt: skip
    rep = outcome.report
    lost = timing_problems(rep)
    status = 1 if lost else 0
    if lost:  # the fits left out what they could not trust; say so, and in the status
        print(
            f"rt-ctrl: identify: ticks skipped or samples missing ({lost}); the results "
            "are written, but check the real-time setup (docs/identify.md)",
            file=sys.stderr,
        )
    if args.json:
        print(json.dumps(rep, indent=1, sort_keys=True))
        return status
    m = rep["model"]
    print(
        f"identified from {', '.join(rep['experiments'])} "
        f"({outcome.experiment_s:.1f} s of experiment time, {outcome.wall_s:.1f} s wall)"
    )
    print(f"  {'':12s}{'positive':>12s}{'negative':>12s}{'mean':>12s}")
    for k in ("fs_nm", "fc_nm", "vs_rad_s", "beta", "b_nms_rad"):
        kept = "" if f"positive.{k}" in rep["identified"] else "  (kept from the config)"
        print(
            f"  {k:12s}{m['positive'][k]:12.5g}{m['negative'][k]:12.5g}"
            f"{rep['mean_set'][k]:12.5g}{kept}"
        )
    kept = "" if "inertia_kgm2" in rep["identified"] else "  (kept from the config)"
    print(f"  {'J [kg m^2]':12s}{m['inertia_kgm2']:12.5g}{kept}")
    src = rep.get("sigma0_source")
    if src:
        pre = rep["presliding_experiment" if src == "presliding" else "presliding"]
        ci = pre["sigma0_ci95"]
        print(
            f"  {'sigma0':12s}{pre['sigma0_nm_rad']:12.5g}  +- {ci:.3g} Nm/rad (95 %, from the "
            f"{'presliding experiment' if src == 'presliding' else 'breakaway ramps'})"
        )
    if "dynamic.sigma1_nms_rad" in rep["identified"]:
        sine = rep["presliding_experiment"]
        print(
            f"  {'sigma1':12s}{sine['sigma1_estimate_nms_rad']:12.5g}  +- "
            f"{sine['sigma1_ci95']:.3g} Nm s/rad (95 %)"
        )
    for key, why in rep.get("not_determined", {}).items():
        print(f"  {key.split('.', 1)[1]}: not determined, kept from the config: {why}")
    print(next_step_text(rep))
    print("wrote: " + ", ".join(str(f) for f in outcome.files))
    return status
