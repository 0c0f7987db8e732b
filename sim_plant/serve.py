"""``sim-plant serve``: the virtual rig as its own process, behind the rig's real protocols.

Three ways in, one bus behind them (a :class:`~drivers.can_hub.CanHub` in this
process, so every participant sees every frame of the others, as on a real bus):

* SLCAN on a pseudo-terminal, as a USB-CAN adapter exposes the bus: python-can's
  ``slcan`` (or rt-ctrl's ``rtslcan``) with ``channel=<pty>`` connects
  (drivers.slcan_codec). One program at a time: the pty is made exclusive
  (TIOCEXCL) while a client has the channel open;
* the shared virtual bus, a Unix socket (drivers/unix_bus.py, python-can interface
  ``rtbus``), which any number of python-can programs join at once;
* the serial encoder on a second pty.

Nothing depends on kernel vcan. The devices are linked in the per-user runtime
directory (drivers/rundir.py: ``--link-dir``, default ``$XDG_RUNTIME_DIR/rt-ctrl``),
as ``can``, ``encoder`` and ``bus``, the names configs/hil.yaml and configs/bus.yaml
use; a second ``sim-plant serve`` on the same directory refuses; the links are
removed at exit. The paths are printed and can be written to ``--paths-file``.

Time: ``sync`` mode advances the plant one 0x1006 period per SYNC
(deterministic, whatever the wall clock does); ``wall`` mode advances it by
the monotonic clock. In both modes the drive supervises the controller's
heartbeat and RPDOs on the monotonic clock, so a controller that dies (and
sends no more SYNC) is noticed and the torque dropped per 0x6007.

Every drive event (state change, fault, lost communication) is printed as one
JSON line on stdout and appended to ``--status-file``.
"""

from __future__ import annotations

import contextlib
import fcntl
import json
import os
import select
import signal
import struct
import subprocess
import sys
import termios
import time
import tty
from collections.abc import Callable
from pathlib import Path
from typing import Any

import can

from rt_ctrl.config import Config
from rt_ctrl.config.fault_plan import FaultPlan
from rt_ctrl.drivers import rundir
from rt_ctrl.drivers.can_hub import CanHub
from rt_ctrl.drivers.canopen_codec import NmtState
from rt_ctrl.drivers.slcan_codec import BEL, CR, LineSplitter, SlcanError, decode_line, encode_frame
from rt_ctrl.drivers.unix_bus import BusServer
from rt_ctrl.files import atomic_output, open_append
from rt_ctrl.sim_plant.faults import FaultInjector, plan_of
from rt_ctrl.sim_plant.playback import CapturedFrame, CapturePlayback
from rt_ctrl.sim_plant.rig import build_rig
from rt_ctrl.sim_plant.virtual_drive import VirtualDrive
from rt_ctrl.sim_plant.virtual_encoder import VirtualSerialEncoder

#: sync mode: longest an encoder request waits for the SYNC of its tick [s] (a request
#: no SYNC follows: an encoder read without a drive, a lost SYNC)
ENCODER_HOLD_S = 0.02
OUT_LIMIT = 65536  #: backlog a pty end keeps for a slow reader [bytes]; beyond it lines drop
#: a pty kept exclusive for a client that has been silent this long is released [s]
#: (a client killed without closing the channel: the next one must be able to open it)
EXCLUSIVE_SILENCE_S = 0.5
_FIONREAD = struct.Struct("I")


