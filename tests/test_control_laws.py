"""The control laws behind the one safety shell: pd_fc unchanged, pd_fc_rest at rest, plug-ins."""

from __future__ import annotations

import hashlib
import json
import subprocess
import sys
import textwrap
from pathlib import Path

import numpy as np
import pytest

from rt_ctrl.app import run_config
from rt_ctrl.app.replay import replay
from rt_ctrl.config import load_config
from rt_ctrl.control.firmware import Firmware
from rt_ctrl.drivers.inprocess import InProcessDriver
from rt_ctrl.errors import ConfigError
from rt_ctrl.plugins import CONTROL_LAWS
from rt_ctrl.record.reader import read_record
from rt_ctrl.sim_plant.rig import build_rig

ROOT = Path(__file__).resolve().parents[1]
COUNTS_PER_RAD = 131072 / (2 * np.pi)


def _digest(ticks: np.ndarray) -> str:
    h = hashlib.sha256()
    for f in ("counts", "q_rad", "qhat_rad_s", "u_c_nm", "u_fc_nm", "u_nm"):
        h.update(ticks[f].tobytes())
    return h.hexdigest()[:32]


#: Digests of every tick's counts, q, qhat, u_c, u_fc and u, measured with the firmware
#: before the control law became a plug-in (commit a925e51): pd_fc must stay bit-identical.
BEFORE = {
    "default": ([], "96e7dea604e61954dc97c5f7856157ae"),
    "asymmetric, noise": (
        ["plant.friction_set=asymmetric", "plant.noise_counts=0.5", "loop.duration_s=10"],
        "3761e0435982701ecf9026c5f6851da1",
    ),
    "over-compensated": (
        ["controller.r=1.2", "controller.L=73.5", "loop.duration_s=10"],
        "5689d096d5a7f6a914339c69bc571ae6",
    ),
    "foh, drive lag, sine": (
        [
            "controller.observer_hold=foh",
            "plant.torque_lag_s=0.002",
            "loop.duration_s=5",
            "reference.kind=sine",
            "reference.amplitude_rad=0.5",
            "reference.frequency_hz=0.2",
        ],
        "6cb4075301014ced1171e1d30353efdf",
    ),
}


@pytest.mark.parametrize("case", sorted(BEFORE))
def test_pd_fc_is_bit_identical_to_the_firmware_before_plug_ins(case: str) -> None:
    overrides, digest = BEFORE[case]
    res = run_config(load_config(None, overrides))
    assert _digest(res.log.ticks) == digest


@pytest.mark.parametrize("name", ["pd_fc_v0.1.mcap", "pd_fc_sim_can_v0.1.mcap"])
def test_a_record_made_before_plug_ins_replays_bit_for_bit(name: str) -> None:
    rec = read_record(ROOT / "tests" / "data" / name)  # written by rt-ctrl 0.1 at a925e51
    assert rec.layout.signal_names == ("qhat_rad_s", "u_c_nm", "u_fc_nm")
    out = replay(rec)
    assert out.n > 1000 and out.identical == out.n


# ------------------------------------------------------------------ pd_fc_rest

PLANTS = {
    "true": [],
    "0.9": ["plant.friction_scale=0.9"],
    "0.95": ["plant.friction_scale=0.95"],
    "1.05": ["plant.friction_scale=1.05"],
    "1.1": ["plant.friction_scale=1.1"],
    "asymmetric": ["plant.friction_set=asymmetric"],  # against the mean model
}


@pytest.mark.parametrize("noise", [0.0, 0.5])
@pytest.mark.parametrize("q0", [0.5, 0.05, -0.3])
@pytest.mark.parametrize("plant", sorted(PLANTS))
def test_pd_fc_rest_rests_near_the_set_point_without_holding_torque(plant, q0, noise) -> None:
    cfg = load_config(
        None,
        ["controller.law=pd_fc_rest", f"plant.q0_rad={q0}", "loop.duration_s=10",
         f"plant.noise_counts={noise}", *PLANTS[plant]],
    )  # fmt: skip
    rig = build_rig(cfg)
    res = run_config(cfg, InProcessDriver(rig))
    assert res.summary["fault"] is None
    t = res.log.ticks
    assert abs(rig.plant.q * COUNTS_PER_RAD) <= 3.0  # the true arm, not the noisy counts
    last = t[t["t_s"] >= t["t_s"][-1] - 1.0]
    assert float(np.mean(np.abs(last["u_nm"]))) <= 0.05  # nothing held at rest
    assert np.all(last["mode"] == 2.0)  # at rest all along: no push, no hunting
    if noise == 0.0:
        assert int(last["counts"].max() - last["counts"].min()) == 0


def test_pd_fc_holds_the_breakaway_torque_where_pd_fc_rest_does_not() -> None:
    held = {}
    for law in ("pd_fc", "pd_fc_rest"):
        s = run_config(load_config(None, [f"controller.law={law}"])).summary
        held[law] = s["rest_torque_nm"]
    assert held["pd_fc"] == pytest.approx(0.5429, abs=1e-4)  # r Fs, the README's finding
    assert held["pd_fc_rest"] < 1e-3


