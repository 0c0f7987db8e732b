"""The /tick message on disk: ROS 2 CDR, golden bytes, what a standard decoder reads."""

from __future__ import annotations

import io
import json
import math
import struct

import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st
from mcap.reader import make_reader
from mcap.writer import Writer
from mcap_ros2.decoder import DecoderFactory

from rt_ctrl.record.format import SEED_LAYOUT, TICK_SCHEMA_NAME
from rt_ctrl.record.reader import RecordError, read_record
from rt_ctrl.record.writer import RecordFileWriter, tick_messages

LAYOUT = SEED_LAYOUT  # the seed's law's rows (pd_fc)


def _row(k: int, **over: float) -> tuple:
    base = dict(
        k=k, t_s=k * 1e-3, wall_s=5.0 + k * 1e-3, late_s=1e-5, run_s=3e-6,
        raw_counts=-1000 - k, counts=2**40 + k, sample=2, flags=1, q_rad=0.1 + 0.2,
        qhat_rad_s=-0.0, q_ref_rad=1e-300, u_c_nm=-0.2, u_fc_nm=5e-324, u_nm=-math.inf,
        statusword=0x1237, torque_actual_nm=math.nan, fault=7,
    )  # fmt: skip
    base.update(over)
    return tuple(base[n] for n in LAYOUT.names)


def _rows(rows: list[tuple]) -> np.ndarray:
    return np.frombuffer(b"".join(LAYOUT.struct.pack(*r) for r in rows), dtype=LAYOUT.dtype)


def _file(rows: list[tuple]) -> bytes:
    buf = io.BytesIO()
    w = RecordFileWriter(buf)
    w.meta({"rt_ctrl_version": "test", "start_unix_ns": 10**18, "start_monotonic_s": 5.0})
    w.ticks(b"".join(LAYOUT.struct.pack(*r) for r in rows))
    w.end({}, complete=True)
    return buf.getvalue()


def test_cdr_golden_bytes():
    row = dict(zip(LAYOUT.names, _row(3), strict=True))
    widest_first = "".join(f.code for f in LAYOUT.cdr_fields)
    assert widest_first == "qddddqqdddddddHBBB"  # the row's order, 8-byte fields first
    want = b"\x00\x01\x00\x00" + struct.pack(
        "<" + widest_first, *(row[f.name] for f in LAYOUT.cdr_fields)
    )
    assert LAYOUT.cdr_dtype.itemsize == len(want) == 4 + 14 * 8 + 2 + 3
    got = LAYOUT.encode_cdr(_rows([_row(3)])).tobytes()
    assert got == want
    # the first bytes by hand: header, then k = 3 as int64 and t_s = 0.003 as float64
    assert got[:12] == b"\x00\x01\x00\x00\x03\x00\x00\x00\x00\x00\x00\x00"
    assert got[12:20] == struct.pack("<d", 0.003)
    assert got[-5:] == b"\x37\x12\x02\x01\x07"  # statusword, sample, flags, fault


def test_the_definition_lists_the_fields_in_wire_order():
    lines = [ln for ln in LAYOUT.ros2msg().splitlines() if ln and not ln.startswith("#")]
    types = {"q": "int64", "d": "float64", "H": "uint16", "B": "uint8"}
    assert lines == [f"{types[f.code]} {f.name}" for f in LAYOUT.cdr_fields]
    assert sorted(f.name for f in LAYOUT.cdr_fields) == sorted(f.name for f in LAYOUT.fields)
    assert "[rad]" in LAYOUT.ros2msg() and "[Nm]" in LAYOUT.ros2msg()  # units travel with it


def test_mcap_ros2_decodes_every_field_bit_for_bit():
    rows = [_row(k, q_rad=math.sin(k) * 1e-7) for k in range(250)]
    with io.BytesIO(_file(rows)) as fh:
        reader = make_reader(fh, decoder_factories=[DecoderFactory()])
        got = list(reader.iter_decoded_messages(topics=["/tick"]))
    assert len(got) == 250
    schema, channel = got[0].schema, got[0].channel
    assert schema is not None and schema.name == TICK_SCHEMA_NAME
    assert schema.encoding == "ros2msg" and channel.message_encoding == "cdr"
    for (_, _, message, msg), row in zip(got, rows, strict=True):
        for name, want in zip(LAYOUT.names, row, strict=True):
            value = getattr(msg, name)
            if isinstance(want, float):
                assert struct.pack("<d", value) == struct.pack("<d", want), name
            else:
                assert value == want, name
        assert message.log_time == 10**18 + round(row[1] * 1e9)
        assert message.publish_time == 10**18 + round((row[2] - 5.0) * 1e9)