class PtyEnd:
    """The device side (master) of a pseudo-terminal; ``path`` is the side a client opens."""

    def __init__(self) -> None:
        self.fd, self._slave = os.openpty()
        tty.setraw(self._slave)  # no echo, no CR/LF translation: the bytes are the protocol
        tty.setraw(self.fd)
        os.set_blocking(self.fd, False)
        self.path = os.ttyname(self._slave)
        self.timeout: float | None = 0.0
        self.dropped = 0  #: bytes not written because the client is not reading
        self.dropped_writes = 0  #: whole lines or replies dropped (never part of one)
        self._out = bytearray()  # what a partial write left, sent before anything newer
        self.exclusive = False  #: TIOCEXCL set: no other program may open the client side
        self.last_rx = 0.0  #: monotonic time of the last bytes from the client [s]

    def set_exclusive(self, on: bool) -> None:
        """TIOCEXCL (on) or TIOCNXCL: while on, open() of ``path`` fails with EBUSY for
        every program without CAP_SYS_ADMIN; the client that has it open keeps it."""
        if on == self.exclusive:
            return
        with contextlib.suppress(OSError):
            fcntl.ioctl(self._slave, termios.TIOCEXCL if on else termios.TIOCNXCL)
            self.exclusive = on

    @property
    def in_waiting(self) -> int:
        buf = fcntl.ioctl(self.fd, termios.FIONREAD, b"\0\0\0\0")
        return _FIONREAD.unpack(buf)[0]

    def read(self, size: int = 1) -> bytes:
        try:
            data = os.read(self.fd, size)
        except (BlockingIOError, InterruptedError):
            return b""
        if data:
            self.last_rx = time.monotonic()
        return data

    def write(self, data: bytes) -> int:
        """Queue ``data`` (one SLCAN line or one encoder reply) and send what the pty takes.

        A partial write keeps the rest for :meth:`flush_out`, so a line is never cut.
        When the client does not read and the backlog passes :data:`OUT_LIMIT`, the
        new ``data`` is dropped whole and counted (``dropped``, ``dropped_writes``).
        """
        out = self._out
        if len(out) + len(data) > OUT_LIMIT:
            self.dropped += len(data)
            self.dropped_writes += 1
            self.flush_out()
            return 0
        out += data
        self.flush_out()
        return len(data)

    def flush_out(self) -> None:
        """Send as much of the backlog as the pty takes now; never blocks."""
        out = self._out
        while out:
            try:
                n = os.write(self.fd, out)
            except (BlockingIOError, InterruptedError):
                return
            except OSError:  # the client side is gone: nothing to deliver to
                self.dropped += len(out)
                self.dropped_writes += 1
                out.clear()
                return
            del out[:n]

    @property
    def pending_out(self) -> int:
        """Bytes queued and not yet taken by the pty."""
        return len(self._out)

    def reset_input_buffer(self) -> None:
        while self.read(4096):
            pass

    def close(self) -> None:
        self.set_exclusive(False)
        for fd in (self.fd, self._slave):
            with contextlib.suppress(OSError):
                os.close(fd)


