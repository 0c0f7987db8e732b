"""``rt-ctrl analyze friction``: one friction law's steady-state curve and hysteresis loop.

A thin wrapper over :mod:`rt_ctrl.analysis.friction_curves`; the law is built as the
virtual arm would have it (``plant.friction_set``, ``plant.friction_scale``, the
``model`` section and ``model.dynamic``), so ``--set`` reaches every parameter.
"""

from __future__ import annotations

import argparse
import math
from typing import Any

import numpy as np

from rt_ctrl.analysis.friction_curves import Loop, hysteresis_loop, speeds, steady_state_curve
from rt_ctrl.cli.analyze_common import EXIT_OK, common_args
from rt_ctrl.cli.args import config_from_args
from rt_ctrl.cli.checks import CMDLINE
from rt_ctrl.config import Config
from rt_ctrl.errors import ConfigError
from rt_ctrl.friction.law import FrictionLaw, FrictionSet
from rt_ctrl.plugins import FRICTION_LAWS
from rt_ctrl.runtime.summary import to_json

JSON_KEYS = (
    "law, summary, friction_set, friction_scale, n_states, params{key: value or "
    "{positive, negative}}, steady_state[[v_rad_s, F_nm], ...], loop_amplitude_rad, "
    "loop_frequency_hz, loop_periods, loop_peak_nm, loop_area_j, loop{t_s, q_rad, v_rad_s, "
    "force_nm} (the last period, sampled)"
)

#: the options' bounds: (flag, low, high, why)
_BOUNDS = {
    "loop_amplitude": ("--loop-amplitude", 0.0, 10.0, "an amplitude in rad"),
    "loop_frequency": ("--loop-frequency", 0.0, 1e3, "a frequency in Hz"),
    "v_min": ("--v-min", 0.0, 1e3, "a speed in rad/s"),
    "v_max": ("--v-max", 0.0, 1e3, "a speed in rad/s"),
}


def _check(args: argparse.Namespace) -> None:
    for dest, (flag, lo, hi, why) in _BOUNDS.items():
        value = getattr(args, dest)
        if not (lo < value <= hi):
            raise ConfigError(
                CMDLINE, flag, f"expected > {lo:g} and <= {hi:g} ({why}), got {value:g}"
            )
    if not args.v_min < args.v_max:
        raise ConfigError(
            CMDLINE,
            "--v-min/--v-max",
            f"expected --v-min < --v-max, got {args.v_min:g}, {args.v_max:g}",
        )
    if not 1 <= args.points <= 1000:
        raise ConfigError(CMDLINE, "--points", f"expected 1 .. 1000 speeds, got {args.points}")


def law_of(cfg: Config, name: str) -> FrictionLaw:
    """Friction law ``name`` as the virtual arm of ``cfg`` would have it."""
    p = cfg.plant
    return cfg.model.friction_law(name, FrictionSet(p.friction_set), p.friction_scale)


def law_parameters(cfg: Config, name: str) -> dict[str, Any]:
    """The values of the ``model`` keys law ``name`` reads (per direction where they are)."""
    law_cls: Any = FRICTION_LAWS.get(name)
    pos, neg = cfg.model.branches(FrictionSet(cfg.plant.friction_set), cfg.plant.friction_scale)
    out: dict[str, Any] = {}
    for key in law_cls.model_keys:
        section, _, field = key.rpartition(".")
        if section == "dynamic":
            out[key] = getattr(cfg.model.dynamic, field)
        elif section:
            own: Any = FRICTION_LAWS.get(section)
            params = cfg.model.laws.get(section, own.Params)
            out[key] = getattr(params, field)
        else:
            out[key] = {"positive": getattr(pos, field), "negative": getattr(neg, field)}
    return out


