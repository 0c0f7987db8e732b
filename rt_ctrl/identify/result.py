"""From the experiments' data to the identified model, the report and the next step.

:func:`fit_all` runs the fits of :mod:`rt_ctrl.identify.fit` on whatever experiments
were run. A parameter no experiment measured keeps the prior (the config's) value,
and the report says which parameters were identified and which were kept:

* Fs per direction: the breakaway mean (a point at v = 0 of the curve fit), or the
  curve fit's own F(0) if only the constant-velocity experiment ran;
* Fc, vs, b (beta if ``fit.beta_free``) per direction: the curve fit;
* J: the inertia experiment.

The mean set is formed as the seed forms it: the arithmetic mean of the two
directions, parameter by parameter (:func:`rt_ctrl.friction.stribeck.mean_branch`).
"""

from __future__ import annotations

import dataclasses
import math
from dataclasses import dataclass, field
from typing import Any

import numpy as np

from rt_ctrl.analysis.critical_gain import critical_gains
from rt_ctrl.analysis.equilibrium import ClosedLoopParams, equilibrium_set
from rt_ctrl.config import BranchConfig, Config, ModelConfig
from rt_ctrl.friction.dynamic import DynamicParams
from rt_ctrl.friction.law import FrictionSet
from rt_ctrl.friction.stribeck import Stribeck, StribeckBranch, mean_branch
from rt_ctrl.identify.fit import (
    DIRECTIONS,
    BreakawayPoint,
    BreakawayStats,
    ExperimentData,
    FrictionFit,
    FrictionPoint,
    IdentifyError,
    breakaway_stats,
    breakaway_torques,
    counts_per_rad,
    fit_friction,
    model_onsets,
    onset_model_error,
    velocity_points,
)
from rt_ctrl.identify.inertia import FrequencyResponse, InertiaFit, fit_inertia, frequency_response
from rt_ctrl.identify.onset_lugre import Bristles, lugre_model_error, lugre_onsets
from rt_ctrl.identify.plan import Plan, plan_to_dict
from rt_ctrl.identify.presliding import PreslidingFit, fit_presliding, sigma1_visibility
from rt_ctrl.identify.stiffness import DETERMINED_REL, SineFit, fit_sine

BRANCH_KEYS = ("fs_nm", "fc_nm", "vs_rad_s", "beta", "b_nms_rad")
SIGMA0, SIGMA1 = "dynamic.sigma0_nm_rad", "dynamic.sigma1_nms_rad"


@dataclass
class Identification:
    """Everything the fits found, and the model they give."""

    plan: Plan
    prior: ModelConfig
    breakaway: list[BreakawayPoint] = field(default_factory=list)
    fs: dict[str, BreakawayStats | None] = field(default_factory=dict)
    points: list[FrictionPoint] = field(default_factory=list)
    fits: dict[str, FrictionFit] = field(default_factory=dict)
    fr: FrequencyResponse | None = None
    inertia: InertiaFit | None = None
    b_from_inertia: dict[str, float] = field(default_factory=dict)
    presliding: PreslidingFit | None = None  #: sigma0 from the breakaway ramps' creep
    sine: SineFit | None = None  #: sigma0 (sigma1) from the presliding experiment
    #: which fit gave the identified sigma0: "presliding" (the experiment) or "breakaway"
    sigma0_source: str = ""
    #: the breakaway's onset model: "stribeck" (a rigid arm until Fs) or "lugre" (creep)
    onset_model: str = "stribeck"
    model: ModelConfig = field(default_factory=ModelConfig)
    identified: list[str] = field(default_factory=list)  #: keys such as positive.fs_nm
    #: key -> why the data cannot determine it (the value is the prior's)
    not_determined: dict[str, str] = field(default_factory=dict)
    experiments: list[str] = field(default_factory=list)


