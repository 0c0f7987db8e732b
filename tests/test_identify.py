"""rt-ctrl identify against the virtual plant in lockstep: accuracy, records, --from, limits.

The identifications run the short plan (``quick_plan``, about 45 s of experiment
time, under a second of wall time each) with encoder noise of 1 count (std).
The priors (the config's model, which sets the loop gains, the feed-forward and
the ramps' knee) stay at Table 4.1 also when the arm has other parameters.
"""

from __future__ import annotations

import dataclasses
import json
import math
import re
import subprocess
import sys

import numpy as np
import pytest
from identify_arms import NOISY_T41, OTHER, true_params

from rt_ctrl.app import make_driver
from rt_ctrl.app.identify import identify, refit
from rt_ctrl.config import load_config
from rt_ctrl.control.firmware import Firmware
from rt_ctrl.drivers.inprocess import InProcessDriver
from rt_ctrl.errors import DriverFaultError
from rt_ctrl.identify.experiment import Phase
from rt_ctrl.identify.fit import IdentifyError
from rt_ctrl.identify.plan import Plan, quick_plan
from rt_ctrl.identify.report import report_markdown
from rt_ctrl.record.reader import read_record
from rt_ctrl.sim_plant.rig import build_rig

TOL = {"fs_nm": 0.02, "fc_nm": 0.02, "b_nms_rad": 0.05, "vs_rad_s": 0.15}


def _check_accuracy(report, truth_cfg):
    m = report["model"]
    errors = {}
    for d, params in true_params(truth_cfg).items():
        for k, true in params.items():
            rel = m[d][k] / true - 1.0
            errors[f"{d}.{k}"] = rel
            assert abs(rel) <= TOL[k], f"{d}.{k}: {m[d][k]:.5g} vs {true:.5g} ({100 * rel:+.2f} %)"
    rel = m["inertia_kgm2"] / truth_cfg.model.inertia_kgm2 - 1.0
    assert abs(rel) <= 0.03, f"J: {m['inertia_kgm2']:.5g} ({100 * rel:+.2f} %)"
    return errors


@pytest.fixture(scope="module")
def table41_run(tmp_path_factory):
    out = tmp_path_factory.mktemp("identify_t41")
    cfg = load_config(None, NOISY_T41)
    return cfg, out, identify(cfg, quick_plan(), out)


def test_table41_asymmetric_with_noise_is_identified(table41_run):
    cfg, _, outcome = table41_run
    _check_accuracy(outcome.report, cfg)
    # both directions really differ, and the fit saw it
    m = outcome.report["model"]
    assert m["positive"]["fs_nm"] - m["negative"]["fs_nm"] > 0.05
    assert sorted(outcome.report["identified"]) == sorted(
        ["inertia_kgm2"]
        + [
            f"{d}.{k}"
            for d in ("positive", "negative")
            for k in ("fs_nm", "fc_nm", "vs_rad_s", "b_nms_rad")
        ]
    )


def _outside_intervals(report, truth_cfg):
    """The parameters whose printed 95 % interval misses the truth: (key, error / ci)."""
    out = []
    for d, params in true_params(truth_cfg).items():
        fit = report["friction_fit"][d]
        for k, true in params.items():
            err = report["model"][d][k] - true
            if abs(err) > fit["ci95"][k]:
                out.append((f"{d}.{k}", err / fit["ci95"][k]))
    err = report["model"]["inertia_kgm2"] - truth_cfg.model.inertia_kgm2
    if abs(err) > report["inertia"]["inertia_ci95"]:
        out.append(("inertia_kgm2", err / report["inertia"]["inertia_ci95"]))
    return out


def test_another_parameter_set_is_identified_with_table41_priors():
    prior = load_config(None, [])
    truth = load_config(None, OTHER)
    outcome = identify(prior, quick_plan(), None, driver_factory=lambda _c: make_driver(truth))
    _check_accuracy(outcome.report, truth)
    # the intervals know the error (the coverage over 20 arms: bench_identify_coverage.py)
    assert _outside_intervals(outcome.report, truth) == []


def test_the_table41_intervals_hold_the_truth(table41_run):
    cfg, _, outcome = table41_run
    assert _outside_intervals(outcome.report, cfg) == []