def analyse(
    cfg: Config, name: str, args: argparse.Namespace
) -> tuple[dict[str, Any], Loop, FrictionLaw]:
    """The JSON-ready result of ``--law name``, its loop and the law (for the plot)."""
    law = law_of(cfg, name)
    curve = steady_state_curve(law, speeds(args.v_min, args.v_max, args.points))
    loop = hysteresis_loop(law, args.loop_amplitude, args.loop_frequency)
    cls: Any = type(law)
    return (
        {
            "law": name,
            "summary": cls.summary,
            "friction_set": cfg.plant.friction_set,
            "friction_scale": cfg.plant.friction_scale,
            "n_states": law.n_states,
            "params": law_parameters(cfg, name),
            "steady_state": [[v, f] for v, f in curve],
            "loop_amplitude_rad": loop.amplitude_rad,
            "loop_frequency_hz": loop.frequency_hz,
            "loop_periods": loop.periods,
            "loop_peak_nm": loop.peak_nm,
            "loop_area_j": loop.area_j,
            "loop": {
                "t_s": loop.t_s.tolist(),
                "q_rad": loop.q_rad.tolist(),
                "v_rad_s": loop.v_rad_s.tolist(),
                "force_nm": loop.force_nm.tolist(),
            },
        },
        loop,
        law,
    )


def cmd_friction(args: argparse.Namespace) -> int:
    _check(args)
    cfg = config_from_args(args)
    name = args.law or cfg.plant.friction_law
    if name not in FRICTION_LAWS:
        raise ConfigError(
            CMDLINE,
            "--law",
            f"unknown friction law {name!r} (known: {', '.join(FRICTION_LAWS.names())})",
        )
    out, loop, law = analyse(cfg, name, args)
    if args.json:
        print(to_json(out))
    else:
        _print(out, cfg)
    if args.plot:
        plot_friction(out, loop, law, args.plot)
    return EXIT_OK


def _print(out: dict[str, Any], cfg: Config) -> None:
    print(f"friction law {out['law']}: {out['summary']}")
    print(
        f"  {out['friction_set']} set, dry friction x {out['friction_scale']:g}, "
        f"{out['n_states']} internal state(s)"
    )
    for key, value in out["params"].items():
        if isinstance(value, dict):
            print(
                f"  {key:24s} {value['positive']:12.6g} (v > 0) {value['negative']:12.6g} (v < 0)"
            )
        else:
            print(f"  {key:24s} {value:12.6g}")
    print("steady state (after a long slide at constant v):")
    print(f"  {'v [rad/s]':>12s} {'F [Nm]':>14s}")
    for v, f in out["steady_state"]:
        print(f"  {v:+12.4e} {f:+14.8f}")
    a = out["loop_amplitude_rad"]
    counts = a * cfg.encoder.counts_per_rev / (2.0 * math.pi)
    print(
        f"hysteresis loop under q = A sin(2 pi f t), A = {a:g} rad ({counts:.1f} counts), "
        f"f = {out['loop_frequency_hz']:g} Hz, after {out['loop_periods']} period(s):"
    )
    print(f"  peak friction  {out['loop_peak_nm']:.8g} Nm  (max F over the last period)")
    print(
        f"  loop area      {out['loop_area_j']:.8g} J   (closed integral of F dq: the energy "
        "friction takes per period)"
    )


