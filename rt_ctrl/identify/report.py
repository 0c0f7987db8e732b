"""The identification's outputs: the ``model:`` section, the report (JSON and Markdown)
and the next step (L_c and the equilibrium-set bound, before and after).

The fits are :mod:`rt_ctrl.identify.result`'s (:func:`~rt_ctrl.identify.result.fit_all`);
this module only turns an :class:`~rt_ctrl.identify.result.Identification` into text and data.
"""

from __future__ import annotations

import dataclasses
import math
from typing import Any

from rt_ctrl.analysis.critical_gain import critical_gains
from rt_ctrl.analysis.equilibrium import ClosedLoopParams, equilibrium_set
from rt_ctrl.config import BranchConfig, Config, ModelConfig
from rt_ctrl.friction.law import FrictionSet
from rt_ctrl.friction.stribeck import Stribeck, mean_branch
from rt_ctrl.identify.fit import (
    DIRECTIONS,
)
from rt_ctrl.identify.plan import plan_to_dict
from rt_ctrl.identify.result import BRANCH_KEYS, SIGMA0, SIGMA1, Identification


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