def test_outputs_load_as_a_run_config_and_in_analyze(table41_run):
    _, out, outcome = table41_run
    names = {p.name for p in outcome.files}
    assert {"model.yaml", "report.json", "report.md"} <= names
    cfg = load_config(out / "model.yaml")
    rep = outcome.report
    assert cfg.model.inertia_kgm2 == rep["model"]["inertia_kgm2"]
    assert cfg.model.negative.vs_rad_s == rep["model"]["negative"]["vs_rad_s"]
    assert json.loads((out / "report.json").read_text())["model"] == rep["model"]
    for args in (["analyze", "critical-gain", "--json"], ["run", "--duration", "0.2"]):
        r = subprocess.run(
            [sys.executable, "-m", "rt_ctrl", *args, "--config", str(out / "model.yaml")],
            capture_output=True,
            text=True,
            timeout=60,
        )
        assert r.returncode == 0, r.stderr
    # the mean set is the arithmetic mean of the two directions
    ms, m = rep["mean_set"], rep["model"]
    assert ms["fs_nm"] == pytest.approx(0.5 * (m["positive"]["fs_nm"] + m["negative"]["fs_nm"]))
    ns = rep["next_step"]
    assert ns["old"]["critical_gain_mean_per_s"] == pytest.approx(73.07, abs=0.01)
    assert ns["identified"]["critical_gain_mean_per_s"] == pytest.approx(73.07, rel=0.1)


def test_each_experiment_is_a_record_with_config_and_plan(table41_run):
    cfg, out, _ = table41_run
    for name in ("breakaway", "presliding", "velocity", "inertia"):
        rec = read_record(out / f"{name}.mcap")
        assert rec.complete and rec.meta["identify_experiment"] == name
        assert json.loads(rec.meta["identify_plan"]) == json.loads(
            json.dumps(dataclasses.asdict(quick_plan()))
        )
        assert rec.resolved_config() == cfg
        assert rec.summary is not None and rec.summary["finished"] == "true"
        assert rec.ticks["u_nm"][-1] == 0.0  # it ended at zero torque
        assert any(e["kind"] == "phase" for e in rec.events)


def test_from_records_gives_the_same_parameters(table41_run, tmp_path):
    _, out, live = table41_run
    again = refit(out, tmp_path)
    assert again.report["model"] == live.report["model"]
    for d in ("positive", "negative"):
        assert again.report["friction_fit"][d] == live.report["friction_fit"][d]
    assert again.report["inertia"] == live.report["inertia"]
    assert (tmp_path / "model.yaml").read_text() == (out / "model.yaml").read_text()


class _FailingRig:
    """The virtual rig, whose link fails at its n-th sync (a drive fault)."""

    def __init__(self, rig, n):
        self.rig, self.n = rig, n

    def sync(self, t_s):
        self.n -= 1
        if self.n < 0:
            raise DriverFaultError("drive fault: EMCY 0x2310 (overcurrent)", code=0x2310)
        return self.rig.sync(t_s)

    def command(self, torque_nm):
        self.rig.command(torque_nm)


def test_a_fault_ends_the_experiment_at_zero_torque(tmp_path):
    cfg = load_config(None, NOISY_T41)
    rigs = []

    def factory(c):
        rigs.append(_FailingRig(build_rig(c), 3000))
        return InProcessDriver(rigs[-1])

    with pytest.raises(
        IdentifyError,
        match=r"velocity: ended at zero torque after 3\.000 s: "
        r"drive fault: EMCY 0x2310 \(overcurrent\)",
    ):
        identify(cfg, quick_plan(), tmp_path, ["velocity"], driver_factory=factory)
    assert rigs[0].rig.pending_nm == 0.0  # disabled: the last command was zero
    rec = read_record(tmp_path / "velocity.mcap")
    assert rec.complete and rec.summary["finished"] == "false"
    assert rec.summary["fault"] == "DRIVER"
    faults = [e["text"] for e in rec.events if e["kind"] == "fault"]  # the loop's one event
    assert faults == [f"{rec.summary['fault']}: {rec.summary['fault_reason']}"]
    with pytest.raises(IdentifyError, match="did not finish"):
        refit(tmp_path)