def test_record_reader_round_trip_and_sequence():
    rows = [_row(k) for k in range(1000)]
    path_bytes = _file(rows)
    with io.BytesIO(path_bytes) as fh:
        seqs = [m.sequence for _, _, m in make_reader(fh).iter_messages(topics=["/tick"])]
    assert seqs == list(range(1000))
    back = LAYOUT.decode_cdr(LAYOUT.encode_cdr(_rows(rows)).tobytes(), 1000)
    assert back.tobytes() == _rows(rows).tobytes()


@given(
    st.lists(st.floats(0.0, 1e6, allow_nan=False), min_size=1, max_size=50),
    st.integers(0, 2**33),
)
def test_message_times_round_as_python_does(times, first_seq):
    ties = [t + 0.5e-9 for t in times]  # half nanoseconds: both must round half to even
    rows = _rows([_row(k, t_s=t, wall_s=t) for k, t in enumerate(times + ties)])
    m = tick_messages(rows, 1, first_seq, 7, 0.5)
    assert m["log_time"].tolist() == [7 + round(t * 1e9) for t in rows["t_s"].tolist()]
    assert m["publish_time"].tolist() == [
        7 + max(0, round((t - 0.5) * 1e9)) for t in rows["wall_s"].tolist()
    ]
    assert m["sequence"].tolist() == [(first_seq + i) % 2**32 for i in range(len(rows))]


def test_bad_tick_layouts_are_refused(tmp_path):
    with pytest.raises(ValueError, match="121"):
        LAYOUT.decode_cdr(b"\x00" * 100, 1)
    big_endian = b"\x00\x00\x00\x00" + b"\x00" * (LAYOUT.cdr_dtype.itemsize - 4)
    with pytest.raises(ValueError, match="little-endian"):
        LAYOUT.decode_cdr(big_endian, 1)
    path = tmp_path / "other.mcap"
    with open(path, "wb") as fh:  # a /tick channel of another encoding: refused by name
        w = Writer(fh)
        w.start()
        sid = w.register_schema("x", "protobuf", b"")
        ch = w.register_channel("/tick", "protobuf", sid)
        w.add_message(ch, log_time=0, data=b"\x08\x01", publish_time=0)
        w.finish()
    with pytest.raises(RecordError, match="protobuf"):
        read_record(path)


def test_records_with_json_ticks_still_read(tmp_path):
    path = tmp_path / "old.mcap"
    row = dict(zip(LAYOUT.names, _row(4, u_nm=0.25), strict=True))
    row["torque_actual_nm"] = None  # how the JSON records wrote NaN
    with open(path, "wb") as fh:
        w = Writer(fh)
        w.start(profile="rt-ctrl")
        sid = w.register_schema("rt_ctrl.tick", "jsonschema", b"{}")
        ch = w.register_channel("/tick", "json", sid)
        w.add_message(ch, log_time=0, data=json.dumps(row).encode(), publish_time=0)
        w.add_metadata("rt_ctrl", {"rt_ctrl_version": "0.1.0"})
        w.finish()
    t = read_record(path).ticks
    assert len(t) == 1 and t["u_nm"][0] == 0.25 and t["k"][0] == 4
    assert math.isnan(t["torque_actual_nm"][0])


_DAMAGE_REF = _file([_row(k, q_rad=k * 1e-3) for k in range(300)])


@settings(max_examples=300, deadline=None)
@given(st.lists(st.tuples(st.integers(0, len(_DAMAGE_REF) - 1), st.integers(1, 255)),
                min_size=1, max_size=4))  # fmt: skip
def test_a_damaged_record_is_refused_or_flagged_never_read_wrong(tmp_path_factory, damage):
    """Bytes changed anywhere: a RecordError, or a record flagged incomplete, or the
    same record (the bytes mattered to nobody); never other ticks, never a traceback."""
    path = tmp_path_factory.mktemp("dmg") / "d.mcap"
    ref = path.with_name("ref.mcap")
    ref.write_bytes(_DAMAGE_REF)
    want = read_record(ref)
    b = bytearray(_DAMAGE_REF)
    for pos, xor in damage:
        b[pos] ^= xor
    path.write_bytes(b)
    try:
        rec = read_record(path)
    except RecordError:
        return
    # metadata is the record's own or left out as damaged: never read wrong
    assert rec.config in (want.config, None) and rec.summary in (want.summary, None)
    assert rec.meta in (want.meta, {})
    if (rec.config, rec.summary, rec.meta) != (want.config, want.summary, want.meta):
        assert (rec.damaged or rec.truncated) and not rec.complete
    if rec.truncated or rec.damaged:
        assert rec.truncated_reason or rec.damaged
        n = len(rec.ticks)  # what was read before the damage is the record's own
        assert rec.ticks.tobytes() == want.ticks[:n].tobytes()
        return
    assert rec.ticks.tobytes() == want.ticks.tobytes()
    assert (rec.meta, rec.config, rec.events, rec.summary) == (
        want.meta, want.config, want.events, want.summary,
    )  # fmt: skip
