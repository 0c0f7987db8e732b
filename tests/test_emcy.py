"""EMCY codes decoded (drivers/emcy_codes.py) and an error reset logged as news, not a warning."""

from __future__ import annotations

import logging

import pytest
from hypothesis import given
from hypothesis import strategies as st

from rt_ctrl.drivers import canopen_codec as co
from rt_ctrl.drivers.emcy_codes import CLASSES, describe

canopen_emcy = pytest.importorskip("canopen.emcy")


@given(st.integers(0, 0xFFFF))
def test_every_code_has_a_meaning_in_the_class_canopen_gives_it(code: int) -> None:
    text = describe(code)
    assert text
    theirs = canopen_emcy.EmcyError(code, 0, b"", 0.0).get_desc().lower()
    if theirs:  # canopen's table: the CiA 301 classes
        high = (code >> 8) & 0xFF
        ours = CLASSES.get(high if high in (0xFF,) else high & 0xF0, "")
        assert theirs.split()[0] in ours, (hex(code), theirs, ours)


def test_the_codes_a_402_drive_sends_are_named() -> None:
    assert describe(0x8250) == "RPDO timeout"
    assert describe(0x8130) == "life guard error or heartbeat error"
    assert describe(0x0000) == "error reset or no error"
    assert describe(0x2399) == "current, device output side"  # by its class
    assert describe(0xFF42) == "device specific"


def test_an_error_reset_is_info_and_a_fault_a_warning_with_its_meaning(caplog) -> None:
    from conftest import DriveOnHub

    from rt_ctrl.app import cia402_actuator
    from rt_ctrl.config import load_config

    cfg = load_config(None, ["driver.kind=sim_can"])
    hub = DriveOnHub()
    drv = cia402_actuator(cfg, hub.bus)
    seen: list[tuple[str, str]] = []
    drv.on_event = lambda kind, text: seen.append((kind, text))
    drv.supervision._on_emcy(co.make_emcy(1, co.Emergency(0x8250, 0x11))[1])
    drv.supervision._on_emcy(co.make_emcy(1, co.Emergency(0x0000, 0x00))[1])
    assert seen[0] == ("emcy", "node 1: EMCY 0x8250 RPDO timeout (error register 0x11)")
    assert seen[1][0] == "emcy_reset" and "error reset" in seen[1][1]
    from rt_ctrl.runtime.loop import _Events

    assert _Events.LEVELS["emcy"] == logging.WARNING
    assert _Events.LEVELS.get("emcy_reset", logging.INFO) == logging.INFO
