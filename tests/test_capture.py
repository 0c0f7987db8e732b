"""The CAN capture tap: frames in and out of the master, written by python-can's writers."""

from __future__ import annotations

import can
import pytest

from rt_ctrl.drivers.can_hub import CanHub
from rt_ctrl.drivers.capture import (
    CAN_FRAME,
    CanCapture,
    CaptureBus,
    can_log_problem,
    unpack_frames,
)
from rt_ctrl.record.recorder import ProcessSink


def test_tap_packs_every_frame_both_ways():
    hub = CanHub()
    chunks: list[bytes] = []
    cap = CanCapture(lambda v: chunks.append(bytes(v)), frames=4)
    bus = CaptureBus(hub.bus("master"), cap)
    other = hub.bus("drive")
    for i in range(5):
        bus.send(can.Message(arbitration_id=0x80, data=b"", is_extended_id=False))
        other.send(can.Message(arbitration_id=0x181, data=bytes([i] * 8), is_extended_id=False))
        assert bus.recv(0.0).data == bytes([i] * 8)
    assert len(chunks) == 2  # 10 frames: two full buffers of 4, two frames still waiting
    bus.shutdown()
    frames = [m for c in chunks for m in unpack_frames(c)]
    assert len(frames) == 10 and cap.frames == 10
    assert [m.is_rx for m in frames] == [False, True] * 5
    assert frames[-1].arbitration_id == 0x181 and frames[-1].data == bytes([4] * 8)
    assert frames[0].dlc == 0 and all(len(c) % CAN_FRAME.size == 0 for c in chunks)


@pytest.mark.parametrize("suffix", [".log", ".asc", ".blf", ".mf4"])
def test_capture_file_reads_back_with_python_can(tmp_path, suffix):
    if suffix == ".mf4":
        pytest.importorskip("asammdf")  # the mf4 extra (installed by the test extra)
    path = tmp_path / f"cap{suffix}"
    sink = ProcessSink(None, can_log=path)
    cap = CanCapture(sink.put_can, frames=64)
    hub = CanHub()
    bus = CaptureBus(hub.bus("master"), cap)
    drive = hub.bus("drive")
    for i in range(100):
        bus.send(can.Message(arbitration_id=0x80, data=b"", is_extended_id=False))
        drive.send(can.Message(arbitration_id=0x181, data=i.to_bytes(8, "little"),
                               is_extended_id=False))  # fmt: skip
        bus.recv(0.0)
    bus.shutdown()
    sink.close()
    assert sink.writer_error is None
    msgs = list(can.LogReader(path))
    assert len(msgs) == 200
    syncs = [m for m in msgs if m.arbitration_id == 0x80]
    tpdos = [m for m in msgs if m.arbitration_id == 0x181]
    assert len(syncs) == 100 and len(tpdos) == 100
    assert [int.from_bytes(m.data, "little") for m in tpdos] == list(range(100))


def test_a_capture_python_can_cannot_write_is_refused_before_the_run(tmp_path, capsys, monkeypatch):
    import importlib.util

    from rt_ctrl.cli import main

    assert can_log_problem("x.blf") is None and can_log_problem("X.ASC") is None
    for bad in ("x.pcap", "x", "x.mcap"):
        assert "expected a file ending in one of .asc, .blf" in (can_log_problem(bad) or "")
    out = tmp_path / "cap.pcap"
    code = main(["run", "--set", "driver.kind=sim_can", "--can-log", str(out)])
    assert code == 2 and "got '.pcap'" in capsys.readouterr().err and not out.exists()
    real = importlib.util.find_spec
    monkeypatch.setattr(
        importlib.util, "find_spec", lambda n, *a: None if n == "asammdf" else real(n, *a)
    )
    assert "need the asammdf package (pip install 'rt-ctrl[mf4]')" in (
        can_log_problem("x.mf4") or ""
    )


def test_a_capture_format_that_loses_frames_or_cannot_be_read_back_is_refused():
    """Newcomer 1: `--can-log t.db` kept 3 006 of 8 475 frames and said `lost: false`;
    `.txt` was accepted but cannot be read back."""
    from rt_ctrl.drivers.capture import CAPTURE_FORMATS, can_log_problem

    assert ".db" not in CAPTURE_FORMATS and ".txt" not in CAPTURE_FORMATS
    assert "drops the frames" in (can_log_problem("t.db") or "")
    assert "cannot read it back" in (can_log_problem("t.txt") or "")
    for ext in (".asc", ".blf", ".csv", ".log", ".trc"):
        assert can_log_problem(f"t{ext}") is None


@pytest.mark.parametrize("ext", [".asc", ".blf", ".csv", ".log", ".trc", ".mf4"])
def test_every_capture_format_keeps_every_frame_and_checks_it(tmp_path, ext):
    import time

    from rt_ctrl.drivers.capture import CAN_FRAME
    from rt_ctrl.record.writer import _CanLog

    if ext == ".mf4":
        pytest.importorskip("asammdf")
    n = 8475
    rows = (
        CAN_FRAME.pack(time.time() + i * 1e-4, 0x181 if i % 2 else 0x80, i % 2, 8 * (i % 2),
                       bytes(8))
        for i in range(n)
    )  # fmt: skip
    payload = b"".join(rows)
    log = _CanLog(str(tmp_path / f"c{ext}"))
    for k in range(0, len(payload), CAN_FRAME.size * 100):
        log.frames_in(payload[k : k + CAN_FRAME.size * 100])
    assert log.close() is None and log.frames == n


def test_a_capture_short_of_what_was_seen_is_named_and_the_run_lost(tmp_path, monkeypatch):
    import rt_ctrl.record.writer as writer
    from rt_ctrl.cli import main

    real = writer._CanLog.close

    def short(self):
        self.frames += 1  # as if one frame never reached the file
        return real(self)

    monkeypatch.setattr(writer._CanLog, "close", short)
    args = ["run", "--set", "driver.kind=sim_can", "--duration", "0.2", "--json"]
    assert (
        main([*args, "--can-log", str(tmp_path / "c.log"), "--record", str(tmp_path / "r.mcap")])
        == 4
    )


def test_the_commands_do_not_import_asammdf_until_mf4_is_asked_for():
    """Newcomer 14: the mf4 extra made every command import asammdf and pandas."""
    import subprocess
    import sys

    pytest.importorskip("asammdf")
    code = (
        "import sys\n"
        "from rt_ctrl.cli import main\n"
        "main(['run', '--duration', '0.05', '--json'])\n"
        "assert sys.modules.get('asammdf') is None and 'pandas' not in sys.modules\n"
        "from rt_ctrl.drivers.capture import load_mf4\n"
        "assert load_mf4() and sys.modules['asammdf'] is not None\n"
        "import can.io.mf4\n"
        "assert can.io.mf4.asammdf is not None\n"
        "print('ok')\n"
    )
    out = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True, timeout=120)
    assert out.stdout.strip().endswith("ok"), out.stderr
