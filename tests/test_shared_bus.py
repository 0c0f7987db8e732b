"""The shared virtual bus (drivers/unix_bus.py) and the rig's private link directory.

In process: the server is serviced by hand (select, then ``service``), so nothing
waits on the wall clock beyond a select that already has data."""

from __future__ import annotations

import os
import pwd
import select
import socket
import stat
import subprocess
import sys
from pathlib import Path

import can
import pytest
from hypothesis import given
from hypothesis import strategies as st

from rt_ctrl.drivers import bus_codec as bc
from rt_ctrl.drivers import rundir
from rt_ctrl.drivers.unix_bus import BusServer, UnixCanBus, from_datagram, to_datagram
from rt_ctrl.errors import DriverInitError

ROOT = Path(__file__).resolve().parent.parent


@pytest.fixture
def short_dir(tmp_path_factory):
    # AF_UNIX paths are limited to 107 bytes: a short private directory
    import tempfile

    d = Path(tempfile.mkdtemp(prefix="rtb-"))
    yield rundir.private_dir(d / "run")
    import shutil

    shutil.rmtree(d, ignore_errors=True)


def _pump(server: BusServer, rounds: int = 5) -> None:
    for _ in range(rounds):
        ready, _, _ = select.select(server.fds(), [], [], 0.05)
        if not ready:
            return
        server.service(ready)


def test_a_frame_reaches_every_other_participant_once(short_dir) -> None:
    got: list[can.Message] = []
    server = BusServer(short_dir / "bus")
    drive = server.hub.attach(got.append, "drive")
    a = can.Bus(interface="rtbus", channel=str(short_dir / "bus"))
    b = can.Bus(interface="rtbus", channel=str(short_dir / "bus"))
    try:
        _pump(server)
        assert server.clients == 2
        a.send(can.Message(arbitration_id=0x080, data=b"", is_extended_id=False))
        _pump(server)
        assert [m.arbitration_id for m in got] == [0x080]  # the in-process drive
        m = b.recv(1.0)
        assert m is not None and m.arbitration_id == 0x080 and m.dlc == 0
        assert a.recv(0.0) is None  # never back to its sender
        drive.send(can.Message(arbitration_id=0x181, data=bytes(range(8)), is_extended_id=False))
        for bus in (a, b):  # the drive's answer reaches every client
            m = bus.recv(1.0)
            assert m is not None and m.arbitration_id == 0x181 and bytes(m.data) == bytes(range(8))
    finally:
        a.shutdown()
        b.shutdown()
        _pump(server)
        server.close()
    assert server.clients == 0 and not (short_dir / "bus").exists()


def test_a_client_that_does_not_read_loses_frames_and_the_bus_goes_on(short_dir) -> None:
    server = BusServer(short_dir / "bus")
    drive = server.hub.attach(lambda m: None, "drive")
    idle = UnixCanBus(str(short_dir / "bus"))
    try:
        _pump(server)
        for i in range(20000):  # far more than a socket buffer holds
            drive.send(can.Message(arbitration_id=0x181, data=i.to_bytes(4, "little")))
        assert server.dropped > 0  # counted, and no send above blocked
    finally:
        idle.shutdown()
        server.close()


def test_a_reader_that_falls_behind_gets_every_frame_late_and_in_order(short_dir) -> None:
    """A socket's kernel buffer holds a few hundred frames, tens of milliseconds of the
    loop's traffic: a python-can reader stalled that long must not lose the SYNCs it came
    to see. The server keeps them for it."""
    server = BusServer(short_dir / "bus")
    drive = server.hub.attach(lambda m: None, "drive")
    late = UnixCanBus(str(short_dir / "bus"))
    try:
        _pump(server)
        n = 3000  # 0.7 s of the 1 kHz loop's frames, far more than the kernel queues
        for i in range(n):
            drive.send(can.Message(arbitration_id=0x080 + (i % 2), data=i.to_bytes(4, "little")))
        assert server.dropped == 0 and server.fds_out()
        got = []
        while len(got) < n:
            _, writable, _ = select.select([], server.fds_out(), [], 0.0)
            server.flush(writable)
            m = late.recv(0.5)
            assert m is not None, len(got)
            got.append(int.from_bytes(m.data, "little"))
        assert got == list(range(n)) and server.dropped == 0
    finally:
        late.shutdown()
        server.close()


