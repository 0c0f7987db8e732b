"""The virtual drive's object dictionary as seen over SDO: live values and write rules.

A mixin of :class:`sim_plant.virtual_drive.VirtualDrive`, kept apart because it
is the drive's configuration surface, not its cycle: which objects read the
running state (statusword, position, torque, mode), and what a download may
change and when (mode 10 only, PDO mapping per CiA 301, COB-ID rules, 0x6007
and transmission type ranges). A refused write raises
:class:`~sim_plant.object_dictionary.OdAccessError` with the SDO abort code.
"""

from __future__ import annotations

from typing import Any, Final

from rt_ctrl.drivers import canopen_codec as co
from rt_ctrl.drivers import cia402 as ds
from rt_ctrl.drivers.cia402 import LostCommAction, State
from rt_ctrl.drivers.sdo_codec import SdoAbort
from rt_ctrl.sim_plant.object_dictionary import OdAccessError

#: the drive's own object (manufacturer range): the counter of the SYNC being answered,
#: UINT8 and mappable, so a master can tell a TPDO of this SYNC from an older one
OD_SYNC_COUNTER_RECEIVED: Final = 0x2010
_MAPPINGS = frozenset({0x1600, 0x1A00, 0x1A01})  #: RPDO1, TPDO1, TPDO2 mapping parameters
_TPDO_COMMS = frozenset({0x1800, 0x1801})
_COMMS = frozenset({0x1400}) | _TPDO_COMMS


class DriveObjects:
    """SDO read/write of the drive's objects (mixed into VirtualDrive)."""

    od: Any
    state: State
    # live values, kept by VirtualDrive
    position: int
    torque_pm: int
    cw: int
    target_pm: int
    mode: int
    error_code: int
    sync_counter: int
    sync_stepped: bool  #: the arm advances per SYNC (0x2011 says TIME_BASE_SYNC)

    def _controlword(self, cw: int) -> None: ...  # provided by VirtualDrive

    def _load_params(self) -> None: ...  # provided by VirtualDrive

    @property
    def statusword(self) -> int:  # provided by VirtualDrive
        raise NotImplementedError

    def _live(self, index: int, sub: int) -> int | str | bytes:
        if sub == 0:
            if index == ds.OD_STATUSWORD:
                return self.statusword
            if index == ds.OD_POSITION_ACTUAL:
                return self.position
            if index == ds.OD_TORQUE_ACTUAL:
                return self.torque_pm
            if index == ds.OD_CONTROLWORD:
                return self.cw
            if index == ds.OD_TARGET_TORQUE:
                return self.target_pm
            if index in (ds.OD_MODES_OF_OPERATION, ds.OD_MODES_DISPLAY):
                return self.mode
            if index == ds.OD_ERROR_CODE:
                return self.error_code
            if index == OD_SYNC_COUNTER_RECEIVED:
                return self.sync_counter
            if index == ds.OD_TIME_BASE:
                return ds.TIME_BASE_SYNC if self.sync_stepped else ds.TIME_BASE_WALL
            if index == ds.OD_ERROR_REGISTER:
                return 0x01 if self.state in (State.FAULT, State.FAULT_REACTION_ACTIVE) else 0
        return self.od.values[(index, sub)]

    def _sdo_read(self, index: int, sub: int) -> bytes:
        self.od.entry(index, sub)  # raises the abort for a missing object
        self.od.values[(index, sub)] = self._live(index, sub)
        return self.od.read_bytes(index, sub)

    def _sdo_write(self, index: int, sub: int, data: bytes | bytearray) -> None:
        value = self.od.decode_write(index, sub, data)
        if index == ds.OD_CONTROLWORD:
            self._controlword(int(value))
            return
        if index == ds.OD_TARGET_TORQUE:
            self.target_pm = int(value)
            return
        if index == ds.OD_MODES_OF_OPERATION:
            if value not in (0, ds.MODE_CST):
                raise OdAccessError(f"mode {value} not supported", SdoAbort.VALUE_RANGE)
            self.mode = int(value)
            return
        if index in _MAPPINGS:
            self._write_mapping(index, sub, int(value))
        elif index in _COMMS and sub == 1:
            self._write_cob(index, int(value))
        elif index in _TPDO_COMMS and sub == 2 and not 1 <= int(value) <= 240:
            raise OdAccessError("TPDO transmission type must be 1..240", SdoAbort.VALUE_RANGE)
        elif index == 0x1400 and sub == 2 and not (int(value) <= 240 or int(value) >= 254):
            raise OdAccessError("RPDO transmission type 0..240, 254, 255", SdoAbort.VALUE_RANGE)
        elif index == ds.OD_ABORT_CONNECTION and int(value) not in tuple(LostCommAction):
            raise OdAccessError(f"0x6007 value {value} not supported", SdoAbort.VALUE_RANGE)
        elif index == ds.OD_RATED_TORQUE and int(value) == 0:
            raise OdAccessError("rated torque must be > 0", SdoAbort.VALUE_TOO_LOW)
        self.od.values[(index, sub)] = value
        self._load_params()

    def _write_cob(self, index: int, value: int) -> None:
        old = int(self.od.values[(index, 1)])
        both_valid = not old & co.COB_ID_INVALID and not value & co.COB_ID_INVALID
        if both_valid and (old & 0x7FF) != (value & 0x7FF):
            raise OdAccessError("change a valid PDO's COB-ID: invalidate first", 0x06090030)

    def _write_mapping(self, index: int, sub: int, value: int) -> None:
        comm = index - 0x200  # 0x1600 -> 0x1400, 0x1A00 -> 0x1800, 0x1A01 -> 0x1801
        if not int(self.od.values[(comm, 1)]) & co.COB_ID_INVALID:
            raise OdAccessError("PDO mapping change while the PDO is valid", SdoAbort.DEVICE_STATE)
        if sub == 0:
            total = 0
            for i in range(1, value + 1):
                key = (index, i)
                if key not in self.od.entries:
                    raise OdAccessError(f"{value} entries exceed the table", SdoAbort.PDO_MAPPING)
                m = int(self.od.values[key])
                e = self.od.entries.get((m >> 16, (m >> 8) & 0xFF))
                if e is None or not e.pdo_mappable or e.bits != (m & 0xFF):
                    raise OdAccessError(f"0x{m:08X} cannot be mapped", SdoAbort.PDO_MAPPING)
                total += e.bits
            if total > 64:
                raise OdAccessError(f"{total} bits exceed 64", SdoAbort.PDO_LENGTH)
        elif int(self.od.values[(index, 0)]) != 0:
            raise OdAccessError("set sub 0 to 0 before writing entries", SdoAbort.DEVICE_STATE)
