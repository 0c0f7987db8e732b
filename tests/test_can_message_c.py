"""drivers/_can_message.c, the compiled tick's C twin of drivers.can_frame.frame: built
alone here (seconds, not the whole native build), then checked against python-can's
constructor, for its references, for bad arguments and for a Message it does not know."""

from __future__ import annotations

import gc
import importlib.machinery
import importlib.util
import os
import subprocess
import sys
import sysconfig
import weakref
from pathlib import Path
from types import ModuleType

import can
import pytest

from rt_ctrl import native
from rt_ctrl.app import native_build
from rt_ctrl.drivers.can_frame import SLOTS

NAME = "rt_ctrl.drivers._can_message"

#: (mypyc is not needed to build the C module alone)
MISSING = [m for m in native_build.requirements() if not m.startswith("mypyc")]
pytestmark = pytest.mark.skipif(bool(MISSING), reason="cannot build here: " + "; ".join(MISSING))


@pytest.fixture(scope="module")
def built(tmp_path_factory) -> Path:
    """The C module compiled alone, as ``rt-ctrl native build`` compiles it."""
    work = tmp_path_factory.mktemp("cmod")
    src = work / "rt_ctrl" / "drivers"
    src.mkdir(parents=True)
    (src / "_can_message.c").write_bytes(native.c_source_path(NAME).read_bytes())
    native_build._build_c(work, dict(os.environ))
    return src / ("_can_message" + str(sysconfig.get_config_var("EXT_SUFFIX")))


@pytest.fixture(scope="module")
def cmod(built) -> ModuleType:
    loader = importlib.machinery.ExtensionFileLoader(NAME, str(built))
    spec = importlib.util.spec_from_loader(NAME, loader)
    assert spec is not None
    mod = importlib.util.module_from_spec(spec)
    loader.exec_module(mod)
    # a single-phase extension is put in sys.modules on load: keep this run's pure
    sys.modules.pop(NAME, None)
    return mod


class Bytes(bytes):
    pass


class Buffer(bytearray):
    pass


@pytest.mark.parametrize(
    "arb, data",
    [
        (0x201, b"\x0f\x00\x10\x00"), (0x181, bytearray(8)), (0x080, b""),
        (0x601, bytes(range(8))), (0x7FF, memoryview(b"\x01\x02")), (0x181, Bytes(b"\x05")),
        (0x181, [1, 2, 3]), (1 << 40, b"\xff"),
    ],
)  # fmt: skip
def test_the_c_frame_is_the_message_the_constructor_builds_slot_for_slot(cmod, arb, data):
    got = cmod.frame(arb, data)
    want = can.Message(arbitration_id=arb, data=data, is_extended_id=False)
    assert type(got) is can.Message
    for s in SLOTS:
        assert getattr(got, s) == getattr(want, s), s
        assert type(getattr(got, s)) is type(getattr(want, s)), s
    assert got.equals(want)
    got.timestamp = 1.5  # its slots are the class's own: writable, and weakly referable
    assert got.timestamp == 1.5 and weakref.ref(got)() is got


def test_a_bytearray_is_kept_not_copied_as_the_python_builder_does(cmod):
    buf = Buffer(b"\x01\x02")
    assert cmod.frame(0x181, buf).data is buf
    data = b"\x01\x02"
    assert cmod.frame(0x181, data).data is not data


def test_it_holds_and_drops_exactly_its_references(cmod):
    arb, buf, cls = 1 << 50, bytearray(b"\x01\x02\x03"), can.Message

    def counts() -> tuple[int, int, int]:  # (not inside an assert: its rewriting holds values)
        return sys.getrefcount(arb), sys.getrefcount(buf), sys.getrefcount(cls)

    gc.collect()
    before = counts()
    frames = [cmod.frame(arb, buf) for _ in range(1000)]
    now = counts()
    # each frame holds the id, the bytearray and, an instance of a heap type, its class
    assert now == (before[0] + 1000, before[1] + 1000, before[2] + 1000)
    del frames
    gc.collect()
    after = counts()
    assert after == before


@pytest.mark.parametrize(
    "args, match",
    [((0x181,), "takes 2 arguments"), ((0x181, b"", 1), "takes 2 arguments"),
     (("0x181", b""), "arbitration_id: int expected, got str"), ((0x181, None), "NoneType")],
)  # fmt: skip
def test_bad_arguments_are_a_type_error(cmod, args, match):
    with pytest.raises(TypeError, match=match):
        cmod.frame(*args)


def test_a_message_class_it_does_not_know_is_refused_at_import(built):
    # python-can adding or renaming a slot must leave the Python builder, never a wrong frame
    code = f"""
import importlib.machinery, importlib.util, can
class Message:
    __slots__ = ("arbitration_id", "data", "dlc", "extra")
can.Message = Message
loader = importlib.machinery.ExtensionFileLoader({NAME!r}, {str(built)!r})
try:
    importlib.util.module_from_spec(importlib.util.spec_from_loader({NAME!r}, loader))
except ImportError as exc:
    print("refused:", exc)
"""
    out = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True, check=True)
    assert out.stdout.strip() == "refused: can.Message's slots are not the twelve this module fills"


def test_a_failed_compile_is_a_host_error_with_its_end(tmp_path):
    from rt_ctrl.errors import HostError

    (tmp_path / "rt_ctrl" / "drivers").mkdir(parents=True)
    (tmp_path / "rt_ctrl" / "drivers" / "_can_message.c").write_text("#error not C\n")
    with pytest.raises(HostError, match=r"compiling the C modules failed \(exit 1\): .*not C"):
        native_build._build_c(tmp_path, dict(os.environ))
