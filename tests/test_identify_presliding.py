"""The presliding experiment (a torque sinusoid below breakaway) and its fit: sigma0 with
an interval that holds the truth on LuGre and Dahl arms, a bound (not a number) where
the encoder cannot resolve the deflection, and the breakaway check.

Every identification here runs the quick plan's presliding experiment (4 periods at
1 Hz, about 5 s of experiment time) against the virtual arm in lockstep.
"""

from __future__ import annotations

import dataclasses
import itertools
import math

import numpy as np
import pytest

from rt_ctrl.app import make_driver
from rt_ctrl.app.identify import identify
from rt_ctrl.config import load_config
from rt_ctrl.identify.fit import IdentifyError
from rt_ctrl.identify.plan import quick_plan
from rt_ctrl.identify.report import report_markdown
from rt_ctrl.identify.stiffness import psi, quant_eps

SIGMA0 = "dynamic.sigma0_nm_rad"


def _identify(arm: list[str], experiments=("presliding",), plan=None, prior: list[str] = ()):
    truth = load_config(None, arm)
    cfg = load_config(None, [*prior, *(o for o in arm if o.startswith("encoder."))])
    out = identify(
        cfg, plan or quick_plan(), None, list(experiments),
        driver_factory=lambda _c: make_driver(truth),
    )  # fmt: skip
    return out.report, truth


def test_psi_is_the_closed_form_creep_on_a_ramp_and_on_its_way_back():
    g = {1.0: 0.5, -1.0: 0.4}
    up = np.linspace(0.0, 0.3, 301)
    p = psi(up, g)
    np.testing.assert_allclose(p, -0.5 * np.log1p(-up / 0.5), rtol=1e-12, atol=1e-15)
    # back down from 0.3 to -0.2: dq = dT / (1 + T / g-), Psi continuous at the reversal
    down = np.linspace(0.3, -0.2, 501)
    p2 = psi(np.concatenate([up, down[1:]]), g)
    want = p[-1] + 0.4 * (np.log1p(-0.2 / 0.4) - np.log1p(0.3 / 0.4))
    assert p2[-1] == pytest.approx(want, rel=1e-12)


def test_the_quantisation_bound_falls_with_the_dither():
    assert quant_eps(0.0) == 0.5
    e = [quant_eps(s) for s in (0.1, 0.2, 0.3, 0.5, 1.0)]
    assert all(a > b for a, b in itertools.pairwise(e))
    # the sawtooth's first harmonic, smoothed by Gaussian noise of 0.5 count
    assert e[3] == pytest.approx(math.exp(-2 * math.pi**2 * 0.25) / math.pi, rel=1e-3)


@pytest.mark.parametrize(
    "arm",
    [
        ["plant.friction_law=lugre", "plant.noise_counts=0.5", "model.dynamic.sigma0_nm_rad=5000"],
        ["plant.friction_law=lugre", "plant.noise_counts=1", "plant.seed=4"],
        ["plant.friction_law=dahl", "plant.noise_counts=1", "model.dynamic.sigma0_nm_rad=8000"],
    ],
    ids=["lugre-5e3", "lugre-1e4", "dahl-8e3"],
)
def test_sigma0_from_the_sinusoid_holds_the_truth(arm):
    # the prior's sigma0 is wrong on purpose: the experiment does not use it
    rep, truth = _identify(arm, prior=["model.dynamic.sigma0_nm_rad=2e5"])
    true_s0 = truth.model.dynamic.sigma0_nm_rad
    sine = rep["presliding_experiment"]
    assert rep["sigma0_source"] == "presliding" and SIGMA0 in rep["identified"]
    assert abs(sine["sigma0_nm_rad"] - true_s0) <= sine["sigma0_ci95"], sine
    assert sine["sigma0_lower_nm_rad"] <= true_s0 <= sine["sigma0_upper_nm_rad"]
    assert sine["sigma0_ci95"] < 0.5 * sine["sigma0_nm_rad"]
    assert rep["model"]["dynamic"]["sigma0_nm_rad"] == pytest.approx(sine["sigma0_nm_rad"], 1e-5)
    # the amplitude is half the prior's smaller Fs, below the arm's breakaway
    prior_fs = min(load_config(None).model.positive.fs_nm, load_config(None).model.negative.fs_nm)
    assert sine["amplitude_nm"] == pytest.approx(0.5 * prior_fs, rel=1e-3)
    # sigma1's delay is a fraction of a count here: reported, not taken
    assert "dynamic.sigma1_nms_rad" in rep["not_determined"]
    assert "dynamic.sigma1_nms_rad" not in rep["identified"]
    assert "from the presliding experiment" in report_markdown(rep)


@pytest.mark.parametrize(
    "arm, why",
    [
        # a 12-bit encoder: the deflection is a small part of one count
        (["plant.friction_law=lugre", "encoder.counts_per_rev=4096"], "coarse"),
        # the 17-bit encoder without noise to dither it at sigma0 = 1e5: 0.1 count
        (["plant.friction_law=lugre", "model.dynamic.sigma0_nm_rad=1e5"], "stiff"),
        # a static law's arm does not move below breakaway at all
        (["plant.noise_counts=0.5"], "static"),
    ],
)
def test_an_unresolved_deflection_gives_a_bound_not_a_number(arm, why):
    rep, truth = _identify(arm)
    sine = rep["presliding_experiment"]
    assert sine["sigma0_nm_rad"] is None and SIGMA0 not in rep["identified"]
    assert "sigma0_source" not in rep
    lower = sine["sigma0_lower_nm_rad"]
    if why != "static":
        assert 0.0 < lower <= truth.model.dynamic.sigma0_nm_rad
        assert sine["deflection_counts"] < 1.5
    else:
        assert lower > 1e5  # no motion: only a stiff bound
    text = rep["not_determined"][SIGMA0]
    assert "presliding experiment's sinusoid" in text and f"above {lower:.3g} Nm/rad" in text
    assert "dynamic" not in rep["model"]  # model.yaml keeps the config's sigma0