def fit_all(
    data: dict[str, ExperimentData],
    plan: Plan,
    prior: ModelConfig,
    cpr: float | None = None,
) -> Identification:
    """Fit every experiment present in ``data``; the rest of the model keeps ``prior``.
    ``cpr``: the encoder's counts per rad (default: from a record where the arm moved)."""
    if not data:
        raise IdentifyError("nothing to fit: no experiment data")
    ident = Identification(plan=plan, prior=prior, experiments=sorted(data))
    J = prior.inertia_kgm2
    if "inertia" in data:
        d_in = data["inertia"]
        ident.fr = frequency_response(d_in, plan)
        ident.inertia = fit_inertia(ident.fr, plan, d_in.period_s, prior.inertia_kgm2)
        J = ident.inertia.inertia_kgm2
        ident.identified.append("inertia_kgm2")
    if "breakaway" in data:
        ident.breakaway = breakaway_torques(data["breakaway"], plan)
        for name, d in DIRECTIONS:
            ident.fs[name] = breakaway_stats(ident.breakaway, d)
        missing = [n for n, s in ident.fs.items() if s is None]
        if missing:
            why = sorted({p.reason for p in ident.breakaway if p.reason}) or ["no ramps recorded"]
            raise IdentifyError(
                f"breakaway: no usable ramp in the {' and '.join(missing)} direction "
                f"({'; '.join(why)})"
            )
    if "velocity" in data:
        ident.points = velocity_points(data["velocity"], plan)
        _fit_curves(ident)
    head = list(ident.identified)
    dynamic = prior.dynamic
    creeps = False
    if "breakaway" in data or "presliding" in data:
        # does the arm creep below breakaway? (the counts' onsets are the poles here)
        cpr = cpr or _counts_per_rad(data)
        not_determined = dict(ident.not_determined)
        first = _presliding(ident, data, _branches(ident, prior)[0], J, cpr)
        creeps = "breakaway" in data and SIGMA0 in ident.identified
        for k in range(LUGRE_PASSES if creeps else 0):
            # its breakaway from the LuGre onset model, and sigma0 again with that Fs as
            # the creep's pole (the counts' onsets are far below it on a soft arm)
            _lugre_onsets(ident, data["breakaway"], J, cpr, first, k == LUGRE_PASSES - 1)
            if k < LUGRE_PASSES - 1:
                ident.identified, ident.not_determined = list(head), dict(not_determined)
                first = _presliding(ident, data, _branches(ident, prior)[0], J, cpr)
        ident.identified, ident.not_determined = list(head), not_determined
    if "breakaway" in data and not creeps:  # a rigid arm until Fs: Stribeck's onset model
        _onsets_by_the_model(ident, data["breakaway"], J)
    branches, keys = _branches(ident, prior)
    if "breakaway" in data or "presliding" in data:
        # sigma0 again, with the breakaway's Fs as the pole
        assert cpr is not None
        dynamic = _presliding(ident, data, branches, J, cpr)
    ident.identified = head + keys + ident.identified[len(head) :]
    if ident.inertia is not None and ident.fr is not None:
        for name, bl in ident.inertia.b_local_nms_rad.items():
            br = branches[name].to_branch()
            slope = float(np.mean(br.dg(np.maximum(ident.fr.speeds[name], 1e-9))))
            ident.b_from_inertia[name] = bl - slope
    ident.model = ModelConfig(
        inertia_kgm2=J, positive=branches["positive"], negative=branches["negative"],
        dynamic=dynamic,
    )  # fmt: skip
    return ident


def _branches(
    ident: Identification, prior: ModelConfig
) -> tuple[dict[str, BranchConfig], list[str]]:
    """The per-direction branches from the fits (the prior's values where none), and the
    keys the fits identified."""
    branches, keys = {}, []
    for name, _ in DIRECTIONS:
        old: BranchConfig = getattr(prior, name)
        vals = {k: getattr(old, k) for k in BRANCH_KEYS}
        if name in ident.fits:
            fit = ident.fits[name]
            for k in fit.fitted:
                vals[k] = fit.params[k]
                keys.append(f"{name}.{k}")
            vals["beta"] = fit.params["beta"]
        elif ident.fs.get(name) is not None:
            vals["fs_nm"] = ident.fs[name].mean_nm  # type: ignore[union-attr]
            vals["fc_nm"] = min(vals["fc_nm"], vals["fs_nm"])
            keys.append(f"{name}.fs_nm")
        if vals["fc_nm"] > vals["fs_nm"]:
            raise IdentifyError(
                f"friction fit, {name} direction: Fc = {vals['fc_nm']:.4f} Nm above "
                f"Fs = {vals['fs_nm']:.4f} Nm, which the model does not allow (a rising "
                "friction curve): check the points in the report"
            )
        branches[name] = BranchConfig(**vals)
    return branches, keys


