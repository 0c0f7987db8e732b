"""The meaning of an EMCY error code (CiA 301 section 7.2.7.1, CiA 402's drive codes).

Pure: a code in, a text out. The table is CiA 301's error-code classes (the high
byte), its communication codes, and the CiA 402 (IEC 61800-7-201) codes a drive in
this project's modes sends; a code without an entry of its own is named by its
class (``0x2xxx current``), a vendor's ``0xFFxx`` as device specific.
"""

from __future__ import annotations

#: exact codes (CiA 301 communication errors, CiA 402 drive errors)
CODES: dict[int, str] = {
    0x0000: "error reset or no error",
    0x1000: "generic error",
    0x2310: "continuous over-current",
    0x2320: "short circuit or earth leakage",
    0x3110: "mains over-voltage",
    0x3120: "mains under-voltage",
    0x3210: "DC link over-voltage",
    0x3220: "DC link under-voltage",
    0x4210: "device over-temperature",
    0x4310: "drive over-temperature",
    0x5530: "data storage (EEPROM) error",
    0x6100: "internal software error",
    0x6320: "parameter error",
    0x7121: "motor blocked",
    0x7300: "sensor error",
    0x7305: "incremental sensor 1 fault",
    0x7310: "speed sensor error",
    0x7320: "position sensor error",
    0x8110: "CAN overrun (objects lost)",
    0x8120: "CAN in error passive mode",
    0x8130: "life guard error or heartbeat error",
    0x8140: "recovered from bus off",
    0x8150: "CAN-ID collision",
    0x8210: "PDO not processed due to length error",
    0x8220: "PDO length exceeded",
    0x8230: "DAM MPDO not processed, destination object not available",
    0x8240: "unexpected SYNC data length",
    0x8250: "RPDO timeout",
    0x8400: "velocity speed controller deviation",
    0x8611: "following error",
    0x8612: "reference limit",
}

#: error-code classes by their high byte, then the top nibble (CiA 301 table 21)
CLASSES: dict[int, str] = {
    0x00: "error reset or no error",
    0x10: "generic error",
    0x20: "current",
    0x21: "current, device input side",
    0x22: "current inside the device",
    0x23: "current, device output side",
    0x30: "voltage",
    0x31: "mains voltage",
    0x32: "voltage inside the device",
    0x33: "output voltage",
    0x40: "temperature",
    0x41: "ambient temperature",
    0x42: "device temperature",
    0x50: "device hardware",
    0x60: "device software",
    0x61: "internal software",
    0x62: "user software",
    0x63: "data set",
    0x70: "additional modules",
    0x80: "monitoring",
    0x81: "communication",
    0x82: "protocol error",
    0x90: "external error",
    0xF0: "additional functions",
    0xFF: "device specific",
}


def describe(code: int) -> str:
    """What EMCY error code ``code`` (0..0xFFFF) means."""
    if code in CODES:
        return CODES[code]
    high = (code >> 8) & 0xFF
    if high in CLASSES:
        return CLASSES[high]
    return CLASSES.get(high & 0xF0, "unknown error class")
