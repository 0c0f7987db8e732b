"""Fuzzing the configuration reader and ``--set``: nothing escapes but ConfigError.

2800 inputs here (seconds); benchmarks/fuzz_inputs.py runs >= 10^5.
Anything accepted must be a valid, frozen Config.
"""

from __future__ import annotations

import math

from hypothesis import HealthCheck, given, settings
from hypothesis import strategies as st

from rt_ctrl.config import Config, apply_overrides, config_from_bytes, describe_fields
from rt_ctrl.errors import ConfigError

FAST = settings(
    max_examples=500,
    deadline=None,  # CI is a shared, noisy machine: no per-example wall-clock deadline
    suppress_health_check=[HealthCheck.too_slow],
    derandomize=True,  # the same inputs on every run: a failure repeats
)

KEYS = [k for k, _doc, _default in describe_fields()]
SECTIONS = sorted({k.split(".")[0] for k in KEYS})
# what a YAML scalar can look like, odd ones included
# fmt: off
ODD_SCALARS = [
    "0", "1", "-1", "1e3", "5e-5", "-2E+4", ".5", "-.5", "1.", "0x1F", "0o17", "0b101",
    "1_000", "1:30", ".inf", "-.inf", ".nan", "1e999", "-1e-999", "9" * 400, "9" * 5000,
    "yes", "no", "true", "~", "null", "''", '""', "[]", "{}", "[1, 2]", "{a: 1}",
    "2001-02-30", "2001-12-14t21:59:43.10-05:00", "!!binary aGVsbG8=", "!!binary x",
    "!!python/object:os.system ls", "&a 1", "*a", "<<: {a: 1}", "|\n  text", "'\\x00'",
    "\"\\x00\"", "\"\\uD800\"", "\t", "%YAML 1.1", "---", "...", "? a", "- - -",
    "!!int", "!!int _", "!!float", "!!float _", "!!timestamp x",
]
# fmt: on
SCALARS = st.one_of(
    st.sampled_from(ODD_SCALARS),
    st.integers().map(str),
    st.floats(allow_nan=True, allow_infinity=True).map(repr),
    st.text(max_size=20),
)


def _is_valid(cfg: Config) -> None:
    assert isinstance(cfg, Config)
    for key, _doc, value in describe_fields(cfg):
        if isinstance(value, float):
            assert math.isfinite(value), key


def _must_only_refuse(fn, *args) -> None:
    try:
        cfg = fn(*args)
    except ConfigError as exc:
        assert "\n" not in str(exc) and len(str(exc)) < 1000
        return
    _is_valid(cfg)


@FAST
@given(st.binary(max_size=300))
def test_random_bytes(data):
    _must_only_refuse(config_from_bytes, data, "fuzz.yaml")


@FAST
@given(st.text(alphabet=st.characters(codec="utf-8"), max_size=200))
def test_random_text(text):
    _must_only_refuse(config_from_bytes, text.encode("utf-8", "surrogatepass"), "fuzz.yaml")


# YAML-looking documents: real keys at their depth, odd scalars, odd indentation
LINE = st.tuples(
    st.integers(0, 3),
    st.sampled_from([*KEYS, *SECTIONS, "driver.can", "x", "", "- a"]),
    st.sampled_from([": ", ":", " : ", ":  "]),
    SCALARS,
)


@FAST
@given(st.lists(LINE, max_size=12))
def test_yaml_like_documents(lines):
    text = "\n".join(f"{'  ' * ind}{k.split('.')[-1]}{sep}{v}" for ind, k, sep, v in lines)
    _must_only_refuse(config_from_bytes, text.encode("utf-8", "surrogatepass"), "fuzz.yaml")


VALUES = st.recursive(
    st.one_of(
        st.none(),
        st.booleans(),
        st.integers(),
        st.integers(min_value=-(10**400), max_value=10**400),
        st.floats(),
        st.text(max_size=10),
        st.binary(max_size=5),
    ),
    lambda inner: st.one_of(
        st.lists(inner, max_size=4),
        st.dictionaries(st.sampled_from([*SECTIONS, *KEYS, "x"]), inner, max_size=4),
    ),
    max_leaves=20,
)


@settings(FAST, max_examples=300)  # the slowest to generate (400-digit integers)
@given(st.dictionaries(st.sampled_from([*SECTIONS, "x"]), VALUES, max_size=4))
def test_random_nested_mappings(data):
    from rt_ctrl.config import parse_config

    _must_only_refuse(parse_config, data, "fuzz")


@FAST
@given(
    st.lists(st.tuples(st.sampled_from([*KEYS, *SECTIONS, "a.b", "", "."]), SCALARS), max_size=4)
)
def test_set_overrides(pairs):
    texts = [f"{k}={v}" for k, v in pairs]
    _must_only_refuse(apply_overrides, Config(), texts)


@FAST
@given(st.lists(st.text(max_size=30), max_size=3))
def test_set_random_strings(texts):
    _must_only_refuse(apply_overrides, Config(), texts)