def _presliding(
    ident: Identification,
    data: dict[str, ExperimentData],
    branches: dict[str, BranchConfig],
    J: float,
    cpr: float,
) -> DynamicParams:
    """sigma0 from the presliding experiment (rt_ctrl.identify.stiffness), else from the
    breakaway ramps' creep (rt_ctrl.identify.presliding); sigma1 where the experiment
    determines it; and why what is not determined stays the prior's."""
    fs = {d: branches[name].fs_nm for name, d in DIRECTIONS}
    dynamic = ident.prior.dynamic
    sine = pre = None
    if "presliding" in data:
        # the identified Fs is the pole where the breakaway ran (a LuGre arm's is a few
        # per cent low), else the prior's (the arms differ from it by up to 30 %)
        rel = SINE_POLE_REL if "breakaway" in data else SINE_PRIOR_POLE_REL
        b = 0.5 * (branches["positive"].b_nms_rad + branches["negative"].b_nms_rad)
        ident.sine = sine = fit_sine(data["presliding"], ident.plan, fs, rel, cpr, b)
    if "breakaway" in data:
        ident.presliding = pre = fit_presliding(
            data["breakaway"], ident.plan, ident.breakaway, fs, cpr
        )
    why: list[str] = []
    if sine is None and "presliding" in data:
        why.append("the presliding experiment's record has no whole sinusoid below breakaway")
    elif sine is not None and not sine.determined:
        why.append(
            f"the presliding experiment's sinusoid of {sine.amplitude_nm:.3g} Nm moved the arm "
            f"{sine.deflection_counts:.2g} counts peak to peak (the encoder's quantisation "
            f"bias bound {sine.quant_eps_counts:.2g} count at a rest noise of "
            f"{sine.rest_noise_counts:.2g} counts): sigma0 above {sine.sigma0_lower_nm_rad:.3g} "
            "Nm/rad (95 %)"
        )
    if pre is None and "breakaway" in data:
        why.append(
            "fewer than two breakaway ramps rose far enough below breakaway to fit "
            "(a start torque near it: lower breakaway.start_fraction)"
        )
    elif pre is not None and not pre.determined:
        why.append(
            f"no presliding the encoder resolves below breakaway (creep "
            f"{max(pre.creep_counts):.2g} counts at most): sigma0 above "
            f"{pre.sigma0_lower_nm_rad:.3g} Nm/rad (95 %), a static law's arm or a stiffer one"
        )
    if sine is not None and sine.sigma0_nm_rad is not None:
        dynamic = dataclasses.replace(dynamic, sigma0_nm_rad=sine.sigma0_nm_rad)
        ident.sigma0_source = "presliding"
        ident.identified.append(SIGMA0)
    elif pre is not None and pre.sigma0_nm_rad is not None:
        dynamic = dataclasses.replace(dynamic, sigma0_nm_rad=pre.sigma0_nm_rad)
        ident.sigma0_source = "breakaway"
        ident.identified.append(SIGMA0)
    else:
        ident.not_determined[SIGMA0] = "; ".join(why) or "no experiment measured it"
    if sine is not None and sine.sigma1_determined and sine.sigma1_estimate_nms_rad is not None:
        dynamic = dataclasses.replace(dynamic, sigma1_nms_rad=sine.sigma1_estimate_nms_rad)
        ident.identified.append(SIGMA1)
        return dynamic
    if sine is not None and sine.sigma1_estimate_nms_rad is not None:
        ident.not_determined[SIGMA1] = (
            f"the presliding experiment's delay gives sigma1 = {sine.sigma1_estimate_nms_rad:.3g}"
            f" +- {sine.sigma1_ci95:.2g} Nm s/rad (95 %): the bristles' damping delays the "
            f"deflection by sigma1 / sigma0, a fraction of a count here; not determined unless "
            f"the interval is within {100 * DETERMINED_REL:.0f} % of the value"
        )
        return dynamic
    s0 = dynamic.sigma0_nm_rad if SIGMA0 in ident.identified else max(
        [f.sigma0_lower_nm_rad for f in (sine, pre) if f is not None] or [dynamic.sigma0_nm_rad]
    )  # fmt: skip
    step = ident.plan.breakaway.start_fraction * min(fs.values())
    hz, counts = sigma1_visibility(s0, J, step, cpr)
    ident.not_determined[SIGMA1] = (
        f"the bristles' damping acts in their transient after the ramp's step alone: "
        f"{counts:.2g} counts at {hz:.3g} Hz (sigma0 = {s0:.3g} Nm/rad), gone within a few "
        f"of its periods: below the encoder's count, and no experiment here excites it more"
    )
    return dynamic


