"""``rt-ctrl analyze friction``: lugre and dahl against closed forms, the plot, refusals."""

from __future__ import annotations

import json
import math

import pytest

from rt_ctrl.cli import main
from rt_ctrl.config import load_config
from rt_ctrl.friction.law import FrictionSet

NO_VISCOUS = ["--set", "model.positive.b_nms_rad=0", "--set", "model.negative.b_nms_rad=0"]


def _json(capsys, argv: list[str]) -> dict:
    assert main(["analyze", "friction", "--json", *argv]) == 0
    return json.loads(capsys.readouterr().out)


def test_lugre_json_steady_state_is_the_stribeck_law_at_20_speeds(capsys):
    out = _json(capsys, ["--law", "lugre", "--set", "plant.friction_set=asymmetric",
                         "--points", "10"])  # fmt: skip
    assert {"steady_state", "loop_peak_nm", "loop_area_j", "loop"} <= set(out)
    assert len(out["steady_state"]) == 20
    st = load_config(None).model.stribeck(FrictionSet.ASYMMETRIC)
    for v, f in out["steady_state"]:
        br = st.branch(v)
        assert f == pytest.approx(math.copysign(br.g(abs(v)), v) + br.b_nms_rad * v, rel=1e-9)
    # the loop of a presliding amplitude peaks below breakaway and dissipates energy
    assert 0.0 < out["loop_peak_nm"] < st.positive.fs_nm
    assert out["loop_area_j"] > 0.0
    assert out["params"]["dynamic.sigma0_nm_rad"] == 1e4


@pytest.mark.parametrize("k", [10.0, 1.0])
def test_dahl_json_loop_is_the_closed_form(capsys, k):
    m = load_config(None).model
    fc = 0.5 * (m.positive.fc_nm + m.negative.fc_nm)
    s0 = m.dynamic.sigma0_nm_rad
    amplitude = k * fc / s0
    out = _json(capsys, ["--law", "dahl", *NO_VISCOUS, "--loop-amplitude", repr(amplitude)])
    assert out["loop_peak_nm"] == pytest.approx(fc * math.tanh(k), rel=1e-6)
    assert out["loop_area_j"] == pytest.approx(4 * fc**2 / s0 * (k - math.tanh(k)), rel=1e-6)


def test_a_static_law_has_a_loop_too(capsys):
    """Coulomb under imposed motion: F = +-Fc, the loop a rectangle of area 4 Fc A."""
    out = _json(capsys, ["--law", "coulomb", "--loop-amplitude", "0.01", "--points", "3"])
    fc = 0.5 * (0.399 + 0.3887)
    assert out["loop_area_j"] == pytest.approx(4 * fc * 0.01, rel=1e-6)
    assert out["loop_peak_nm"] == pytest.approx(fc)


def test_text_and_plot(capsys, tmp_path):
    png = tmp_path / "f.png"
    assert main(["analyze", "friction", "--law", "bliman_sorine", "--plot", str(png)]) == 0
    text = capsys.readouterr().out
    assert "steady state" in text and "loop area" in text and "dynamic.bs_eta" in text
    assert png.stat().st_size > 10_000


@pytest.mark.parametrize(
    "argv, words",
    [
        (["--law", "nope"], "unknown friction law 'nope'"),
        (["--loop-amplitude", "0"], "--loop-amplitude: expected > 0"),
        (["--loop-frequency", "-1"], "--loop-frequency: expected > 0"),
        (["--v-min", "1", "--v-max", "0.5"], "--v-min/--v-max: expected --v-min < --v-max"),
        (["--points", "0"], "--points: expected 1 .. 1000"),
        (["--set", "model.dynamic.sigma0_nm_rad=-1"], "model.dynamic.sigma0_nm_rad"),
    ],
)
def test_refusals_are_one_line_and_exit_2(capsys, argv, words):
    assert main(["analyze", "friction", *argv]) == 2
    err = capsys.readouterr().err
    assert words in err and len(err.strip().splitlines()) == 1
