"""The run record: packed rows, the writer process, MCAP files whole and cut, recovery."""

from __future__ import annotations

import io
import math
import os
import signal
import subprocess
import sys
import time

import numpy as np
import pytest
from mcap.reader import make_reader

from rt_ctrl.record.info import record_info
from rt_ctrl.record.reader import RecordError, read_record, recover, to_csv
from rt_ctrl.record.recorder import SEED_LAYOUT, MemorySink, ProcessSink, Recorder
from rt_ctrl.record.writer import RecordFileWriter

LAYOUT = SEED_LAYOUT  # the seed's law's rows (pd_fc)
PERIOD = 1e-3


def _row(k: int, **over) -> tuple:
    base = dict(
        k=k, t_s=k * PERIOD, wall_s=k * PERIOD + 1e-5, late_s=1e-5, run_s=3e-6,
        raw_counts=1000 - k, counts=1000 - k, sample=0, flags=0, q_rad=math.sin(k / 7),
        qhat_rad_s=0.1 * k, q_ref_rad=0.0, u_c_nm=-0.2, u_fc_nm=0.5, u_nm=0.3,
        statusword=0x1237, torque_actual_nm=0.299, fault=0,
    )  # fmt: skip
    base.update(over)
    return tuple(base[n] for n in LAYOUT.names)


def _feed(rec: Recorder, rows) -> None:
    n_core = len(LAYOUT.names) - len(LAYOUT.signal_names)  # the core fields come first
    for r in rows:
        rec.tick(*r[:n_core], tuple(r[n_core:]))


def test_recorder_hands_whole_chunks_and_flushes_the_rest():
    sink = MemorySink()
    rec = Recorder(sink, PERIOD)
    assert rec.chunk_rows == 100
    _feed(rec, [_row(k) for k in range(250)])
    assert len(sink.ticks) == 200  # two whole chunks; 50 rows wait in the buffer
    rec.close({"ok": True})
    t = sink.ticks
    assert len(t) == 250 and list(t["k"]) == list(range(250))
    assert t["q_rad"][7] == math.sin(1.0)
    assert sink.summary == {"ok": True}


def _per_tick_statistics(rows, band: float) -> tuple:
    """The summary's running statistics by the rule per tick (the reference)."""
    peak, t_out, t_after, t_first = 0.0, None, None, None
    for i, r in enumerate(rows):
        row = dict(zip(LAYOUT.names, r, strict=True))
        e = abs(row["q_ref_rad"] - row["q_rad"])
        if e > peak:
            peak = e
        if e > band:
            t_out, t_after = row["t_s"], None
        elif t_after is None:
            t_after = row["t_s"]
        if i == 0:
            t_first = row["t_s"]
    return peak, t_out, t_after, t_first


@pytest.mark.parametrize("seed", range(4))
def test_the_running_statistics_are_those_of_the_rule_per_tick_whenever_read(seed: int):
    # worked out over whole chunks with numpy (not in the tick): read at any row, mid-chunk
    # or at a hand-over, they are the rule's, bit for bit; NaN errors never count
    rng = np.random.default_rng(seed)
    n = int(rng.integers(1, 420))
    q = rng.normal(0.0, 0.01, n) * (rng.random(n) < 0.5)
    q[rng.random(n) < 0.05] = math.nan
    rows = [_row(k, q_rad=float(q[k]), q_ref_rad=0.001 * (k % 3)) for k in range(n)]
    if seed == 3:  # ends outside the band
        rows[-1] = _row(n - 1, q_rad=1.0)
    band = 0.004
    rec = Recorder(MemorySink(), PERIOD, band_rad=band)
    reads = set(rng.integers(0, n, 12).tolist()) | {0, 99, 100, 199, n - 1}
    for k, r in enumerate(rows):
        _feed(rec, [r])
        if k in reads:
            got = (rec.peak_error_rad, rec.t_outside_s, rec.t_after_outside_s, rec.t_first_s)
            assert got == _per_tick_statistics(rows[: k + 1], band), k
            assert rec.rows == k + 1
    rec.close()
    got = (rec.peak_error_rad, rec.t_outside_s, rec.t_after_outside_s, rec.t_first_s)
    assert got == _per_tick_statistics(rows, band)
    assert all(type(x) is float for x in got if x is not None)


