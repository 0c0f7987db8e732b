"""The lab PC itself, for ``rt-ctrl doctor``: kernel, limits, CPUs, the real-time settings.

Each check returns :class:`Check` (PASS, WARN or FAIL, one line of why, one line of
fix). Host facts are read below a root (``/`` on the machine; a fake /proc and /sys
tree in tests) through :class:`Host`, whose command runner and ``uname -v`` are
injectable too.
"""

from __future__ import annotations

import enum
import os
import subprocess
from collections.abc import Callable
from dataclasses import dataclass
from pathlib import Path

from rt_ctrl.config import Config
from rt_ctrl.config.checks import parse_cpu_list


class Status(enum.Enum):
    PASS = "PASS"
    WARN = "WARN"
    FAIL = "FAIL"


@dataclass(frozen=True)
class Check:
    """One check's verdict: ``why`` says what was found, ``fix`` what to do (empty on PASS)."""

    name: str
    status: Status
    why: str
    fix: str = ""

    def to_json(self) -> dict[str, str]:
        return {"name": self.name, "status": self.status.value, "why": self.why, "fix": self.fix}


def _pass(name: str, why: str) -> Check:
    return Check(name, Status.PASS, why)


def _warn(name: str, why: str, fix: str) -> Check:
    return Check(name, Status.WARN, why, fix)


def _fail(name: str, why: str, fix: str) -> Check:
    return Check(name, Status.FAIL, why, fix)


ARPHRD_CAN = 280  #: /sys/class/net/<if>/type of a CAN interface (linux/if_arp.h)
CAP_IPC_LOCK = 14  #: capability bits (linux/capability.h)
CAP_SYS_NICE = 23
MIN_TXQUEUELEN = 100  #: frames; the kernel's default for CAN is 10: a few stalled ticks fill it
MAX_LATENCY_TIMER_MS = 1  #: a USB-serial adapter holds replies this long; above 1 ms, late

#: The arm moving more than this to q_ref at the first tick is worth a warning [rad].
START_MOVE_WARN_RAD = 0.05


def _run_command(cmd: list[str]) -> str | None:
    try:
        out = subprocess.run(cmd, capture_output=True, text=True, timeout=5)
    except (OSError, subprocess.SubprocessError):
        return None
    return out.stdout if out.returncode == 0 else None


@dataclass
class Host:
    """Where host facts come from: files under ``root``, ``uname -v`` and a command runner."""

    root: Path = Path("/")
    uname_version: str | None = None  #: None: os.uname().version
    run: Callable[[list[str]], str | None] = _run_command

    def path(self, p: str) -> Path:
        return self.root / p.lstrip("/")

    def read(self, p: str) -> str | None:
        try:
            return self.path(p).read_text(encoding="utf-8", errors="replace").strip()
        except OSError:
            return None

    def uname_v(self) -> str:
        return self.uname_version if self.uname_version is not None else os.uname().version


# --------------------------------------------------------------------------- host


def check_kernel(host: Host) -> Check:
    name = "kernel preemption"
    fix = (
        "boot a PREEMPT_RT kernel (Debian/Ubuntu: apt install linux-image-rt-amd64, "
        "or Ubuntu Pro's real-time kernel); docs/lab.md step 1"
    )
    if host.read("/sys/kernel/realtime") == "1":
        return _pass(name, "PREEMPT_RT (/sys/kernel/realtime = 1)")
    version = host.uname_v()
    if "PREEMPT_RT" in version:
        return _pass(name, f"PREEMPT_RT (uname -v: {version})")
    config = _kernel_config(host)
    if config.get("CONFIG_PREEMPT_RT") == "y":
        return _pass(name, "PREEMPT_RT (CONFIG_PREEMPT_RT=y in /proc/config.gz)")
    if "PREEMPT" in version or config.get("CONFIG_PREEMPT") == "y":
        model = "PREEMPT_DYNAMIC" if "PREEMPT_DYNAMIC" in version else "PREEMPT"
        return _warn(name, f"{model}, not PREEMPT_RT: expect stalls of milliseconds", fix)
    return _warn(name, f"no kernel preemption (uname -v: {version})", fix)