class RigServer:
    """Virtual drive and encoder behind an SLCAN pty, the shared bus and a serial pty.

    ``bus_path``: where to host the shared bus (None: no bus, the pty alone).
    """

    def __init__(
        self,
        cfg: Config,
        mode: str = "sync",
        status_file: str | None = None,
        poll_s: float = 1e-3,
        echo: bool = True,
        plan: FaultPlan | None = None,
        playback: list[CapturedFrame] | None = None,
        bus_path: str | Path | None = None,
    ) -> None:
        if mode not in ("sync", "wall"):
            raise ValueError(f"mode must be sync or wall, got {mode!r}")
        self.mode = mode
        self.poll_s = poll_s
        self.echo = echo
        self._status = open_append(status_file, "--status-file") if status_file else None
        self.can = PtyEnd()
        self.enc_port = PtyEnd()
        self.hub = CanHub()
        self._drive_ep = self.hub.attach(self._to_drive, "drive")
        self._pty_ep = self.hub.attach(self._to_pty, "slcan pty")
        self.bus = BusServer(bus_path, self.hub, self.emit) if bus_path is not None else None
        self.rig = build_rig(cfg)
        t0 = time.monotonic()

        def since_start() -> float:
            return time.monotonic() - t0

        wall = since_start if mode == "wall" else None
        plan = plan_of(cfg) if plan is None else plan
        self.faults = self._injector(plan, since_start) if plan else None
        inj = self.faults
        self.drive = VirtualDrive(
            self.rig,
            self._send_frame if inj is None else inj.from_drive,
            node_id=cfg.driver.node_id,
            clock=wall if inj is None or wall else inj.sync_time,
            supervision_clock=since_start,
            sync_stepped=wall is None,
            on_event=self._event,
        )
        e = cfg.driver.encoder
        self._frame_in = self.drive.on_frame if inj is None else inj.to_drive
        #: drive-side playback of a capture: it answers the master instead of the drive
        self.playback = CapturePlayback(playback, self._send_frame) if playback else None
        if self.playback is not None:
            self._frame_in = self.playback.on_frame
        if inj is not None:
            inj.drive = self.drive
        # wall mode: the encoder samples the arm when it is asked, as a real one does
        # (the plant advanced to now); sync mode: the arm of the last SYNC
        position = self.drive.position_now if mode == "wall" else lambda: self.drive.position
        self.encoder = VirtualSerialEncoder(
            self.enc_port if inj is None else inj.port(self.enc_port),
            position if inj is None else (lambda: inj.encoder_counts(position())),
            cfg.encoder.counts_per_rev,
            e.single_turn_bits,
            e.multi_turn_bits,
        )
        self._lines = LineSplitter()
        self.channel_open = False
        self.slcan_errors = 0
        self.second_client_events = 0
        self._reopen_reported = False
        self._stop = False
        self._held_since: float | None = None  # an encoder request waiting for its SYNC
        self._answered_at_sync = -1

    # ------------------------------------------------------------------ the bus

    def _send_frame(self, arb: int, data: bytes) -> None:
        """A frame of the drive (or of the injector, as another node): onto the bus."""
        self._drive_ep.send(can.Message(arbitration_id=arb, data=data, is_extended_id=False))

    def _to_drive(self, msg: can.Message) -> None:
        if msg.is_extended_id or msg.is_remote_frame or msg.is_error_frame or msg.is_fd:
            return
        self._frame_in(msg.arbitration_id, bytes(msg.data))
        if self.drive.nmt is not NmtState.OPERATIONAL:
            self._reopen_reported = False

    def _to_pty(self, msg: can.Message) -> None:
        if self.channel_open and not (msg.is_error_frame or msg.is_fd or msg.is_remote_frame):
            self.can.write(encode_frame(msg.arbitration_id, bytes(msg.data), msg.is_extended_id))

    # ------------------------------------------------------------------ SLCAN side

    def _on_can_bytes(self, data: bytes) -> None:
        for line in self._lines.feed(data):
            try:
                cmd = decode_line(line)
            except SlcanError:
                self.slcan_errors += 1
                self.can.write(BEL)
                continue
            kind = cmd.kind
            if kind == "frame":
                if self.channel_open and not cmd.remote:
                    self._pty_ep.send(
                        can.Message(
                            arbitration_id=cmd.arbitration_id,
                            data=cmd.data,
                            is_extended_id=cmd.extended,
                        )
                    )
            elif kind in ("O", "L"):
                self._note_reopen()
                self.channel_open = True
                self.can.set_exclusive(True)  # one client on the pty: no second opens it
                self.can.write(CR)
            elif kind == "C":
                self._note_reopen()
                self.channel_open = False
                self.can.set_exclusive(False)
                self.can.write(CR)
            elif kind == "V":
                self.can.write(b"V1013" + CR)
            elif kind == "N":
                self.can.write(b"NRTSM" + CR)
            elif kind != "empty":
                self.can.write(CR)  # bitrate and other settings: accepted

    # ------------------------------------------------------------------ faults

    def _injector(self, plan: FaultPlan, now: Callable[[], float]) -> FaultInjector:
        """The plan's injector on this server's frame and encoder paths (docs/faults.md)."""
        return FaultInjector(
            plan,
            lambda arb, data: self.drive.on_frame(arb, data),
            self._send_frame,
            now=now,
            on_die=self._die,
            on_event=self._event,
        )

    def _die(self, how: str) -> None:
        if how == "kill":
            os.kill(os.getpid(), signal.SIGKILL)
        self.stop()  # "exit": the serving loop ends, the process exits

    def _note_reopen(self) -> None:
        """The channel closed or opened while the drive is NMT operational.

        A controller leaves operational (NMT 0x80) before it closes the channel, so
        this is a second program opening the pty (python-can sends C, S8, O): it
        closes the channel under the running controller, and the two then steal
        each other's frames. (Or a new controller after one that died unclosed.)"""
        if self.drive.nmt is not NmtState.OPERATIONAL or self._reopen_reported:
            return
        self._reopen_reported = True  # once per operational phase: one clear line
        self.second_client_events += 1
        self.emit(
            {
                "event": "second_client",
                "message": "the SLCAN channel was closed or opened while the drive is "
                "operational: a second program on the CAN pty steals frames from the running "
                "controller (or a new controller started after one that died)",
                "syncs": self.drive.syncs,
            }
        )

    # ------------------------------------------------------------------ events

    def _event(self, ev: dict[str, Any]) -> None:
        self.emit(ev)

    def emit(self, ev: dict[str, Any]) -> None:
        line = json.dumps(ev, sort_keys=True)
        if self.echo:
            print(line, flush=True)
        if self._status is not None:
            self._status.write(line + "\n")
            self._status.flush()

    # ------------------------------------------------------------------ loop

    def stop(self, *_: object) -> None:
        self._stop = True

    def _encoder_due(self, now: float) -> bool:
        """Whether a waiting encoder request is answered now.

        Wall mode: at once; the encoder samples the arm as it is now. Sync mode: the
        arm moves only at SYNCs and the reply must carry the position of this tick's
        SYNC, which the controller sends just before its request, but on another pty,
        whose bytes may arrive later: the request waits for a SYNC newer than the last
        answer, at most ``ENCODER_HOLD_S``."""
        if self.mode == "wall":
            return True
        if self.drive.syncs != self._answered_at_sync:
            return True
        if self._held_since is None:
            self._held_since = now
        return now - self._held_since > ENCODER_HOLD_S

    def serve(self, duration_s: float | None = None) -> None:
        """Serve until stopped (SIGTERM/SIGINT) or for duration_s [s] of wall time.

        One select() over every descriptor, with the time to the next due work as
        its timeout (the drive's poll, a held encoder request): nothing here spins,
        so under SCHED_FIFO the rig never takes the CPU from the kernel threads that
        deliver the ptys' bytes.
        """
        can_fd, enc_fd = self.can.fd, self.enc_port.fd
        end = None if duration_s is None else time.monotonic() + duration_s
        next_poll = 0.0
        self._held_since = None
        self._answered_at_sync = -1
        drive, bus = self.drive, self.bus
        while not self._stop:
            now = time.monotonic()
            if end is not None and now >= end:
                break
            fds = [can_fd, *bus.fds()] if bus is not None else [can_fd]
            if self._held_since is None:
                fds.append(enc_fd)
                wait = next_poll - now
            else:
                wait = min(next_poll - now, self._held_since + ENCODER_HOLD_S - now)
            out = bus.fds_out() if bus is not None else []
            ready, writable, _ = select.select(fds, out, [], max(0.0, wait))
            if writable and bus is not None:
                bus.flush(writable)
            if can_fd in ready:
                data = self.can.read(4096)
                if data:
                    self._on_can_bytes(data)
            if bus is not None and ready:
                bus.service(ready)
            if enc_fd in ready or self._held_since is not None:
                now = time.monotonic()
                if self._encoder_due(now):
                    self.encoder.service()
                    self._answered_at_sync = drive.syncs
                    self._held_since = None
            now = time.monotonic()
            if now >= next_poll:
                drive.poll()
                next_poll = now + self.poll_s
                if self.faults is not None:
                    self.faults.watch()  # the drive's own reactions change the torque too
                if self.can.exclusive and now - self.can.last_rx > EXCLUSIVE_SILENCE_S:
                    self.can.set_exclusive(False)  # its client died without closing
        self._report()

    def _report(self) -> None:
        if self.faults is not None:
            self.emit({"event": "inject_report", **self.faults.report()})
        if self.playback is not None:
            pb = self.playback
            self.emit({
                "event": "playback", "report": pb.report(), "finished": pb.finished,
                "master_frames": pb.master_frames, "matched": pb.matched, "repeated": pb.repeated,
                "first_difference": str(pb.first_difference) if pb.first_difference else None,
            })  # fmt: skip
            if self.can.pending_out or self.enc_port.pending_out:
                self.can.flush_out()
                self.enc_port.flush_out()
        bus = self.bus
        self.emit(
            {
                "event": "exit",
                "syncs": self.drive.syncs,
                "rx_errors": self.drive.rx_errors,
                "slcan_errors": self.slcan_errors,
                "encoder_requests": self.encoder.requests,
                "encoder_replies": self.encoder.replies,
                "encoder_garbage_bytes": self.encoder.garbage_bytes,
                "dropped_bytes": self.can.dropped + self.enc_port.dropped,
                "dropped_writes": self.can.dropped_writes + self.enc_port.dropped_writes,
                "bus_dropped": bus.dropped if bus is not None else 0,
                "bus_frames_bad": bus.frames_bad if bus is not None else 0,
                "second_client_events": self.second_client_events,
                "state": self.drive.state.name,
                "torque_nm": self.rig.applied_nm,
                "q_rad": self.rig.plant.q,
            }
        )

    def close(self) -> None:
        self.can.close()
        self.enc_port.close()
        if self.bus is not None:
            self.bus.close()
        if self._status is not None:
            self._status.close()