#: passes of the LuGre onset model, each with sigma0 fitted again with its Fs as the pole
LUGRE_PASSES = 2
#: the share by which the identified Fs, the presliding experiment's pole, may be off
SINE_POLE_REL = 0.1
#: and the prior's Fs, where no breakaway ran (Dahl's pole is Fc, below Fs)
SINE_PRIOR_POLE_REL = 0.3


#: refinements of the breakaway torques by the onset model, each with the curve refitted
ONSET_PASSES = 2
#: without a constant-velocity fit the onset model runs on the prior's curve: the share
#: by which its gamma may be off, for Fs's interval
PRIOR_CURVE_ERROR = 0.5


def _counts_per_rad(data: dict[str, ExperimentData]) -> float:
    for d in data.values():
        if np.any(d.q != 0.0):
            return counts_per_rad(d)
    raise IdentifyError("no record left 0 rad: the encoder's counts per rad are not known")


def _fit_curves(ident: Identification) -> None:
    for name, d in DIRECTIONS:
        pts = [p for p in ident.points if p.v_ref_rad_s * d > 0.0]
        ident.fits[name] = fit_friction(name, pts, ident.fs.get(name), ident.plan)


def _onsets_by_the_model(ident: Identification, data: ExperimentData, J: float) -> None:
    """Fs from the onset model (rt_ctrl.identify.onset) instead of the counts' onset, the
    curve refitted after each pass; the model's error joins each direction's interval."""
    cpr = counts_per_rad(data)
    for _ in range(ONSET_PASSES):
        curves = {d: _curve(ident, name) for name, d in DIRECTIONS}
        model_onsets(data, ident.plan, ident.breakaway, curves, J, cpr)
        for name, d in DIRECTIONS:
            ident.fs[name] = breakaway_stats(ident.breakaway, d)
        if ident.points:
            _fit_curves(ident)
    J_rel = ident.inertia.inertia_ci95 / J if ident.inertia is not None else PRIOR_CURVE_ERROR
    for name, d in DIRECTIONS:
        fit = ident.fits.get(name)
        rel = (
            fit.ci95["vs_rad_s"] / fit.params["vs_rad_s"] if fit is not None else PRIOR_CURVE_ERROR
        )
        err = onset_model_error(
            data, ident.plan, ident.breakaway, _curve(ident, name), d, J, cpr, max(rel, J_rel)
        )
        st = ident.fs[name]
        if st is not None:
            ident.fs[name] = st.with_model_error(err)
    if ident.points:
        _fit_curves(ident)