def test_no_rows_no_statistics():
    rec = Recorder(MemorySink(), PERIOD)
    assert (rec.peak_error_rad, rec.t_outside_s, rec.t_after_outside_s, rec.t_first_s) == (
        0.0, None, None, None,
    )  # fmt: skip
    assert rec.rows == 0


def _write_file(path, rows, events=(), summary=None, meta=None) -> None:
    with open(path, "wb") as fh:
        w = RecordFileWriter(fh)
        w.meta(meta or {"rt_ctrl_version": "test", "config": {"loop": {"rate_hz": 1000.0}}})
        for e in events:
            w.event(e)
        w.ticks(b"".join(LAYOUT.struct.pack(*r) for r in rows))
        w.end(summary or {"fault": None}, complete=True)


def test_file_round_trip_and_standard_reader(tmp_path):
    path = tmp_path / "r.mcap"
    rows = [_row(k) for k in range(500)] + [_row(500, torque_actual_nm=math.nan)]
    _write_file(path, rows, events=[{"t_s": 0.2, "kind": "fault", "text": "x"}])
    rec = read_record(path)
    assert rec.complete and not rec.truncated
    assert len(rec.ticks) == 501 and math.isnan(rec.ticks["torque_actual_nm"][-1])
    assert rec.ticks["q_rad"].tolist() == [r[LAYOUT.names.index("q_rad")] for r in rows]
    assert rec.events[0]["kind"] == "fault" and rec.config == {"loop": {"rate_hz": 1000.0}}
    # the mcap package's own indexed reader opens it too (what viewers rely on)
    with open(path, "rb") as fh:
        reader = make_reader(fh)
        summary = reader.get_summary()
        assert summary is not None
        topics = {c.topic for c in summary.channels.values()}
        assert topics == {"/tick", "/event"}
        assert sum(1 for _ in reader.iter_messages(topics=["/tick"])) == 501
        assert any(a.name == "config.json" for a in reader.iter_attachments())
    info = record_info(rec)
    assert info["ticks"] == 501 and info["skipped_periods"] == 0
    assert info["fault"] == "x"