def set_realtime_priority(priority: int) -> None:
    """Put this process under SCHED_FIFO at ``priority`` (Linux; needs CAP_SYS_NICE).

    On a shared, non-realtime machine a 1 kHz loop in Python is at the mercy of
    the scheduler; FIFO priority lets it preempt ordinary CPU-bound work.
    """
    os.sched_setscheduler(0, os.SCHED_FIFO, os.sched_param(priority))


#: the names of the rig's devices in its link directory (configs/hil.yaml, configs/bus.yaml)
LINK_CAN, LINK_ENCODER, LINK_BUS = "can", "encoder", "bus"


def link_paths(server: RigServer, link_dir: Path) -> dict[str, str]:
    """Symlink ``<link_dir>/can`` and ``<link_dir>/encoder`` to the ptys; return all paths."""
    links = {
        "can_link": str(rundir.link(link_dir, LINK_CAN, server.can.path)),
        "encoder_link": str(rundir.link(link_dir, LINK_ENCODER, server.enc_port.path)),
    }
    paths = {"can": server.can.path, "encoder": server.enc_port.path, **links}
    if server.bus is not None:
        paths["bus"] = server.bus.path
    return {**paths, "link_dir": str(link_dir), "pid": str(os.getpid())}


def run_server(
    cfg: Config,
    mode: str,
    link_dir: str | None,
    paths_file: str | None,
    status_file: str | None,
    duration_s: float | None,
    plan: FaultPlan | None = None,
    playback: list[CapturedFrame] | None = None,
) -> int:
    """Serve in ``link_dir`` (None: the per-user runtime directory), which this rig locks
    and leaves empty at exit. Raises DriverInitError (one line) when the directory is not
    a private one of this user, or another rig serves it."""
    d = rundir.private_dir(link_dir if link_dir is not None else rundir.default_dir())
    lock = rundir.DirLock(d)
    server = None
    paths: dict[str, str] = {}
    try:
        server = RigServer(cfg, mode, status_file, plan=plan, playback=playback,
                           bus_path=d / LINK_BUS)  # fmt: skip
        signal.signal(signal.SIGTERM, server.stop)
        signal.signal(signal.SIGINT, server.stop)
        paths = link_paths(server, d)
        server.emit({"event": "ready", "mode": mode, **paths})
        if paths_file:
            # a private temporary renamed over it: a script polling for the file sees it
            # whole, and a planted link is refused, never written through
            with atomic_output(paths_file, "--paths-file") as fh:
                fh.write(json.dumps(paths, sort_keys=True) + "\n")
        server.serve(duration_s)
    finally:
        if server is not None:
            for key, target in (("can_link", "can"), ("encoder_link", "encoder")):
                if key in paths:
                    rundir.unlink_if(Path(paths[key]), paths[target])
            server.close()
        lock.release()
    return 0