def _lugre_onsets(
    ident: Identification,
    data: ExperimentData,
    J: float,
    cpr: float,
    dynamic: DynamicParams,
    with_error: bool = True,
) -> None:
    """Fs from the LuGre onset model (rt_ctrl.identify.onset_lugre) on an arm whose
    presliding the data showed, with the identified sigma0 and the config's sigma1; the
    model's error (sigma0 across its interval, sigma1 at half or twice, vs and J) joins
    each direction's interval."""
    fit = ident.sine if ident.sigma0_source == "presliding" else ident.presliding
    assert fit is not None and fit.sigma0_nm_rad is not None
    s0 = fit.sigma0_nm_rad
    s0_range = (fit.sigma0_lower_nm_rad, s0 + (fit.sigma0_ci95 or 0.0))
    bristles = Bristles(s0, dynamic.sigma1_nms_rad)
    curves = {d: _curve(ident, name) for name, d in DIRECTIONS}
    # the prior's curve (no constant-velocity fit): its shape, Fc / Fs, not its level
    shares = {
        d: None if name in ident.fits else curves[d].fc_nm / curves[d].fs_nm
        for name, d in DIRECTIONS
    }
    lugre_onsets(data, ident.plan, ident.breakaway, curves, J, cpr, bristles, shares)
    for name, d in DIRECTIONS:
        ident.fs[name] = breakaway_stats(ident.breakaway, d)
    if ident.points:
        _fit_curves(ident)
    ident.onset_model = "lugre"
    if not with_error:
        return
    J_rel = ident.inertia.inertia_ci95 / J if ident.inertia is not None else PRIOR_CURVE_ERROR
    for name, d in DIRECTIONS:
        f = ident.fits.get(name)
        rel = f.ci95["vs_rad_s"] / f.params["vs_rad_s"] if f is not None else PRIOR_CURVE_ERROR
        err = lugre_model_error(
            data, ident.plan, ident.breakaway, _curve(ident, name), d, J, cpr, bristles,
            s0_range, max(rel, J_rel), shares[d],
        )  # fmt: skip
        st = ident.fs[name]
        if st is not None:
            ident.fs[name] = st.with_model_error(err)
    if ident.points:
        _fit_curves(ident)


def _curve(ident: Identification, name: str) -> StribeckBranch:
    """The direction's curve: fitted if the constant-velocity experiment ran, else the prior."""
    if name in ident.fits:
        return ident.fits[name].branch()
    br: BranchConfig = getattr(ident.prior, name)
    return br.to_branch()


# --------------------------------------------------------------------------- outputs


def _sig(x: float, digits: int = 6) -> float:
    return float(f"{x:.{digits}g}") if math.isfinite(x) else x


def model_section(model: ModelConfig, sigma0: bool = False, sigma1: bool = False) -> dict[str, Any]:
    """The ``model:`` section as plain data (6 significant digits), for YAML; with
    ``sigma0`` (``sigma1``: identified) its ``dynamic.sigma0_nm_rad`` (``sigma1_nms_rad``)."""
    out: dict[str, Any] = {"inertia_kgm2": _sig(model.inertia_kgm2)}
    for name, _ in DIRECTIONS:
        br: BranchConfig = getattr(model, name)
        out[name] = {k: _sig(getattr(br, k)) for k in BRANCH_KEYS}
    if sigma0 or sigma1:
        out["dynamic"] = {"sigma0_nm_rad": _sig(model.dynamic.sigma0_nm_rad)}
    if sigma1:
        out["dynamic"]["sigma1_nms_rad"] = _sig(model.dynamic.sigma1_nms_rad)
    return {"model": out}


def rounded_model(model: ModelConfig) -> ModelConfig:
    """The model as the YAML section holds it (what a run would load)."""
    m = model_section(model)["model"]
    return ModelConfig(
        inertia_kgm2=m["inertia_kgm2"],
        positive=BranchConfig(**m["positive"]),
        negative=BranchConfig(**m["negative"]),
        dynamic=dataclasses.replace(
            model.dynamic,
            sigma0_nm_rad=_sig(model.dynamic.sigma0_nm_rad),
            sigma1_nms_rad=_sig(model.dynamic.sigma1_nms_rad),
        ),
    )


def mean_set(model: ModelConfig) -> dict[str, float]:
    """The mean of the two directions, parameter by parameter (the seed's symmetric set)."""
    m = mean_branch(model.positive.to_branch(), model.negative.to_branch())
    return {k: getattr(m, k) for k in BRANCH_KEYS}