def test_a_ramp_that_hits_the_torque_limit_ends_at_zero_torque(tmp_path):
    """Over the protocol stack (sim_can): the virtual CiA 402 drive ends disabled at 0 Nm."""
    from rt_ctrl.app import cia402_driver, stack_encoder_client
    from rt_ctrl.drivers.cia402 import State
    from rt_ctrl.sim_plant.can_stack import build_can_stack

    cfg = load_config(None, ["plant.friction_scale=4", "driver.kind=sim_can"])  # Fs 2.2 Nm
    stacks = []

    def factory(c):
        stacks.append(build_can_stack(c))
        return cia402_driver(c, stacks[-1].controller_bus, stack_encoder_client(c, stacks[-1]))

    with pytest.raises(
        IdentifyError,
        match=r"breakaway: ended at zero torque.*no motion up to the torque limit 1\.5 Nm",
    ):
        identify(cfg, quick_plan(), tmp_path, ["breakaway"], driver_factory=factory)
    drive = stacks[0].drive
    assert drive.state != State.OPERATION_ENABLED and drive.torque_pm == 0
    u = read_record(tmp_path / "breakaway.mcap").ticks["u_nm"]
    assert 1.49 < np.abs(u).max() <= 1.5 and u[-1] == 0.0


def _counts(q_rad, cfg):
    return round(q_rad * cfg.encoder.counts_per_rev / (2 * math.pi))


@pytest.mark.parametrize(
    ("name", "path", "message"),
    [
        # the arm runs away at 30 rad/s (a speed it can reach): beyond the 0.3 rad window
        (
            "velocity",
            [0.03 * k for k in range(13)],
            r"velocity: travel \|q - q_start\| = 0\.330 rad beyond "
            r"limits\.travel_rad = 0\.3 rad",
        ),
        # 5 mrad per tick is 5 rad/s, above the 3 rad/s limit once qhat has followed
        (
            "inertia",
            [0.005 * k for k in range(40)],
            r"inertia: speed \|qhat\| = 3\.\d+ rad/s "
            r"beyond limits\.speed_rad_s = 3 rad/s",
        ),
        (
            "breakaway",
            [6.3, 6.3],
            r"breakaway: \|q\| = 6\.300 rad beyond "
            r"controller\.soft_limit_rad = 6\.2832 rad",
        ),
    ],
)
def test_a_limit_latches_and_commands_zero_from_then_on(name, path, message):
    from rt_ctrl.control.safety import Fault
    from rt_ctrl.identify.experiments import EXPERIMENT_CLASSES

    cfg = load_config(None, [])
    plan = dataclasses.replace(
        quick_plan(), limits=dataclasses.replace(quick_plan().limits, travel_rad=0.3)
    )
    if name == "velocity":  # let the travel window trip before the speed limit
        plan = dataclasses.replace(plan, limits=dataclasses.replace(plan.limits, speed_rad_s=99))
    if name == "breakaway":
        plan = dataclasses.replace(plan, limits=Plan().limits)  # travel 3 rad: only |q| trips
    exp = EXPERIMENT_CLASSES[name](cfg, plan, 1e-3)
    fw = Firmware.from_config(cfg, law=exp)  # the one safety shell
    u = [fw.step(_counts(q, cfg), k * 1e-3) for k, q in enumerate(path)]
    assert fw.fault == Fault.SOFT_LIMIT and not exp.finished
    assert re.fullmatch(message, fw.fault_reason), fw.fault_reason
    assert u[-1] == 0.0 and fw.u == 0.0
    assert fw.step(_counts(path[0], cfg), len(path) * 1e-3) == 0.0  # latched: stays at zero
    assert fw.step_missing((len(path) + 1) * 1e-3) == 0.0


def test_a_jump_the_arm_cannot_make_is_rejected_not_taken_as_travel():
    """Experiments take their samples through the firmware's safety shell."""
    from rt_ctrl.control.safety import SAMPLE_REJECTED, Fault
    from rt_ctrl.identify.experiments import ConstantVelocity

    cfg = load_config(None, [])
    plan = dataclasses.replace(
        quick_plan(), limits=dataclasses.replace(quick_plan().limits, travel_rad=0.3)
    )
    exp = ConstantVelocity(cfg, plan, 1e-3)
    fw = Firmware.from_config(cfg, law=exp)  # the one safety shell
    for k, q in enumerate([0.0, 0.0, 0.5]):  # 0.5 rad in 1 ms: 500 rad/s
        fw.step(_counts(q, cfg), k * 1e-3)
    assert fw.safety.sample == SAMPLE_REJECTED and fw.fault == Fault.NONE
    assert fw.q == 0.0 and fw.rejected_samples_total == 1
    # a whole turn is a multi-turn fault, as in the firmware
    fw.step(_counts(2 * math.pi, cfg), 3e-3)
    assert fw.fault == Fault.SENSOR and fw.u == 0.0