def _kernel_config(host: Host) -> dict[str, str]:
    import gzip

    try:
        with gzip.open(host.path("/proc/config.gz"), "rt", encoding="utf-8") as fh:
            text = fh.read()
    except (OSError, EOFError):
        return {}
    out = {}
    for line in text.splitlines():
        key, sep, value = line.partition("=")
        if sep and key.startswith("CONFIG_"):
            out[key] = value
    return out


def _limits(host: Host) -> dict[str, tuple[str, str]]:
    """/proc/self/limits: name -> (soft, hard) as written ('unlimited' or a number)."""
    text = host.read("/proc/self/limits") or ""
    out = {}
    for line in text.splitlines()[1:]:
        parts = line.split()
        # the name is several words; soft, hard and (maybe) units follow
        for i in range(len(parts) - 1):
            if parts[i] in ("unlimited",) or (parts[i].isascii() and parts[i].isdigit()):
                out[" ".join(parts[:i])] = (parts[i], parts[i + 1])
                break
    return out


def _capabilities(host: Host) -> int:
    for line in (host.read("/proc/self/status") or "").splitlines():
        if line.startswith("CapEff:"):
            try:
                return int(line.split()[1], 16)
            except (IndexError, ValueError):
                return 0
    return 0


def check_rtprio(host: Host, cfg: Config) -> Check:
    name = "RLIMIT_RTPRIO"
    want = cfg.loop.rt.priority
    soft = _limits(host).get("Max realtime priority", ("0", "0"))[0]
    limit = 99 if soft == "unlimited" else int(soft)
    fix = (
        "tools/rt-ctrl.service (LimitRTPRIO=98), or '<user> - rtprio 98' in "
        "/etc/security/limits.conf and log in again"
    )
    if _capabilities(host) >> CAP_SYS_NICE & 1:
        return _pass(name, f"CAP_SYS_NICE: any SCHED_FIFO priority (limit {soft})")
    if want == 0:
        if limit == 0:
            return _warn(name, "0: SCHED_FIFO is not allowed (loop.rt.priority is 0 too)", fix)
        return _pass(name, f"{limit} (loop.rt.priority is 0: not used)")
    if limit >= want:
        return _pass(name, f"{limit} >= loop.rt.priority {want}")
    bad = _fail if cfg.loop.rt.require else _warn
    return bad(name, f"{limit} < loop.rt.priority {want}: SCHED_FIFO will be refused", fix)


def check_memlock(host: Host, cfg: Config) -> Check:
    name = "RLIMIT_MEMLOCK"
    soft = _limits(host).get("Max locked memory", ("0", "0"))[0]
    fix = (
        "tools/rt-ctrl.service (LimitMEMLOCK=infinity), or '<user> - memlock unlimited' in "
        "/etc/security/limits.conf and log in again"
    )
    if _capabilities(host) >> CAP_IPC_LOCK & 1:
        return _pass(name, f"CAP_IPC_LOCK: no limit on locked memory (limit {soft})")
    if soft == "unlimited":
        return _pass(name, "unlimited")
    text = f"{int(soft) >> 20} MiB"
    if not cfg.loop.rt.lock_memory:
        return _warn(name, f"{text}: too small to lock the process (loop.rt.lock_memory off)", fix)
    bad = _fail if cfg.loop.rt.require else _warn
    # the controller maps well over 100 MiB (numpy, matplotlib, python-can): a finite limit
    # refuses mlockall, or with MCL_FUTURE makes a later allocation fail mid-run
    return bad(name, f"{text}: mlockall of the controller needs unlimited", fix)