def test_cut_file_reads_its_whole_chunks_and_recovers(tmp_path):
    path = tmp_path / "r.mcap"
    buf = io.BytesIO()
    w = RecordFileWriter(buf)
    w.meta({"rt_ctrl_version": "test"})
    for c in range(5):  # five chunks, flushed like a live writer
        w.ticks(b"".join(LAYOUT.struct.pack(*_row(c * 100 + i)) for i in range(100)))
        w._w.flush()
    whole = buf.getvalue()
    sizes = []
    for cut in range(len(whole) // 3, len(whole), max(1, len(whole) // 40)):
        path.write_bytes(whole[:cut])
        try:
            rec = read_record(path)
        except RecordError:
            continue  # cut before anything readable: refused, never a traceback
        assert rec.truncated and not rec.complete
        n = len(rec.ticks)
        assert n % 100 == 0 and list(rec.ticks["k"]) == list(range(n))
        sizes.append(n)
    assert sizes == sorted(sizes) and sizes[-1] >= 400
    out = tmp_path / "fixed.mcap"
    fixed = recover(path, out)  # streamed: its ticks are counted, not kept
    assert not fixed.truncated and fixed.tick_count == sizes[-1]
    assert len(read_record(out).ticks) == sizes[-1]
    assert fixed.summary is not None and fixed.summary["complete"] == "false"
    with pytest.raises(RecordError):
        recover(out, out)


def test_garbage_is_refused_in_one_error(tmp_path):
    for data in (b"", b"not an mcap file at all", os.urandom(4096)):
        p = tmp_path / "g.mcap"
        p.write_bytes(data)
        with pytest.raises(RecordError):
            read_record(p)
    with pytest.raises(RecordError):
        read_record(tmp_path / "missing.mcap")


def test_process_sink_writes_a_finished_file(tmp_path):
    path = tmp_path / "p.mcap"
    sink = ProcessSink(path, blocking=False)
    rec = Recorder(sink, PERIOD)
    sink.put_meta({"rt_ctrl_version": "test", "config": {"a": 1}})
    _feed(rec, [_row(k) for k in range(1234)])
    rec.event(0.5, "stop", "stopped by the operator")
    rec.close({"fault": "STOPPED"})
    assert sink.lost_rows == 0 and sink.writer_error is None
    r = read_record(path)
    assert r.complete and len(r.ticks) == 1234 and r.summary["fault"] == "STOPPED"
    assert not (tmp_path / "p.mcap.writer.log").exists()


def test_csv_export_has_units_in_the_header(tmp_path):
    path = tmp_path / "r.mcap"
    _write_file(path, [_row(k) for k in range(10)])
    out = tmp_path / "r.csv"
    to_csv(read_record(path), out)
    lines = out.read_text().splitlines()
    assert lines[0].split(",") == list(LAYOUT.names)
    assert "q_rad" in lines[0] and "u_nm" in lines[0] and len(lines) == 11
    assert np.isclose(float(lines[8].split(",")[LAYOUT.names.index("q_rad")]), math.sin(1.0))


_KILLED_CONTROLLER = r"""
import sys, time
from rt_ctrl.record.recorder import ProcessSink, Recorder
sink = ProcessSink(sys.argv[1], blocking=False)
rec = Recorder(sink, 1e-3)
sink.put_meta({"rt_ctrl_version": "test"})
k = 0
said = False
zeros = (0.0,) * 3
t0 = time.monotonic()
while True:  # 1 kHz of rows by the wall clock until killed
    now = time.monotonic() - t0
    while k * 1e-3 <= now:
        rec.tick(k, k * 1e-3, time.monotonic(), 0.0, 0.0, k, k, 0, 0, *zeros, 0, 0.0, 0, zeros)
        k += 1
    if k >= 200 and not said:
        print("running", flush=True)
        said = True
    time.sleep(2e-4)
"""


def _finished_by_its_writer(path, timeout_s: float = 10.0):
    """The record once the writer of a killed controller has finished it (it sees the
    pipe close); the last reading if it does not within ``timeout_s``."""
    end = time.monotonic() + timeout_s
    rec = None
    while True:
        try:
            rec = read_record(path)
            if not rec.truncated:
                return rec
        except RecordError:
            pass
        if time.monotonic() > end:
            assert rec is not None, f"{path} never became readable"
            return rec
        time.sleep(0.05)


@pytest.mark.wallclock
def test_kill_9_of_the_controller_leaves_a_finished_file(tmp_path):
    path = tmp_path / "k.mcap"
    proc = subprocess.Popen(
        [sys.executable, "-c", _KILLED_CONTROLLER, str(path)], stdout=subprocess.PIPE, text=True
    )
    assert proc.stdout is not None
    import selectors

    sel = selectors.DefaultSelector()
    sel.register(proc.stdout, selectors.EVENT_READ)
    if not sel.select(timeout=60):
        proc.kill()
        pytest.fail("the recording controller did not start within 60 s")
    assert proc.stdout.readline().strip() == "running"
    time.sleep(0.8)  # let it record for a while (no assertion depends on this time)
    t_kill = time.monotonic()
    os.kill(proc.pid, signal.SIGKILL)
    proc.wait()
    rec = _finished_by_its_writer(path)
    assert not rec.truncated and rec.summary is not None
    assert rec.summary["complete"] == "false"  # the controller never ended it
    n = len(rec.ticks)
    assert n >= 200 and list(rec.ticks["k"]) == list(range(n))
    # wall_s is CLOCK_MONOTONIC, one clock for both processes: no tick after the kill
    # (a tick the dying process ran while its SIGKILL was on the way: a few us at most).
    # How much before it the last one is depends on the scheduler; what the design bounds
    # (one chunk of ticks in the controller) is test_lockstep_hands_over_...'s.
    assert t_kill - rec.ticks["wall_s"][-1] >= -1e-3


def test_record_cli_info_export_recover(tmp_path, capsys):
    import json

    from rt_ctrl.cli import main

    path = tmp_path / "r.mcap"
    _write_file(path, [_row(k) for k in range(300)],
                meta={"rt_ctrl_version": "t", "config": {"controller": {"L": 40.0}}})  # fmt: skip
    assert main(["record", "info", str(path)]) == 0
    out = capsys.readouterr().out
    assert "300" in out and "controller.L = 40.0  (default 80.0)" in out
    assert main(["record", "info", str(path), "--json"]) == 0
    assert json.loads(capsys.readouterr().out)["ticks"] == 300
    assert main(["record", "export", str(path), "--csv", str(tmp_path / "o.csv")]) == 0
    assert (tmp_path / "o.csv").read_text().count("\n") == 301
    cut = tmp_path / "cut.mcap"
    cut.write_bytes(path.read_bytes()[: path.stat().st_size - 50])
    assert main(["record", "recover", str(cut)]) == 0
    assert len(read_record(tmp_path / "cut.recovered.mcap").ticks) == 300
    assert main(["record", "info", str(tmp_path / "missing.mcap")]) != 0


_RSS = r"""
import resource, sys
from rt_ctrl.app import run_config
from rt_ctrl.config import load_config

cfg = load_config(None, [f"loop.duration_s={sys.argv[1]}", "plant.noise_counts=0.5"])
r = run_config(cfg, record=sys.argv[2])
assert r.ticks == round(float(sys.argv[1]) * 1000) and not r.summary["lost"]
print(resource.getrusage(resource.RUSAGE_SELF).ru_maxrss)
"""


def test_memory_does_not_grow_with_the_length_of_a_recorded_run(tmp_path):
    """The loop streams its ticks to the writer: 10x the run, the same peak memory."""

    def peak_kb(duration_s: float) -> int:
        out = subprocess.run(
            [sys.executable, "-c", _RSS, str(duration_s), str(tmp_path / f"{duration_s}.mcap")],
            capture_output=True, text=True, check=True, timeout=300,
        )  # fmt: skip
        return int(out.stdout.split()[-1])

    short, long = peak_kb(20.0), peak_kb(200.0)
    # 180 000 more ticks kept in memory would be 21 MB of packed rows alone
    assert long - short < 4 * 1024, (short, long)
    assert len(read_record(tmp_path / "200.0.mcap").ticks) == 200_000


def _wait_line(proc: subprocess.Popen, stream, text: str, timeout_s: float = 60.0) -> None:
    import selectors

    sel = selectors.DefaultSelector()
    sel.register(stream, selectors.EVENT_READ)
    end = time.monotonic() + timeout_s
    while time.monotonic() < end:
        if sel.select(timeout=end - time.monotonic()):
            line = stream.readline()
            if text in line:
                return
            if not line:
                break
    proc.kill()
    pytest.fail(f"no line with {text!r} from the controller")


@pytest.mark.wallclock
@pytest.mark.parametrize("clock", ["realtime", "lockstep"])
@pytest.mark.parametrize("group", [False, True])
def test_kill_9_of_a_recording_rt_ctrl_run(tmp_path, group, clock):
    """kill -9 of `rt-ctrl run --record` about 1 s in: the controller alone (its writer
    finishes the file), or its whole process group (then `record recover`). The loss is
    bounded in wall time; a lockstep run (1 s chunks) covers 250 s of control in it."""
    path = tmp_path / "run.mcap"
    proc = subprocess.Popen(
        [sys.executable, "-m", "rt_ctrl", "run", f"--set=loop.clock={clock}",
         "--duration", "60" if clock == "realtime" else "36000", "--record", str(path)],
        stderr=subprocess.PIPE, stdout=subprocess.DEVNULL, text=True, start_new_session=True,
    )  # fmt: skip
    assert proc.stderr is not None
    if clock == "realtime":
        _wait_line(proc, proc.stderr, "drive enabled")
    else:  # a lockstep run says nothing: its writer has started once the file has a header,
        # its loop once the file grows past it (a cold start, numba's cache loaded or
        # compiled on a busy machine, can take seconds between the two)
        end = time.monotonic() + 120.0
        while not (path.exists() and path.stat().st_size) and time.monotonic() < end:
            time.sleep(0.01)
        header = path.stat().st_size if path.exists() else 0
        while path.stat().st_size <= header and time.monotonic() < end:
            time.sleep(0.01)
    time.sleep(1.0)  # record for about a second (nothing below depends on this time)
    if group:
        # the writer runs in a session of its own: find it as the controller's child
        from pathlib import Path

        for stat in Path("/proc").glob("[0-9]*/stat"):
            try:
                fields = stat.read_text().rsplit(")", 1)[1].split()
            except OSError:
                continue
            if int(fields[1]) == proc.pid:  # ppid
                os.kill(int(stat.parent.name), signal.SIGKILL)
        t_kill = time.monotonic()  # the writer is gone: nothing after this can be written
    os.kill(proc.pid, signal.SIGKILL)
    if not group:
        t_kill = time.monotonic()  # the controller is gone: its writer has all it will get
    proc.wait()
    if group:
        time.sleep(0.2)
        recover(path, tmp_path / "fixed.mcap")
        rec = read_record(tmp_path / "fixed.mcap")
    else:
        rec = _finished_by_its_writer(path)
    assert rec.summary is not None and rec.summary["complete"] == "false"
    assert rec.meta["driver_kind"] == "sim" and rec.config is not None
    n = len(rec.ticks)
    assert n >= 1, n
    assert list(rec.ticks["k"][:1]) == [0] and (rec.ticks["k"][1:] > rec.ticks["k"][:-1]).all()
    # (a tick the dying process ran while its SIGKILL was on the way: a few us at most;
    # the loss before the kill is a chunk at most by design, see the test below)
    assert t_kill - rec.ticks["wall_s"][-1] >= -1e-3


def test_lockstep_hands_over_a_second_a_chunk_and_wall_clock_a_tenth():
    from rt_ctrl.app import make_recorder
    from rt_ctrl.config import load_config

    lock, _ = make_recorder(load_config(None, []), keep_ticks=True)
    wall, _ = make_recorder(load_config(None, ["loop.clock=realtime"]), keep_ticks=True)
    assert lock.chunk_rows == 1000 and wall.chunk_rows == 100
    _feed(lock, [_row(k) for k in range(2600)])
    lock.close()
    sink = lock.sink
    assert isinstance(sink, MemorySink) and len(sink.ticks) == 2600
    assert len(lock.tail()) >= 500  # the summary's last 0.5 s, across the ring of big chunks


def test_mf4_export_keeps_every_value_and_its_unit(tmp_path, monkeypatch):
    import importlib.util

    asammdf = pytest.importorskip("asammdf")  # the mf4 extra, installed by the test extra
    from rt_ctrl.record import reader
    from rt_ctrl.record.info import export_mf4

    path = tmp_path / "r.mcap"
    rows = [_row(k) for k in range(300)] + [_row(301, torque_actual_nm=math.nan)]
    _write_file(path, rows, meta={"rt_ctrl_version": "t", "config": {}})
    rec = read_record(path)
    monkeypatch.setattr(reader, "TICK_BATCH", 64)  # streamed: appended in five batches
    export_mf4(path, tmp_path / "r.mf4")
    monkeypatch.undo()
    mdf = asammdf.MDF(str(tmp_path / "r.mf4"))
    for f in LAYOUT.fields:
        if f.name == "t_s":
            continue
        sig = mdf.get(f.name)
        assert sig.samples.tobytes() == rec.ticks[f.name].tobytes(), f.name  # NaN too
        assert sig.timestamps.tolist() == rec.ticks["t_s"].tolist()
    assert mdf.get("u_nm").unit == "Nm" and mdf.get("q_rad").unit == "rad"
    assert mdf.get("counts").unit == "counts" and mdf.get("sample").unit == ""
    mdf.close()
    monkeypatch.setattr(importlib.util, "find_spec", lambda n, *a: None)
    with pytest.raises(RecordError, match=r"pip install 'rt-ctrl\[mf4\]'"):
        export_mf4(path, tmp_path / "no.mf4")
    monkeypatch.undo()
    with pytest.raises(RecordError, match="no ticks"):
        empty = tmp_path / "e.mcap"
        _write_file(empty, [])
        export_mf4(empty, tmp_path / "e.mf4")


def test_a_writer_that_dies_is_named_in_the_summary(tmp_path, monkeypatch):
    from rt_ctrl.app import run_config
    from rt_ctrl.config import load_config
    from rt_ctrl.record import process_sink
    from rt_ctrl.runtime.summary import format_summary

    real = process_sink.create_new

    def full_disk(path, what="output", mode=0o644):
        if what == "--record":  # the record's descriptor writes to a full disk
            return os.open("/dev/full", os.O_WRONLY | os.O_CLOEXEC)
        return real(path, what, mode)

    monkeypatch.setattr(process_sink, "create_new", full_disk)
    cfg = load_config(None, ["loop.duration_s=0.5"])
    result = run_config(cfg, record=tmp_path / "full.mcap")
    s = result.summary
    # the rows may all fit in the pipe before the writer dies: the run is lost either way
    assert s["lost"] and s["lost_record_rows"] in (0, 500)
    assert "record writer exited with 1" in s["record_error"]
    assert "No space left on device" in s["record_error"]
    text = format_summary(s)
    assert "record           failed: record writer exited with 1" in text
    assert "exit status 4" in text and "fell behind" not in text
    monkeypatch.undo()
    clean = run_config(cfg, record=tmp_path / "ok.mcap").summary
    assert clean["record_error"] is None and not clean["lost"]