def next_step(cfg: Config, model: ModelConfig) -> dict[str, dict[str, Any]]:
    """L_c (mean set and per direction) and the equilibrium-set bound, for old and new.

    The bound is the worst steady-state error max |x1| of the configured controller
    (kp, kd, L, r and its friction set) on an arm with the model's per-direction
    friction, for the config's model ("old") and for ``model`` ("identified"). The
    model is Stribeck branches (a dynamic law's steady state), so the arm is taken as
    the Stribeck law, and so is a compensator whose law is beyond the seed's theory.
    """
    out: dict[str, dict[str, Any]] = {}
    cpr = cfg.encoder.counts_per_rev
    ctrl = cfg.controller
    if cfg.compensator_friction().stribeck_branches() is None:
        ctrl = dataclasses.replace(ctrl, friction_law="stribeck")
    for label, m in (("old", cfg.model), ("identified", model)):
        fm = Stribeck(m.positive.to_branch(), m.negative.to_branch())
        rows = {r.name: r.critical_gain_per_s for r in critical_gains(fm, m.inertia_kgm2)}
        c = dataclasses.replace(
            cfg,
            model=m,
            plant=dataclasses.replace(
                cfg.plant, friction_law="stribeck", friction_set="asymmetric", friction_scale=1.0
            ),
            controller=ctrl,
        )
        eq = equilibrium_set(ClosedLoopParams.from_config(c))
        x1 = eq.max_abs_x1_rad
        out[label] = {
            "critical_gain_mean_per_s": rows["mean"],
            "critical_gain_positive_per_s": rows["positive"],
            "critical_gain_negative_per_s": rows["negative"],
            "equilibrium_bound_rad": x1,
            "equilibrium_bound_counts": x1 * cpr / (2.0 * math.pi),
        }
    out["controller"] = {
        "L": cfg.controller.L,
        "kp": cfg.controller.kp,
        "kd": cfg.controller.kd,
        "r": cfg.controller.r,
        "friction_set": cfg.controller.friction_set,
    }
    return out


def format_next_step(ns: dict[str, dict[str, Any]]) -> str:
    """The next step as a small table, old config beside the identified model."""
    o, n, c = ns["old"], ns["identified"], ns["controller"]
    lines = [
        f"next step (controller L = {c['L']:g}, kp = {c['kp']:g}, kd = {c['kd']:g}, "
        f"r = {c['r']:g}, {c['friction_set']} compensator):",
        f"  {'':34s}{'old config':>14s}{'identified':>14s}",
        f"  {'critical gain L_c, mean set [1/s]':34s}{o['critical_gain_mean_per_s']:14.2f}"
        f"{n['critical_gain_mean_per_s']:14.2f}",
        f"  {'L_c positive / negative [1/s]':34s}"
        f"{o['critical_gain_positive_per_s']:7.2f}/{o['critical_gain_negative_per_s']:6.2f}"
        f"{n['critical_gain_positive_per_s']:7.2f}/{n['critical_gain_negative_per_s']:6.2f}",
        f"  {'equilibrium-set bound [rad]':34s}{o['equilibrium_bound_rad']:14.6f}"
        f"{n['equilibrium_bound_rad']:14.6f}",
        f"  {'equilibrium-set bound [counts]':34s}{o['equilibrium_bound_counts']:14.1f}"
        f"{n['equilibrium_bound_counts']:14.1f}",
    ]
    lc = n["critical_gain_mean_per_s"]
    worst = max(n["critical_gain_positive_per_s"], n["critical_gain_negative_per_s"])
    verdict = "above" if c["L"] > lc else "not above"
    text = f"  L = {c['L']:g} is {verdict} the identified mean-set L_c = {lc:.2f}"
    if c["L"] > lc and c["L"] <= worst:
        text += f" but not above the worse direction's {worst:.2f}"
    lines.append(text)
    lines.append("  (bound: worst steady-state error max |x1| of this controller on an arm")
    lines.append("   with the per-direction friction; 0 = the origin only)")
    return "\n".join(lines)