def test_missing_samples_latch_like_the_firmware():
    from rt_ctrl.control.safety import Fault
    from rt_ctrl.identify.experiments import ConstantVelocity

    cfg = load_config(None, [])
    exp = ConstantVelocity(cfg, quick_plan(), 1e-3)
    fw = Firmware.from_config(cfg, law=exp)  # the one safety shell
    fw.step(0, 0.0)
    for k in range(1, 1 + cfg.controller.max_bad_samples):
        fw.step_missing(k * 1e-3)
        assert not fw.fault
    assert fw.step_missing(0.01) == 0.0 and fw.fault == Fault.BAD_SAMPLES


def test_the_fit_refuses_too_few_points():
    cfg = load_config(None, NOISY_T41)
    plan = dataclasses.replace(
        quick_plan(), velocity=dataclasses.replace(quick_plan().velocity, n_speeds=2)
    )
    with pytest.raises(
        IdentifyError,
        match=r"friction fit, positive direction: 4 parameters "
        r"need at least 5 points .* got 2 \(2 constant-velocity, no breakaway",
    ):
        identify(cfg, plan, None, ["velocity"])


def test_breakaway_alone_updates_fs_only(table41_run):
    cfg, out, _ = table41_run
    from rt_ctrl.app.identify import load_records
    from rt_ctrl.identify.result import fit_all

    data, plan, _ = load_records(out)
    ident = fit_all({"breakaway": data["breakaway"]}, plan, cfg.model)
    assert ident.identified == ["positive.fs_nm", "negative.fs_nm"]
    assert ident.model.positive.fc_nm == cfg.model.positive.fc_nm
    assert ident.model.inertia_kgm2 == cfg.model.inertia_kgm2
    assert ident.model.positive.fs_nm == pytest.approx(0.5735, rel=0.02)
    # a static law's arm has no presliding: sigma0 is only bounded below, the prior kept
    assert "no presliding the encoder resolves" in ident.not_determined["dynamic.sigma0_nm_rad"]
    assert ident.model.dynamic == cfg.model.dynamic


def test_a_lugre_arm_gives_sigma0_from_the_creep_and_says_sigma1_is_not_determined():
    truth = load_config(None, ["plant.friction_law=lugre", "plant.seed=3"])
    true_s0 = truth.model.dynamic.sigma0_nm_rad
    prior = load_config(None, ["model.dynamic.sigma0_nm_rad=3000"])  # a wrong prior
    rep = identify(
        prior, quick_plan(), None, ["breakaway"], driver_factory=lambda _c: make_driver(truth)
    ).report
    pre = rep["presliding"]
    assert "dynamic.sigma0_nm_rad" in rep["identified"]
    assert abs(pre["sigma0_nm_rad"] - true_s0) <= pre["sigma0_ci95"], pre
    assert rep["model"]["dynamic"]["sigma0_nm_rad"] == pytest.approx(pre["sigma0_nm_rad"], 1e-5)
    assert min(pre["creep_counts"]) > 0.3  # the creep the encoder saw
    assert "dynamic.sigma1_nms_rad" in rep["not_determined"]
    assert "dynamic.sigma1_nms_rad" in rep["kept_from_config"]
    assert "Presliding stiffness sigma0" in report_markdown(rep)


def test_progress_is_one_line_per_step_off_a_terminal():
    import io

    cfg = load_config(None, [])
    plan = dataclasses.replace(
        quick_plan(), inertia=dataclasses.replace(quick_plan().inertia, segments=2)
    )
    buf = io.StringIO()
    identify(cfg, plan, None, ["inertia"], progress=buf)
    lines = buf.getvalue().splitlines()
    assert lines[0].startswith("inertia    start (it ends itself; capped at")
    assert lines[1:3] == [
        "inertia    segment 1/2: multisine at +0.60 rad/s",
        "inertia    segment 2/2: multisine at -0.60 rad/s",
    ]
    assert lines[-1].startswith("inertia    done:") and "\r" not in buf.getvalue()