def test_a_law_section_reaches_the_law() -> None:
    cfg = load_config(None, ["controller.law=pd_fc_rest", "controller.pd_fc_rest.band_counts=5"])
    fw = Firmware.from_config(cfg)
    assert fw.law.params.band_counts == 5  # type: ignore[attr-defined]
    with pytest.raises(ConfigError, match=r"controller\.pd_fc_rest\.bandwidth: unknown key"):
        load_config(None, ["controller.pd_fc_rest.bandwidth=5"])
    with pytest.raises(ConfigError, match=r"controller\.pd_fc: the control law pd_fc has no"):
        load_config(None, ["controller.pd_fc.kp=1"])
    with pytest.raises(ConfigError, match=r"controller\.law: expected one of pd_fc, pd_fc_rest"):
        load_config(None, ["controller.law=pid2"])


def test_every_builtin_control_law_runs_and_records_its_signals() -> None:
    for name in CONTROL_LAWS.builtin_names():
        res = run_config(load_config(None, [f"controller.law={name}", "loop.duration_s=1"]))
        law = CONTROL_LAWS.get(name)
        assert res.summary["fault"] is None, name
        assert res.log.layout.signal_names == tuple(s.name for s in law.signals)  # type: ignore[attr-defined]


def test_laws_lists_every_law_with_its_parameters() -> None:
    from rt_ctrl.cli import main

    out = subprocess.run(
        [sys.executable, "-m", "rt_ctrl", "laws", "--json"], capture_output=True, text=True,
        check=True,
    )  # fmt: skip
    cat = json.loads(out.stdout)
    names = {e["name"] for e in cat["control_laws"]} | {e["name"] for e in cat["friction_laws"]}
    assert {"pd_fc", "pd_fc_rest", "stribeck", "karnopp"} <= names
    rest = next(e for e in cat["control_laws"] if e["name"] == "pd_fc_rest")
    band = next(p for p in rest["params"] if p["key"] == "controller.pd_fc_rest.band_counts")
    assert band["unit"] == "counts" and band["default"] == 2
    assert main(["laws"]) == 0


# ------------------------------------------------------------------ a lab's own package

PLUGIN = '''
"""A lab's own law: PD alone, in its own package."""
from typing import ClassVar
from rt_ctrl.control.law import Signal
from rt_ctrl.params import spec
from dataclasses import dataclass

@dataclass(frozen=True)
class Params:
    gain_nm_rad: float = spec(0.3, "proportional gain [Nm/rad]", ge=0.0)

class LabPd:
    name: ClassVar[str] = "lab_pd"
    summary: ClassVar[str] = "the lab's PD"
    Params: ClassVar[type] = Params
    uses: ClassVar[tuple[str, ...]] = ()
    signals: ClassVar[tuple[Signal, ...]] = (Signal("e_rad", "error [rad]", "e"),)

    def __init__(self, gain):
        self.gain, self.e = gain, 0.0

    @classmethod
    def build(cls, cfg, params):
        return cls(params.gain_nm_rad)

    def reset(self, q, t):
        pass

    def update(self, q, q_ref, t, dt):
        self.e = q_ref - q
        return self.gain * self.e
'''


def test_a_law_from_another_package_runs_through_its_entry_point(tmp_path: Path) -> None:
    pkg = tmp_path / "lab_laws"
    pkg.mkdir()
    (pkg / "__init__.py").write_text(textwrap.dedent(PLUGIN), encoding="utf-8")
    dist = tmp_path / "lab_laws-1.0.dist-info"
    dist.mkdir()
    (dist / "METADATA").write_text("Metadata-Version: 2.1\nName: lab-laws\nVersion: 1.0\n")
    (dist / "entry_points.txt").write_text("[rt_ctrl.control_laws]\nlab_pd = lab_laws:LabPd\n")
    code = (
        "from rt_ctrl.app import run_config; from rt_ctrl.config import load_config; "
        "cfg = load_config(None, ['controller.law=lab_pd', 'controller.lab_pd.gain_nm_rad=0.5', "
        "'loop.duration_s=1']); r = run_config(cfg); "
        "print(r.summary['fault'], r.log.layout.signal_names, r.log.ticks['e_rad'][0])"
    )
    env = {"PYTHONPATH": str(tmp_path), "PATH": "/usr/bin:/bin"}
    out = subprocess.run(
        [sys.executable, "-c", code], capture_output=True, text=True, env=env, cwd=tmp_path,
        check=False,
    )  # fmt: skip
    assert out.returncode == 0, out.stderr
    assert out.stdout.split()[:2] == ["None", "('e_rad',)"]
    assert float(out.stdout.split()[2]) == pytest.approx(-0.5, abs=1e-4)  # from q0 = 0.5 rad
    listed = subprocess.run(
        [sys.executable, "-m", "rt_ctrl", "laws"], capture_output=True, text=True, env=env,
        cwd=tmp_path, check=True,
    )  # fmt: skip
    assert "lab_pd (plug-in)" in listed.stdout