def _clean(obj: Any) -> Any:
    if isinstance(obj, float):
        return obj if math.isfinite(obj) else None
    if isinstance(obj, dict):
        return {k: _clean(v) for k, v in obj.items()}
    if isinstance(obj, (list, tuple)):
        return [_clean(v) for v in obj]
    return obj


def report_dict(ident: Identification, cfg: Config) -> dict[str, Any]:
    """The report as JSON-ready data (non-finite numbers as null)."""
    prior = model_section(ident.prior, sigma0=True)["model"]
    prior["dynamic"]["sigma1_nms_rad"] = _sig(ident.prior.dynamic.sigma1_nms_rad)
    dyn = (SIGMA0 in ident.identified, SIGMA1 in ident.identified)
    rep: dict[str, Any] = {
        "experiments": ident.experiments,
        "model": model_section(ident.model, *dyn)["model"],
        "prior_model": prior,
        "mean_set": mean_set(ident.model),
        "identified": ident.identified,
        "kept_from_config": [
            k
            for k in ["inertia_kgm2"]
            + [f"{d}.{p}" for d, _ in DIRECTIONS for p in BRANCH_KEYS]
            + [SIGMA0, SIGMA1]
            if k not in ident.identified
        ],
        "not_determined": ident.not_determined,
        "plan": plan_to_dict(ident.plan),
        "next_step": next_step(cfg, rounded_model(ident.model)),
    }
    if ident.breakaway:
        rep["breakaway"] = {
            "ramps": [dataclasses.asdict(p) for p in ident.breakaway],
            "onset_model": ident.onset_model,
            **{n: (dataclasses.asdict(s) if s else None) for n, s in ident.fs.items()},
        }
    if ident.presliding is not None:
        rep["presliding"] = dataclasses.asdict(ident.presliding)
    if ident.sine is not None:
        rep["presliding_experiment"] = dataclasses.asdict(ident.sine)
    if ident.sigma0_source:
        rep["sigma0_source"] = ident.sigma0_source
    if ident.points:
        rep["velocity_points"] = [dataclasses.asdict(p) for p in ident.points]
    if ident.fits:
        rep["friction_fit"] = {
            n: {
                "params": f.params,
                "ci95": f.ci95,
                "fitted": list(f.fitted),
                "dof": f.dof,
                "points_speed_rad_s": f.speeds_rad_s,
                "points_torque_nm": f.torques_nm,
                "points_sigma_nm": f.sigmas_nm,
                "residuals_nm": f.residuals_nm,
                "rms_residual_nm": math.sqrt(
                    sum(r * r for r in f.residuals_nm) / len(f.residuals_nm)
                ),
            }
            for n, f in ident.fits.items()
        }
    if ident.inertia is not None and ident.fr is not None:
        fr, fi = ident.fr, ident.inertia
        rep["inertia"] = {
            "method": "frequency domain: averaged spectra over whole multisine periods, "
            "exact ZOH model of 1/(s (J s + b')) with the command delay",
            "inertia_kgm2": fi.inertia_kgm2,
            "inertia_ci95": fi.inertia_ci95,
            "b_local_nms_rad": fi.b_local_nms_rad,
            "b_local_ci95": fi.b_local_ci95,
            "b_from_inertia_nms_rad": ident.b_from_inertia,
            "offset_rad_s": fr.offset_rad_s,
            "periods": fr.periods,
            "rms_rel_error": fi.rms_rel_error,
            "freqs_hz": fr.freqs_hz,
            "response": {
                n: {"re": g.real.tolist(), "im": g.imag.tolist()} for n, g in fr.g.items()
            },
        }
    return _clean(rep)


def _pm(value: float, ci: float | None, digits: int = 4) -> str:
    return f"{value:.{digits}g}" + (f" +- {ci:.2g}" if ci is not None else "")