def test_garbage_on_the_socket_is_counted_and_dropped(short_dir) -> None:
    got: list[can.Message] = []
    server = BusServer(short_dir / "bus")
    server.hub.attach(got.append, "drive")
    raw = socket.socket(socket.AF_UNIX, socket.SOCK_SEQPACKET)
    raw.connect(str(short_dir / "bus"))
    try:
        _pump(server)
        raw.send(b"\x00" * 3)
        raw.send(bc.encode(1.0, 0x080, 0, 0, b""))
        _pump(server)
        assert server.frames_bad == 1 and [m.arbitration_id for m in got] == [0x080]
    finally:
        raw.close()
        server.close()


@pytest.mark.skipif(os.geteuid() != 0, reason="needs root to act as another user")
def test_another_user_cannot_join(short_dir) -> None:
    server = BusServer(short_dir / "bus")
    for d in (short_dir.parent, short_dir):  # let the other user reach the socket at all
        os.chmod(d, 0o755)
    os.chmod(short_dir / "bus", 0o666)
    nobody = pwd.getpwnam("nobody")
    code = (
        "import os, socket, sys\n"
        f"os.setgid({nobody.pw_gid}); os.setuid({nobody.pw_uid})\n"
        "s = socket.socket(socket.AF_UNIX, socket.SOCK_SEQPACKET)\n"
        f"s.connect({str(short_dir / 'bus')!r})\n"
        "s.settimeout(5); print(repr(s.recv(64)))\n"
    )
    proc = subprocess.Popen([sys.executable, "-c", code], stdout=subprocess.PIPE, text=True)
    try:
        for _ in range(100):
            _pump(server, 1)
            if server.refused:
                break
        out, _ = proc.communicate(timeout=10)
    finally:
        server.close()
    assert server.refused == 1 and server.clients == 0
    assert out.strip() == "b''"  # the server hung up on it


_flags = st.sampled_from([0, bc.EXTENDED, bc.REMOTE, bc.FD, bc.FD | bc.BRS, bc.ERROR])


@given(st.binary(max_size=90))
def test_any_datagram_decodes_or_is_a_codec_error(data: bytes) -> None:
    try:
        ts, arb, dlc, flags, payload = bc.decode(data)
    except bc.BusCodecError:
        return
    assert bc.encode(ts, arb, dlc, flags, payload) == data


@given(st.integers(0, 0x7FF), st.binary(max_size=8), st.booleans())
def test_a_message_survives_the_round_trip(arb: int, data: bytes, ext: bool) -> None:
    msg = can.Message(timestamp=12.5, arbitration_id=arb, data=data, is_extended_id=ext)
    back = from_datagram(to_datagram(msg))
    assert back.equals(msg, timestamp_delta=0.0, check_channel=False, check_direction=False)


def test_the_interface_is_registered_and_a_missing_bus_is_one_line(tmp_path) -> None:
    assert can.interfaces.BACKENDS["rtbus"] == ("rt_ctrl.drivers.unix_bus", "UnixCanBus")
    with pytest.raises(can.CanInitializationError, match="is the virtual rig running"):
        can.Bus(interface="rtbus", channel=str(tmp_path / "none"))


# ----------------------------------------------------------------- the link directory


def test_the_runtime_directory_is_per_user(tmp_path) -> None:
    run = tmp_path / "run"
    run.mkdir()
    assert rundir.default_dir({"XDG_RUNTIME_DIR": str(run)}) == run / "rt-ctrl"
    cache = tmp_path / "cache"
    assert rundir.default_dir({"XDG_CACHE_HOME": str(cache)}) == cache / "rt-ctrl" / "run"
    assert rundir.default_dir({"XDG_RUNTIME_DIR": "relative"}).name == "run"
    assert rundir.resolve("can", tmp_path) == str(tmp_path / "can")
    for name in ("/dev/ttyUSB0", "can0", "loop://", "COM3"):
        assert rundir.resolve(name, tmp_path) == name


def test_a_private_directory_is_created_0700_and_narrowed(tmp_path) -> None:
    d = rundir.private_dir(tmp_path / "a" / "b")
    assert stat.S_IMODE(d.stat().st_mode) == 0o700
    d.chmod(0o755)
    rundir.private_dir(d)
    assert stat.S_IMODE(d.stat().st_mode) == 0o700


