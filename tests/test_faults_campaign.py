"""benchmarks/fault_campaign.py reads what the run and the rig report (in process, one short case).

Only what the injector and the rig guarantee is asserted (the hits, the
measured torque, a summary); what the controller detects is the campaign's
output, not a property of the campaign.
"""

from __future__ import annotations

import importlib.util
import sys
from pathlib import Path

ROOT = Path(__file__).resolve().parent.parent


def _campaign():
    spec = importlib.util.spec_from_file_location(
        "fault_campaign", ROOT / "benchmarks" / "fault_campaign.py"
    )
    mod = importlib.util.module_from_spec(spec)
    sys.modules["fault_campaign"] = mod  # dataclasses look their module up there
    spec.loader.exec_module(mod)
    return mod


def test_a_case_row_comes_from_the_run_and_the_rig() -> None:
    fc = _campaign()
    lost = fc.Case("x", ("can_lose:start=100,cob=0x181,duration=5",))
    row = fc.run_in_process(lost, 0.3, 1)
    assert row["hits"] == 5 and row["summary"] == "yes" and row["source"] == "drive"
    base = fc.run_in_process(fc.Case("none", ("can_lose:start=1000000",)), 0.3, 1)
    assert base["hits"] == 0 and base["exit"] == "0" and base["detected"] == "-"
    assert 0.0 < base["max_torque_nm"] <= 2.0 and abs(base["dq_counts"]) < 2
    names = {c.name for c in fc.CASES}
    assert len(fc.CASES) >= 30 and "rig stops answering" in names