def plot_friction(out: dict[str, Any], loop: Loop, law: FrictionLaw, path: str) -> None:
    """The loop F(q) (the seed's Fig. 2.4), F(v) along it over the steady state (Fig. 2.5),
    and the steady-state curve over the whole speed range."""
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    fig, (ax1, ax2, ax3) = plt.subplots(1, 3, figsize=(15, 4.6))
    fig.suptitle(
        f"friction law {out['law']} ({out['friction_set']} set): loop under q = A sin(2 pi f t), "
        f"A = {loop.amplitude_rad:g} rad, f = {loop.frequency_hz:g} Hz",
        fontsize="medium",
    )
    ax1.plot(loop.q_rad * 1e3, loop.force_nm, color="C0")
    ax1.set_xlabel("position q [mrad]")
    ax1.set_ylabel("friction F [Nm]")
    ax1.set_title(
        f"F against q: peak {loop.peak_nm:.4g} Nm, area {loop.area_j:.3g} J", fontsize="small"
    )
    ax1.grid(alpha=0.3)
    vmax = float(np.max(np.abs(loop.v_rad_s)))
    vs = np.linspace(-vmax, vmax, 100)
    vs = vs[vs != 0.0]
    ss = np.array([f for _, f in steady_state_curve(law, vs.tolist())])
    ax2.plot(vs, ss, color="0.6", lw=1.0, ls="--", label="steady state")
    ax2.plot(loop.v_rad_s, loop.force_nm, color="C1", label="along the loop")
    ax2.set_xlabel("velocity v [rad/s]")
    ax2.set_ylabel("friction F [Nm]")
    ax2.set_title("F against v (friction lag, presliding)", fontsize="small")
    ax2.legend(fontsize="small", frameon=False)
    ax2.grid(alpha=0.3)
    v = np.array([p[0] for p in out["steady_state"]])
    f = np.array([p[1] for p in out["steady_state"]])
    pos, neg = v > 0.0, v < 0.0
    ax3.semilogx(v[pos], f[pos], "o-", ms=3, label="v > 0: F")
    ax3.semilogx(-v[neg], -f[neg], "s--", ms=3, label="v < 0: -F")
    ax3.set_xlabel("|v| [rad/s]")
    ax3.set_ylabel("|F| [Nm]")
    ax3.set_title("steady state after a long slide", fontsize="small")
    ax3.legend(fontsize="small", frameon=False)
    ax3.grid(alpha=0.3, which="both")
    fig.tight_layout()
    fig.savefig(path, dpi=110)
    plt.close(fig)


def register(s: argparse._SubParsersAction, fmt: type[argparse.HelpFormatter]) -> None:
    p = s.add_parser(
        "friction",
        help="one friction law: its steady-state curve F(v) and its presliding hysteresis loop",
        formatter_class=fmt,
        description=(
            "A friction law on its own, as the virtual arm would have it (plant.friction_set,\n"
            "plant.friction_scale, the model section, model.dynamic): the steady-state\n"
            "friction F(v) at log-spaced speeds in both directions (for a dynamic law, what\n"
            "the friction settles at after a long slide at v), and the hysteresis loop under\n"
            "the imposed motion q = A sin(2 pi f t), taken once it has converged: its peak\n"
            "and its area (the closed integral of F dq, the energy friction takes per period).\n"
            "--plot shows F against q (the seed's Fig. 2.4), F against v along the loop over\n"
            "the steady state (Fig. 2.5) and the steady-state curve. docs/friction_models.md."
        ),
        epilog="JSON keys: " + JSON_KEYS + "\nexit status: 0; 2 bad option or config.",
    )
    common_args(p, gains=False)
    p.add_argument(
        "--law", metavar="NAME", help="the friction law (rt-ctrl laws; default plant.friction_law)"
    )
    p.add_argument(
        "--loop-amplitude", dest="loop_amplitude", type=float, default=2e-4, metavar="A",
        help="amplitude A of the imposed motion [rad] (default 2e-4: a few presliding "
        "distances of the default model)",
    )  # fmt: skip
    p.add_argument(
        "--loop-frequency", dest="loop_frequency", type=float, default=1.0, metavar="F",
        help="frequency f of the imposed motion [Hz] (default 1)",
    )  # fmt: skip
    p.add_argument("--v-min", dest="v_min", type=float, default=1e-4, metavar="V",
                   help="lowest speed of the steady state [rad/s] (default 1e-4)")  # fmt: skip
    p.add_argument("--v-max", dest="v_max", type=float, default=10.0, metavar="V",
                   help="highest speed [rad/s] (default 10)")  # fmt: skip
    p.add_argument("--points", type=int, default=20, metavar="N",
                   help="speeds per direction, log-spaced (default 20)")  # fmt: skip
    p.add_argument("--plot", metavar="FILE.png", help="plot the loop and the curves")
    p.set_defaults(func=cmd_friction)