def test_a_planted_symlink_or_file_is_refused(tmp_path) -> None:
    victim = tmp_path / "victim"
    victim.mkdir()
    (tmp_path / "link").symlink_to(victim)
    with pytest.raises(DriverInitError, match="found a symlink"):
        rundir.private_dir(tmp_path / "link")
    (tmp_path / "file").write_text("x")
    with pytest.raises(DriverInitError, match="not a directory"):
        rundir.private_dir(tmp_path / "file")


@pytest.mark.skipif(os.geteuid() != 0, reason="needs root to make another user's directory")
def test_another_users_directory_is_refused(tmp_path) -> None:
    d = tmp_path / "theirs"
    d.mkdir(mode=0o700)
    os.chown(d, pwd.getpwnam("nobody").pw_uid, -1)
    with pytest.raises(DriverInitError, match="owned by uid 0, found uid"):
        rundir.private_dir(d)


def test_a_second_lock_on_one_directory_is_refused_naming_the_first(tmp_path) -> None:
    first = rundir.DirLock(rundir.private_dir(tmp_path))
    try:
        pid = rf"another sim-plant serve \(pid {os.getpid()}\)"
        with pytest.raises(DriverInitError, match=pid):
            rundir.DirLock(tmp_path)
    finally:
        first.release()
    rundir.DirLock(tmp_path).release()  # free again once released
    assert not (tmp_path / rundir.LOCK_NAME).exists()


def test_a_link_replaces_only_links_and_is_removed_only_if_still_ours(tmp_path) -> None:
    p = rundir.link(tmp_path, "can", "/dev/pts/999")
    assert os.readlink(p) == "/dev/pts/999"
    rundir.link(tmp_path, "can", "/dev/pts/998")  # a stale link of a dead rig: replaced
    rundir.unlink_if(p, "/dev/pts/999")  # not ours any more: kept
    assert p.is_symlink()
    rundir.unlink_if(p, "/dev/pts/998")
    assert not p.exists() and not p.is_symlink()
    (tmp_path / "encoder").write_text("a file of the user's")
    with pytest.raises(DriverInitError, match="not a link"):
        rundir.link(tmp_path, "encoder", "/dev/pts/997")
    assert (tmp_path / "encoder").read_text() == "a file of the user's"


def test_a_second_serve_on_the_same_directory_refuses_in_one_line(short_dir) -> None:
    lock = rundir.DirLock(short_dir)  # as a first rig holds it
    try:
        out = subprocess.run(
            [sys.executable, "-m", "rt_ctrl.sim_plant", "serve", "--link-dir", str(short_dir),
             "--duration", "1"],
            capture_output=True, text=True, timeout=120, cwd=ROOT,
        )  # fmt: skip
    finally:
        lock.release()
    assert out.returncode == 3, out.stderr
    (line,) = out.stderr.splitlines()
    assert line.startswith("sim-plant: device error: another sim-plant serve (pid ")


@pytest.mark.skipif(os.geteuid() != 0, reason="needs root to act as another user")
def test_a_pty_the_rig_holds_exclusive_refuses_a_second_program() -> None:
    from rt_ctrl.config import load_config
    from rt_ctrl.sim_plant.serve import RigServer

    server = RigServer(load_config(), "sync", echo=False)
    try:
        os.chmod(server.can.path, 0o666)
        nobody = pwd.getpwnam("nobody")
        code = (
            "import os, sys\n"
            f"os.setgid({nobody.pw_gid}); os.setuid({nobody.pw_uid})\n"
            "try:\n"
            f"    os.close(os.open({server.can.path!r}, os.O_RDWR | os.O_NOCTTY)); print('open')\n"
            "except OSError as e:\n"
            "    print(e.errno)\n"
        )

        def other_program() -> str:
            return subprocess.run(
                [sys.executable, "-c", code], capture_output=True, text=True, timeout=60
            ).stdout.strip()

        assert other_program() == "open"
        server._on_can_bytes(b"C\rS8\r\rO\r")  # a client opens the channel
        assert server.can.exclusive
        import errno

        assert other_program() == str(errno.EBUSY)
        server._on_can_bytes(b"C\r")  # and closes it
        assert other_program() == "open"
    finally:
        server.close()