def test_the_protocol_stack_measures_the_same_friction():
    """driver.kind sim_can: the virtual CiA 402 drive over the in-process CAN hub."""
    plan = dataclasses.replace(
        quick_plan(), velocity=dataclasses.replace(quick_plan().velocity, n_speeds=3, segment_s=1.0)
    )
    pts = {}
    for kind in ("sim", "sim_can"):
        cfg = load_config(None, [*NOISY_T41, f"driver.kind={kind}"])
        from rt_ctrl.app.identify import Progress, run_experiment
        from rt_ctrl.identify.fit import velocity_points

        r = run_experiment("velocity", cfg, plan, make_driver(cfg), None, Progress(None))
        pts[kind] = velocity_points(r.data, plan)
    for a, b in zip(pts["sim"], pts["sim_can"], strict=True):
        assert not a.reason and not b.reason
        assert b.torque_nm == pytest.approx(a.torque_nm, abs=2e-3)
        assert b.v_rad_s == pytest.approx(a.v_rad_s, rel=1e-3)


def test_plan_validation_names_the_key(tmp_path):
    from rt_ctrl.errors import ConfigError
    from rt_ctrl.identify.plan import plan_from_mapping

    with pytest.raises(ConfigError, match=r"p\.yaml: velocity\.n_speed: unknown key"):
        plan_from_mapping({"velocity": {"n_speed": 3}}, "p.yaml")
    with pytest.raises(ConfigError, match=r"limits\.torque_nm: expected a number > 0, got -1"):
        plan_from_mapping({"limits": {"torque_nm": -1}}, "p.yaml")
    with pytest.raises(ConfigError, match=r"velocity\.v_max_rad_s: expected below limits"):
        plan_from_mapping({"velocity": {"v_max_rad_s": 5.0}}, "p.yaml")
    with pytest.raises(ConfigError, match=r"inertia\.harmonics\[1\]: expected an integer"):
        plan_from_mapping({"inertia": {"harmonics": [1, 2.5]}}, "p.yaml")
    p = plan_from_mapping({"breakaway": {"positions_rad": [0, 1]}}, "p.yaml")
    assert p.breakaway.positions_rad == (0.0, 1.0) and p.velocity == Plan().velocity


def test_the_zoh_model_matches_scipy_discretisation():
    from scipy import signal

    from rt_ctrl.identify.inertia import zoh_increment_response

    J, b, h = 0.037, 0.061, 1e-3
    A = np.array([[0.0, 1.0], [0.0, -b / J]])
    B = np.array([[0.0], [1.0 / J]])
    Ad, Bd, C, _, _ = signal.cont2discrete((A, B, np.array([[1.0, 0.0]]), np.zeros((1, 1))), h)
    f = np.array([0.5, 3.0, 40.0, 200.0])
    z = np.exp(2j * np.pi * f * h)
    ref = np.array([(C @ np.linalg.solve(zz * np.eye(2) - Ad, Bd))[0, 0] for zz in z])
    ref = ref * (1 - 1 / z) / z  # increments, one tick of command delay
    got = zoh_increment_response(z, J, b, h, delay=1)
    assert np.allclose(got, ref, rtol=1e-9)
    # b -> 0 takes the series branch and stays continuous
    g0 = zoh_increment_response(z, J, 1e-12, h, delay=1)
    g1 = zoh_increment_response(z, J, 1e-7, h, delay=1)
    assert np.allclose(g0, g1, rtol=1e-6) and np.all(np.isfinite(g0))


def test_friction_fit_on_exact_points_recovers_the_curve_and_its_intervals():
    from rt_ctrl.identify.fit import BreakawayStats, FrictionPoint, fit_friction, friction_curve

    fs, fc, vs, b = 0.6, 0.4, 0.05, 0.1
    rng = np.random.default_rng(3)
    v = np.geomspace(0.01, 2.0, 12)
    f = friction_curve(v, fs, fc, vs, b) + rng.normal(0.0, 1e-3, len(v))
    pts = [
        FrictionPoint(i, vv, vv, ff, 0.01, 1e-3)
        for i, (vv, ff) in enumerate(zip(v, f, strict=True))
    ]
    fit = fit_friction("positive", pts, BreakawayStats([fs], fs, 0.0, 0.0), Plan())
    for k, true in (("fs_nm", fs), ("fc_nm", fc), ("vs_rad_s", vs), ("b_nms_rad", b)):
        assert abs(fit.params[k] - true) <= fit.ci95[k] * 1.5 + 1e-12, k
        assert 0 < fit.ci95[k] < 0.2 * true, k
    assert fit.dof == 13 - 4 and len(fit.residuals_nm) == 13
    assert math.sqrt(np.mean(np.square(fit.residuals_nm))) < 2e-3