def test_an_amplitude_above_the_breakaway_ends_the_run_and_says_so():
    plan = quick_plan()
    plan = dataclasses.replace(
        plan, presliding=dataclasses.replace(plan.presliding, amplitude_fraction=0.8)
    )
    with pytest.raises(IdentifyError, match=r"presliding: .* it broke away"):
        _identify(["plant.friction_law=lugre", "plant.friction_scale=0.6"], plan=plan)


def test_sigma0_from_the_sinusoid_comes_back_from_the_records(tmp_path):
    from rt_ctrl.app.identify import refit

    truth = load_config(None, ["plant.friction_law=lugre", "plant.noise_counts=0.5"])
    first = identify(
        load_config(None), quick_plan(), tmp_path, ["presliding"],
        driver_factory=lambda _c: make_driver(truth),
    ).report  # fmt: skip
    again = refit(tmp_path, tmp_path / "again").report
    assert again["presliding_experiment"] == first["presliding_experiment"]
    assert load_config(tmp_path / "again" / "model.yaml").model.dynamic.sigma0_nm_rad == (
        pytest.approx(first["presliding_experiment"]["sigma0_nm_rad"], rel=1e-5)
    )


@pytest.mark.parametrize(
    "arm",
    [
        # the default arm: the breakaway a slow ramp shows folds 0.5 % below Fs
        ["plant.friction_law=lugre", "plant.friction_set=asymmetric", "plant.noise_counts=0.5"],
        # a soft arm: its ramps end in the creep, the counts' onset 20 % below Fs
        [
            "plant.friction_law=lugre",
            "plant.friction_set=asymmetric",
            "plant.noise_counts=0.5",
            "model.dynamic.sigma0_nm_rad=4500",
        ],
    ],
    ids=["sigma0-1e4", "sigma0-4.5e3"],
)
def test_a_creeping_arm_gets_fs_from_the_lugre_onset_model_within_its_interval(arm):
    from identify_arms import true_params

    rep, truth = _identify(arm, experiments=("breakaway", "presliding"))
    assert rep["breakaway"]["onset_model"] == "lugre"
    for d, params in true_params(truth).items():
        st = rep["breakaway"][d]
        fs, ci, true = rep["model"][d]["fs_nm"], 1.96 * st["se_nm"], params["fs_nm"]
        assert abs(fs - true) <= ci, (d, fs, ci, true)
        assert ci < 0.02 * true
        # what the Stribeck onset had to work from: the counts' onset, below the truth
        ramps = [r for r in rep["breakaway"]["ramps"] if r["fs_nm"] and r["direction"] == (
            1.0 if d == "positive" else -1.0)]  # fmt: skip
        assert min(r["fs_counts_nm"] for r in ramps) < true - 3 * ci


def test_a_rigid_arm_keeps_the_stribeck_onset_model():
    rep, _ = _identify(["plant.noise_counts=0.5"], experiments=("breakaway", "presliding"))
    assert rep["breakaway"]["onset_model"] == "stribeck"
    assert SIGMA0 in rep["not_determined"]


def test_the_lugre_onset_model_with_the_arms_own_parameters_finds_its_fs():
    """The model (RK4 on the LuGre equations, quasi-static creep before) against the plant
    (the kernel's implicit substep): with the arm's true curve, sigma0, sigma1 and J each
    ramp's Fs to 2e-4 Nm, where the counts' onset is 0.3 % or more below it."""
    from identify_arms import true_params

    from rt_ctrl.identify.fit import _onset_data
    from rt_ctrl.identify.onset_lugre import Bristles, lugre_onset_torque

    arm = ["plant.friction_law=lugre", "plant.friction_set=asymmetric"]
    truth = load_config(None, arm)
    out = identify(
        load_config(None), quick_plan(), None, ["breakaway"],
        driver_factory=lambda _c: make_driver(truth),
    )  # fmt: skip
    dyn = truth.model.dynamic
    bristles = Bristles(dyn.sigma0_nm_rad, dyn.sigma1_nms_rad)
    cpr = truth.encoder.counts_per_rev / (2 * math.pi)
    data = out.runs[0].data
    n = 0
    for name, params in true_params(truth).items():
        d = 1.0 if name == "positive" else -1.0
        branch = getattr(truth.model, name).to_branch()
        for p in out.ident.breakaway:
            if p.direction != d or p.fs_nm is None:
                continue
            od = _onset_data(data, out.ident.plan, p, cpr)
            fs = lugre_onset_torque(od, branch, truth.model.inertia_kgm2, bristles)
            assert abs(fs - params["fs_nm"]) < 2e-4, (name, p.segment, fs, params["fs_nm"])
            assert p.fs_counts_nm < params["fs_nm"] * (1 - 3e-3)
            n += 1
    assert n >= 3  # the quick plan: two ramps a direction, a first one may place the knee
