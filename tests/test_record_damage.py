"""A damaged record's metadata is checked on its own: a damaged config is never used.

Every metadata record (the run's, its configuration, its summary) carries its own
SHA-256 digest. The configuration sits outside the CRC-checked chunks; before the
digests, a one-digit edit of it (kp 0.4 -> 0.9) read as true in ``record info`` and
``replay`` and ``record recover`` wrote it into a clean-looking file.
"""

from __future__ import annotations

import json
import re

import pytest

from rt_ctrl.cli import main
from rt_ctrl.record.info import record_info
from rt_ctrl.record.reader import RecordError, read_record, recover


@pytest.fixture(scope="module")
def record(tmp_path_factory):
    path = tmp_path_factory.mktemp("rec") / "run.mcap"
    assert main(["run", "--duration", "0.3", "--record", str(path)]) == 0
    return path


def _digit_edits(data: bytes) -> list[tuple[int, int]]:
    """(offset, new digit) for every digit of the stored configuration's JSON text."""
    start = data.index(b'"controller": {')
    end = data.index(b"}", data.index(b'"soft_limit_rad"', start))
    out = []
    for m in re.finditer(rb"[0-9]", data[start:end]):
        pos = start + m.start()
        out.append((pos, ord("9") if data[pos] != ord("9") else ord("1")))
    return out


def test_every_one_digit_edit_of_the_config_is_damage_never_a_config(record, tmp_path, capsys):
    data = record.read_bytes()
    edits = _digit_edits(data)
    assert len(edits) >= 15  # kp, kd, L, r, limits, ... each digit of the controller section
    want = read_record(record).config
    for pos, digit in edits:
        bad = tmp_path / "bad.mcap"
        b = bytearray(data)
        b[pos] = digit
        bad.write_bytes(bytes(b))
        rec = read_record(bad)
        assert rec.config is None and rec.config != want, pos
        assert any(d.startswith("config") for d in rec.damaged) and not rec.complete
        info = record_info(bad)
        assert not info["config_usable"] and info["damaged"] and not info["complete"]
        with pytest.raises(RecordError, match="no usable configuration"):
            rec.resolved_config()
    # the last one through the commands: info says it, replay refuses, recover carries it
    assert main(["record", "info", str(bad)]) == 0
    out = capsys.readouterr().out
    assert "damaged: config" in out and "none usable" in out
    assert main(["replay", str(bad)]) == 2
    assert "no usable configuration: config: its digest does not match" in capsys.readouterr().err
    fixed = tmp_path / "fixed.mcap"
    recover(bad, fixed)
    again = read_record(fixed)
    assert again.config is None and not again.complete
    assert again.summary is not None and "digest does not match" in again.summary["config_damaged"]
    assert any("recovered from a damaged record" in d for d in again.damaged)
    assert main(["replay", str(fixed)]) == 2
    assert "digest does not match" in capsys.readouterr().err
    assert main(["record", "info", "--json", str(fixed)]) == 0
    info = json.loads(capsys.readouterr().out)
    assert info["damaged"] and not info["config_usable"] and not info["complete"]


def test_an_intact_record_reads_its_config_and_recovers_clean(record, tmp_path):
    rec = read_record(record)
    assert rec.config is not None and rec.complete and not rec.damaged
    recover(record, tmp_path / "copy.mcap")
    copy = read_record(tmp_path / "copy.mcap")
    assert copy.config == rec.config and not copy.damaged
    assert copy.ticks.tobytes() == rec.ticks.tobytes()


def test_damaged_run_metadata_and_summary_are_left_out(record, tmp_path):
    data = record.read_bytes()
    for marker in (b"rate_hz", b"ticks_recorded"):  # in the run's metadata, in its summary
        pos = data.index(marker)
        digit = next(i for i in range(pos, pos + 60) if chr(data[i]).isdigit())
        b = bytearray(data)
        b[digit] = ord("7") if data[digit] != ord("7") else ord("3")
        bad = tmp_path / "bad.mcap"
        bad.write_bytes(bytes(b))
        rec = read_record(bad)
        assert rec.damaged and not rec.complete
        assert rec.meta in ({}, read_record(record).meta) and rec.summary in (
            None, read_record(record).summary,
        )  # fmt: skip


def test_info_and_exports_stream_a_batch_at_a_time(record, tmp_path, monkeypatch):
    """record info, export and recover hold one batch of ticks at a time, never the record
    (before: all of it, 1.3 to 2 GB for 3 M ticks): the figures are the in-memory ones."""
    import csv

    from rt_ctrl.record import info, reader

    whole = read_record(record)
    want = info.record_info(whole)
    monkeypatch.setattr(reader, "TICK_BATCH", 64)
    sizes: list[int] = []
    real_add = info._InfoStats.add

    def add(self, t):
        sizes.append(len(t))
        real_add(self, t)

    monkeypatch.setattr(info._InfoStats, "add", add)
    got = info.record_info(record)
    assert max(sizes) <= 64 and sum(sizes) == len(whole.ticks) and len(sizes) > 3
    assert {k: v for k, v in got.items() if k != "p99_late_us"} == {
        k: v for k, v in want.items() if k != "p99_late_us"
    }
    assert got["p99_late_us"] == want["p99_late_us"] == 0.0  # lockstep: exactly
    out = tmp_path / "x.csv"
    info.export_csv(record, out)
    rows = list(csv.DictReader(out.read_text().splitlines()))
    assert len(rows) == len(whole.ticks)
    assert [float(r["u_nm"]) for r in rows] == whole.ticks["u_nm"].tolist()


def test_the_p99_of_lateness_is_within_its_bin_of_the_exact_one():
    import numpy as np

    from rt_ctrl.record.info import LogHistogram

    rng = np.random.default_rng(1)
    for values in (rng.exponential(50e-6, 100_000), rng.uniform(0, 2e-3, 10_000),
                   np.r_[np.zeros(990), np.full(10, 3e-4)]):  # fmt: skip
        h = LogHistogram()
        for part in np.array_split(values, 7):
            h.add(part)
        exact = float(np.percentile(values, 99))
        assert h.quantile(0.99) == pytest.approx(exact, rel=7e-4, abs=1e-12), exact
