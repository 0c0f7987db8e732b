"""From the experiments' data to the identified model (its report and next step:
:mod:`rt_ctrl.identify.report`).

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
from dataclasses import dataclass, field

import numpy as np

from rt_ctrl.config import BranchConfig, ModelConfig
from rt_ctrl.friction.dynamic import DynamicParams
from rt_ctrl.friction.stribeck import StribeckBranch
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
from rt_ctrl.identify.plan import Plan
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