def spawn(
    config: str | Path,
    workdir: Path,
    mode: str = "sync",
    status_file: Path | None = None,
    extra_args: tuple[str, ...] = (),
    timeout_s: float = 20.0,
) -> tuple[subprocess.Popen, dict[str, str]]:
    """Start ``sim-plant serve`` as a child process and wait until it is ready.

    Returns the process and its device paths (the ``--paths-file`` JSON); its
    stderr goes to ``workdir/serve.err``. For scripts and tests; stop it with
    ``terminate()``. Raises RuntimeError if the
    rig exits or does not come up within timeout_s [s].
    """
    paths_file = workdir / "paths.json"
    cmd = [
        sys.executable, "-m", "rt_ctrl.sim_plant", "serve",
        "--config", str(config), "--mode", mode,
        "--link-dir", str(workdir / "dev"), "--paths-file", str(paths_file),
        *(("--status-file", str(status_file)) if status_file is not None else ()),
        *extra_args,
    ]  # fmt: skip
    err_path = workdir / "serve.err"  # a file, not a pipe: a long run must never block on it
    with open(err_path, "wb") as err_file:
        proc = subprocess.Popen(cmd, stdout=subprocess.DEVNULL, stderr=err_file)
    end = time.monotonic() + timeout_s
    while True:
        if paths_file.exists():
            with contextlib.suppress(ValueError):
                return proc, json.loads(paths_file.read_text())
        if proc.poll() is not None or time.monotonic() > end:
            proc.kill()
            err = err_path.read_text(errors="replace").strip()[-500:]
            raise RuntimeError(f"sim-plant serve did not start: {err}")
        time.sleep(0.02)