def report_markdown(rep: dict[str, Any]) -> str:
    """A short summary of the report for people."""
    m, p = rep["model"], rep["prior_model"]
    fit = rep.get("friction_fit", {})
    lines = [
        "# Identification report",
        "",
        f"Experiments: {', '.join(rep['experiments'])}. Intervals are 95 % "
        "(Jacobian at the optimum, scaled by the residuals). Parameters no "
        "experiment measured keep the config's value (marked *kept*).",
        "",
        "| parameter | positive | negative | mean | old positive | old negative |",
        "|---|---|---|---|---|---|",
    ]
    for k in BRANCH_KEYS:
        cells = []
        for d in ("positive", "negative"):
            key = f"{d}.{k}"
            if key not in rep["identified"]:
                cells.append(f"{m[d][k]:.4g} *kept*")
            else:
                ci = fit.get(d, {}).get("ci95", {}).get(k)
                cells.append(_pm(m[d][k], ci))
        lines.append(
            f"| {k} | {cells[0]} | {cells[1]} | {rep['mean_set'][k]:.4g} "
            f"| {p['positive'][k]:.4g} | {p['negative'][k]:.4g} |"
        )
    inert = rep.get("inertia")
    jtxt = _pm(m["inertia_kgm2"], inert["inertia_ci95"]) if inert else "*kept*"
    lines += ["", f"Inertia J = {jtxt} kg m^2 (old {p['inertia_kgm2']:.4g})."]
    if inert:
        bi = inert["b_from_inertia_nms_rad"]
        lines.append(
            "Viscous b from the inertia experiment (cross-check): "
            + ", ".join(f"{d} {v:.4g}" for d, v in bi.items())
            + f" Nm s/rad; model error of the fit {100 * inert['rms_rel_error']:.2g} %"
            " rms."
        )
    if "breakaway" in rep:
        for d in ("positive", "negative"):
            s = rep["breakaway"][d]
            lines.append(
                f"Breakaway {d}: {len(s['values_nm'])} ramps, Fs = {s['mean_nm']:.4f} "
                f"Nm, spread (std) {s['std_nm']:.2g} Nm."
            )
        bad = [r for r in rep["breakaway"]["ramps"] if r["reason"]]
        if bad:
            lines.append(
                f"{len(bad)} ramps rejected: " + "; ".join(sorted({r["reason"] for r in bad}))
            )
    pre, sine = rep.get("presliding"), rep.get("presliding_experiment")
    if rep.get("sigma0_source") == "presliding" and sine:
        lines.append(
            f"Presliding stiffness sigma0 = {_pm(sine['sigma0_nm_rad'], sine['sigma0_ci95'])} "
            f"Nm/rad from the presliding experiment (a {sine['amplitude_nm']:.3g} Nm sinusoid "
            f"below breakaway, {sine['deflection_counts']:.2g} counts peak to peak)."
        )
    elif pre and pre["sigma0_nm_rad"] is not None:
        lines.append(
            f"Presliding stiffness sigma0 = {_pm(pre['sigma0_nm_rad'], pre['sigma0_ci95'])} "
            f"Nm/rad from {len(pre['slopes_rad_per_nm'])} ramps' creep below breakaway "
            f"({min(pre['creep_counts']):.2g} to {max(pre['creep_counts']):.2g} counts)."
        )
    for key, why in rep.get("not_determined", {}).items():
        lines.append(f"Not determined, {key} kept ({m_dyn(rep, key)}): {why}.")
    if "velocity_points" in rep:
        bad = [v for v in rep["velocity_points"] if v["reason"]]
        lines.append(
            f"Constant velocity: {len(rep['velocity_points']) - len(bad)} points used"
            + (f", {len(bad)} rejected." if bad else ".")
        )
    for d, f in fit.items():
        lines.append(
            f"Curve fit {d}: rms residual {1000 * f['rms_residual_nm']:.2g} mNm "
            f"over {len(f['residuals_nm'])} points."
        )
    lines += ["", "```", format_next_step(rep["next_step"]), "```", ""]
    return "\n".join(lines)


def m_dyn(rep: dict[str, Any], key: str) -> str:
    """The prior's value of a ``dynamic.*`` key, as the report prints it."""
    return f"{rep['prior_model'].get('dynamic', {}).get(key.split('.', 1)[1], float('nan')):.4g}"


def friction_of(model: ModelConfig) -> Stribeck:
    return model.stribeck(FrictionSet.ASYMMETRIC)