def check_governor(host: Host) -> Check:
    name = "CPU frequency governor"
    cpu_dir = host.path("/sys/devices/system/cpu")
    govs = {}
    for p in sorted(cpu_dir.glob("cpu[0-9]*/cpufreq/scaling_governor")):
        govs[p.parent.parent.name] = p.read_text(errors="replace").strip()
    if not govs:
        return _pass(name, "no cpufreq scaling exposed (fixed clock, or a VM)")
    slow = {c: g for c, g in govs.items() if g != "performance"}
    if not slow:
        return _pass(name, f"performance on all {len(govs)} CPUs")
    shown = ", ".join(f"{c} {g}" for c, g in list(slow.items())[:4])
    return _warn(
        name,
        f"not performance: {shown}{' ...' if len(slow) > 4 else ''}: clock changes add latency",
        "cpupower frequency-set -g performance (docs/lab.md step 2)",
    )


def check_smt(host: Host) -> Check:
    name = "SMT (hyper-threading)"
    active = host.read("/sys/devices/system/cpu/smt/active")
    if active is None:
        return _pass(name, "no SMT control exposed")
    if active == "0":
        return _pass(name, "off")
    return _warn(
        name,
        "on: the loop's CPU shares its core with a sibling thread",
        "turn SMT off in the BIOS or with 'nosmt' on the kernel command line",
    )


def _cmdline_cpus(cmdline: str, key: str) -> frozenset[int] | None:
    for word in cmdline.split():
        if word.startswith(key + "="):
            value = word.split("=", 1)[1]
            # isolcpus may carry flags first: isolcpus=domain,managed_irq,2-3
            parts = [p for p in value.split(",") if p and p[0] in "0123456789"]
            try:
                return parse_cpu_list(",".join(parts)) if parts else frozenset()
            except ValueError:
                return frozenset()
    return None


def check_isolation(host: Host, cfg: Config) -> Check:
    name = "isolcpus / nohz_full"
    cmdline = host.read("/proc/cmdline") or ""
    iso = _cmdline_cpus(cmdline, "isolcpus")
    nohz = _cmdline_cpus(cmdline, "nohz_full")
    fix_boot = (
        "isolcpus=N nohz_full=N rcu_nocbs=N on the kernel command line, and loop.rt.cpus: 'N' "
        "(docs/lab.md step 2)"
    )
    if not iso:
        return _warn(
            name, "no CPU isolated: the loop shares its CPU with everything else", fix_boot
        )
    mine = parse_cpu_list(cfg.loop.rt.cpus) if cfg.loop.rt.cpus else None
    iso_text = ",".join(map(str, sorted(iso)))
    nohz_text = ",".join(map(str, sorted(nohz))) if nohz else "none"
    if mine is None:
        return _warn(
            name,
            f"isolcpus {iso_text} (nohz_full {nohz_text}) but loop.rt.cpus is not set",
            f"loop.rt.cpus: '{min(iso)}' (or --cpus {min(iso)})",
        )
    if not mine <= iso:
        return _warn(
            name,
            f"loop.rt.cpus {cfg.loop.rt.cpus} is not within isolcpus {iso_text}",
            f"loop.rt.cpus: '{min(iso)}'",
        )
    return _pass(name, f"loop.rt.cpus {cfg.loop.rt.cpus} within isolcpus {iso_text}")


def check_rt_settings(cfg: Config) -> Check:
    name = "loop.rt settings"
    rt = cfg.loop.rt
    if cfg.loop.clock == "paced":
        return _pass(
            name, "loop.clock is paced: a late tick runs late and none is lost; no real-time "
            "settings are needed",
        )  # fmt: skip
    if cfg.loop.clock != "realtime":
        return _pass(
            name, f"loop.clock is {cfg.loop.clock}: the run is not paced by the wall clock"
        )
    missing = [
        k for k, on in (("priority", rt.priority), ("lock_memory", rt.lock_memory)) if not on
    ]
    if missing:
        return _warn(
            name,
            f"a realtime loop without {' and '.join(missing)}: it runs at the scheduler's mercy",
            "loop.rt: {priority: 80, lock_memory: true, freeze_gc: true} "
            "(or --rt-priority 80 --lock-memory --freeze-gc)",
        )
    return _pass(name, f"SCHED_FIFO {rt.priority}, memory locked, cpus {rt.cpus or 'all'}")