def test_skipped_ticks_and_missing_samples_are_left_out_not_fitted(table41_run):
    """A realtime run that skipped periods: the frequency response drops the periods
    with a gap (their DFT would be wrong), the friction points use the good samples."""
    from rt_ctrl.app.identify import load_records, timing_problems
    from rt_ctrl.identify.fit import velocity_points
    from rt_ctrl.identify.inertia import frequency_response

    _, out, live = table41_run
    data, plan, _ = load_records(out)
    d = data["inertia"]
    full = frequency_response(d, plan)
    j = d.index(d.phase_starts(Phase.EXCITE)[0][0] + 3.2)  # inside the first analysed period
    keep = np.ones(len(d.t), dtype=bool)
    keep[j : j + 3] = False  # three periods skipped by the clock
    gappy = dataclasses.replace(
        d,
        t=d.t[keep],
        counts=d.counts[keep],
        q=d.q[keep],
        u=d.u[keep],
        k=d.k[keep],
        sample=d.sample[keep],
    )
    fr = frequency_response(gappy, plan)
    assert fr.skipped_periods == 1 and full.skipped_periods == 0
    assert fr.periods["positive"] == full.periods["positive"] - 1
    assert fr.periods["negative"] == full.periods["negative"]
    v = data["velocity"]
    sample = v.sample.copy()
    sample[v.index(10.0) : v.index(10.0) + 5] = 1  # five missing samples (q held)
    pts = velocity_points(dataclasses.replace(v, sample=sample), plan)
    ref = velocity_points(v, plan)
    assert [p.reason for p in pts] == [""] * len(ref)
    assert max(abs(a.v_rad_s - b.v_rad_s) for a, b in zip(pts, ref, strict=True)) < 1e-4
    assert timing_problems(live.report) == ""
    rep = {"timing": {"velocity": {"missed_ticks": 3, "bad_samples": 5}}}
    assert timing_problems(rep) == "velocity: 3 missed ticks, 5 bad samples"


@pytest.mark.parametrize("name", ["breakaway", "presliding", "velocity", "inertia"])
def test_an_experiment_tick_keeps_nothing(name):
    import tracemalloc

    from rt_ctrl.identify.experiments import EXPERIMENT_CLASSES

    cfg = load_config(None, [])
    exp = EXPERIMENT_CLASSES[name](cfg, quick_plan(), 1e-3)
    fw = Firmware.from_config(cfg, law=exp)  # the one safety shell
    rig = build_rig(cfg)
    u = 0.0
    for k in range(200):
        rig.command(u)
        u = fw.step(rig.sync(k * 1e-3), k * 1e-3)
    tracemalloc.start()
    before = tracemalloc.take_snapshot()
    for k in range(200, 2200):
        rig.command(u)
        u = fw.step(rig.sync(k * 1e-3), k * 1e-3)
    after = tracemalloc.take_snapshot()
    tracemalloc.stop()
    assert not fw.fault
    grown = sum(s.size_diff for s in after.compare_to(before, "filename") if s.size_diff > 0)
    assert grown < 4096  # 2000 ticks: nothing retained per tick


def test_beta_free_recovers_the_stribeck_shape():
    from rt_ctrl.identify.plan import FitPlan

    cfg = load_config(None, [*NOISY_T41, "model.positive.beta=1.5", "model.negative.beta=0.8"])
    plan = dataclasses.replace(quick_plan(), fit=FitPlan(beta_free=True))
    outcome = identify(cfg, plan, None, ["breakaway", "velocity"])
    m = outcome.report["model"]
    assert m["positive"]["beta"] == pytest.approx(1.5, rel=0.05)
    assert m["negative"]["beta"] == pytest.approx(0.8, rel=0.05)
    assert "positive.beta" in outcome.report["identified"]
    # beta < 1: the Stribeck curve starts vertically, there is no finite L_c (null in JSON)
    assert outcome.report["next_step"]["identified"]["critical_gain_negative_per_s"] is None
    json.dumps(outcome.report, allow_nan=False)
