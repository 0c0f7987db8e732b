"""rt-ctrl analyze montecarlo (rt_ctrl/app/montecarlo.py): seeded per sample, so the split
and the executor change no number; the batched and the scalar path give the same metrics."""

from __future__ import annotations

import json
import re

import pytest

from rt_ctrl.app import montecarlo as mc
from rt_ctrl.cli import main
from rt_ctrl.config import load_config
from rt_ctrl.errors import ConfigError
from rt_ctrl.simulation import regime_map
from rt_ctrl.simulation.executor import InProcess, LocalProcesses

VARY = [
    "plant.friction_scale=uniform(0.8,1.2)",
    "plant.q0_rad=normal(0.3,0.3)",
    "plant.seed=randint(0,1000)",
    "plant.noise_counts=choice(0,0.5)",
    "plant.friction_set=choice(asymmetric,mean)",
]


def _run(**kw):
    cfg = load_config(None, [])
    return mc.montecarlo(cfg, 5, [mc.parse_vary(v) for v in VARY], duration_s=2.0, **kw)


@pytest.fixture(scope="module")
def base():
    return _run(executor=InProcess())


def test_a_sample_draws_from_its_own_stream() -> None:
    varies = [mc.parse_vary(v) for v in VARY]
    a = [mc.sample_overrides(varies, 3, i) for i in range(6)]
    assert a[4] == mc.sample_overrides(varies, 3, 4)  # not the position in a sequence
    assert a[4] != mc.sample_overrides(varies, 4, 4)  # the seed matters
    assert len({tuple(o) for o in a}) == 6
    assert all(o[2].split("=")[1].isdigit() for o in a)  # randint: an integer
    assert {o[4] for o in a} <= {"plant.friction_set=asymmetric", "plant.friction_set=mean"}


def test_the_split_and_the_executor_change_no_number(base, monkeypatch) -> None:
    monkeypatch.setattr(regime_map, "FIRMWARE_BATCH", 2)
    with LocalProcesses(2) as ex:
        other = _run(executor=ex)
    assert other.overrides == base.overrides
    assert other.results == base.results


def test_batched_and_scalar_paths_give_the_same_metrics(base, monkeypatch) -> None:
    monkeypatch.setattr(mc, "vectorised", lambda cfg: False)
    scalar = _run(executor=InProcess())
    assert scalar.results == base.results
    assert base.results["pd_fc"][0]["label"] in ("origin", "equilibrium_set", "limit_cycle",
                                                 "decaying", "fault")  # fmt: skip


def test_several_laws_on_the_same_samples(capsys, tmp_path) -> None:
    csv = tmp_path / "mc.csv"
    rc = main(["analyze", "montecarlo", "--n", "3", "--duration", "2", "--vary", VARY[0],
               "--vary", VARY[1], "--laws", "pd_fc,pd_fc_rest", "--workers", "1", "--json",
               "--csv", str(csv), "--no-progress"])  # fmt: skip
    assert rc == 0
    out = json.loads(capsys.readouterr().out)
    assert out["laws"] == ["pd_fc", "pd_fc_rest"]
    assert set(out["summary"]) == {"pd_fc", "pd_fc_rest"}
    s = out["summary"]["pd_fc"]
    assert sum(s["classes"].values()) == pytest.approx(1.0)
    assert s["final_error_counts"]["p5"] <= s["final_error_counts"]["median"]
    assert len(out["samples"]) == 3 and "pd_fc_rest" in out["samples"][0]
    assert len(csv.read_text().splitlines()) == 1 + 3 * 2


def test_the_scorecard_metrics_are_the_runs_summaries(capsys) -> None:
    """--scorecard: each sample's metrics are those of its run's summary (rt-ctrl run), and
    the distributions are over the samples that have each metric."""
    from rt_ctrl.app import run_config
    from rt_ctrl.config import apply_overrides

    cfg = load_config(None, [])
    varies = [mc.parse_vary(v) for v in VARY[:2]]
    laws = ("pd_fc", "pid")
    res = mc.montecarlo(cfg, 4, varies, laws=laws, duration_s=3.0, scorecard=True,
                        executor=InProcess())  # fmt: skip
    for law in laws:
        for i in (0, 3):
            over = [*res.overrides[i], f"controller.law={law}", "loop.duration_s=3.0"]
            want = run_config(apply_overrides(cfg, over)).summary
            got = res.results[law][i]
            for k in (*mc.SCORECARD_METRICS, "hunting"):
                assert got[k] == want[k], (law, i, k)
    s = res.summary()
    assert set(mc.SCORECARD_METRICS) <= set(s["pid"]) and 0.0 <= s["pid"]["hunting"] <= 1.0
    peaks = [r["peak_torque_nm"] for r in res.results["pid"]]
    assert (
        s["pid"]["peak_torque_nm"]["max"] == max(peaks)
        and s["pid"]["peak_torque_nm"]["missing"] == 0
    )
    spikes = s["pd_fc"]["reversal_spike_rad"]  # q_ref never reverses at a set-point
    assert spikes["missing"] == 4 and spikes["median"] is None
    assert res.results["pd_fc"] != res.results["pid"]
    rc = main(["analyze", "montecarlo", "--n", "2", "--duration", "2", "--vary", VARY[0],
               "--scorecard", "--workers", "1", "--no-progress"])  # fmt: skip
    assert rc == 0
    text = capsys.readouterr().out
    assert "tracking_rms_rad" in text and "hunting" in text and "null" in text


@pytest.mark.parametrize("text, msg", [
    ("plant.q0_rad", "KEY=DIST"),
    ("plant.q0_rad=gauss(0,1)", "KEY=DIST"),
    ("plant.q0_rad=uniform(1,0)", "LO <= HI"),
    ("plant.q0_rad=uniform(0)", "uniform(LO,HI)"),
    ("plant.friction_scale=loguniform(0,2)", "positive"),
    ("plant.q0_rad=normal(0,-1)", "spread"),
])  # fmt: skip
def test_bad_distributions_are_refused(text, msg) -> None:
    with pytest.raises(ConfigError, match=re.escape(msg)):
        mc.parse_vary(text)


def test_a_bad_key_is_refused_before_any_work() -> None:
    with pytest.raises(ConfigError, match=r"plant\.nothing"):
        mc.montecarlo(load_config(None, []), 2, [mc.parse_vary("plant.nothing=uniform(0,1)")])
