"""Reading configuration text: bounded, UTF-8, strict YAML, numbers as a person writes them.

Everything a run configuration or a ``--set`` value goes through before it is
validated against the dataclasses of :mod:`rt_ctrl.config`. It keeps
``yaml.safe_load``'s semantics (a :class:`yaml.SafeLoader` subclass, no Python
objects) except where those let bad input through in silence or hang:

* a file is read up to :data:`MAX_CONFIG_BYTES` (``--config /dev/zero`` stops at once)
  and decoded as UTF-8 (an error names the byte offset);
* aliases (``*name``) are refused, so a "billion laughs" document cannot expand;
* a key given twice in one mapping is an error naming both lines;
* nesting deeper than :data:`MAX_DEPTH` is refused before Python's recursion limit;
* an integer literal longer than :data:`MAX_INT_CHARS` is not converted (Python
  refuses 4300 digits, and a huge int overflows a float later); it becomes a
  :class:`HugeInt` that the validator refuses with the field's range;
* floats accept scientific notation without a dot and with an unsigned exponent
  (``5e-5``, ``1e3``, ``-2E+4``, ``-.5``), which YAML 1.1 reads as strings;
* YAML 1.1's surprises are refused with a line that says what they would mean:
  an integer with a leading zero (``010`` is octal 8), a base-60 number (``1:30``
  is 90) and merge keys (``<<:``, which pull keys in from elsewhere).

Every failure is a :class:`~rt_ctrl.errors.ConfigError`: one line naming the
source, where in it, and what was expected.
"""

from __future__ import annotations

import re
from pathlib import Path
from typing import Any

import yaml
from yaml.composer import ComposerError
from yaml.constructor import ConstructorError
from yaml.nodes import MappingNode, ScalarNode

from rt_ctrl.errors import ConfigError

#: Largest configuration file read [bytes]. A full configuration is about 4 kB.
MAX_CONFIG_BYTES = 1 << 20
#: Deepest nesting of mappings and sequences accepted; a configuration needs 3.
MAX_DEPTH = 20
#: Longest integer literal converted [characters]: 64-bit values have at most 20.
MAX_INT_CHARS = 40
#: Longest shown value in an error message [characters].
MAX_SHOWN_CHARS = 60

FLOAT_TAG = "tag:yaml.org,2002:float"

#: YAML 1.1's float (PyYAML's resolver) plus YAML 1.2's exponent forms: an exponent
#: without a dot (1e3) or without a sign (1.5e3), and a signed leading dot (-.5).
FLOAT_RE = re.compile(
    r"""^(?:[-+]?(?:[0-9][0-9_]*)\.[0-9_]*(?:[eE][-+]?[0-9]+)?
    |[-+]?[0-9][0-9_]*[eE][-+]?[0-9]+
    |[-+]?\.[0-9][0-9_]*(?:[eE][-+]?[0-9]+)?
    |[-+]?[0-9][0-9_]*(?::[0-5]?[0-9])+\.[0-9_]*
    |[-+]?\.(?:inf|Inf|INF)
    |\.(?:nan|NaN|NAN))$""",
    re.X,
)


class HugeInt:
    """An integer literal too long to convert; only its length is kept (refused on validation)."""

    __slots__ = ("chars",)

    def __init__(self, chars: int) -> None:
        self.chars = chars

    def __repr__(self) -> str:
        return f"an integer of {self.chars} characters"

    def __eq__(self, other: object) -> bool:
        return isinstance(other, HugeInt) and other.chars == self.chars

    def __hash__(self) -> int:
        return hash(("HugeInt", self.chars))


def show(value: Any) -> str:
    """``repr(value)`` cut to :data:`MAX_SHOWN_CHARS`, never a huge or multi-line message."""
    if isinstance(value, int) and not isinstance(value, bool) and value.bit_length() > 128:
        return f"an integer of about {int(value.bit_length() * 0.30103) + 1} digits"
    if isinstance(value, (dict, list, tuple, set)) and len(value) > 8:
        return f"a {type(value).__name__} of {len(value)} items"
    try:
        text = repr(value)
    except (ValueError, RecursionError):
        return f"a {type(value).__name__}"
    if len(text) > MAX_SHOWN_CHARS:
        text = f"{text[: MAX_SHOWN_CHARS - 3]}... ({len(text)} characters)"
    return text


class StrictLoader(yaml.SafeLoader):
    """``yaml.SafeLoader`` without aliases, duplicate keys, deep nesting or huge ints."""

    def __init__(self, stream: str) -> None:
        super().__init__(stream)
        self._depth = 0

    def compose_node(self, parent: Any, index: Any) -> Any:
        if self.check_event(yaml.AliasEvent):
            ev = self.peek_event()
            raise ComposerError(
                None, None, f"found an alias *{ev.anchor}: aliases are not allowed", ev.start_mark
            )
        if self._depth >= MAX_DEPTH:
            raise ComposerError(
                None,
                None,
                f"expected at most {MAX_DEPTH} levels of nesting",
                self.peek_event().start_mark,
            )
        self._depth += 1
        try:
            return super().compose_node(parent, index)
        finally:
            self._depth -= 1

    def construct_mapping(self, node: Any, deep: bool = False) -> Any:
        if isinstance(node, MappingNode):
            seen: dict[Any, int] = {}
            for key_node, _ in node.value:
                if not isinstance(key_node, ScalarNode) or key_node.tag.endswith(":merge"):
                    continue
                key = self.construct_object(key_node)
                try:
                    first = seen.get(key)
                except TypeError:  # unhashable: the base class says so with its mark
                    continue
                line = key_node.start_mark.line + 1
                if first is not None:
                    raise ConstructorError(
                        None,
                        None,
                        f"key {show(key)} given twice (lines {first} and {line})",
                        key_node.start_mark,
                    )
                seen[key] = line
        return super().construct_mapping(node, deep=deep)

    def construct_yaml_int(self, node: Any) -> Any:
        text = self.construct_scalar(node)
        if len(text) > MAX_INT_CHARS:
            return HugeInt(len(text))
        digits = text.replace("_", "").lstrip("+-")
        if ":" in digits:
            self._refuse_sexagesimal(node, text)
        if len(digits) > 1 and digits[0] == "0" and digits[1].isdigit():
            raise ConstructorError(
                None,
                None,
                f"{text}: a leading zero makes an octal number in YAML 1.1 "
                f"({int(digits, 8) if set(digits) <= set('01234567') else '?'} here): "
                "write the decimal number without it, or 0x... for hex",
                node.start_mark,
            )
        return super().construct_yaml_int(node)

    def construct_yaml_float(self, node: Any) -> Any:
        text = self.construct_scalar(node)
        if ":" in text:
            self._refuse_sexagesimal(node, text)
        return super().construct_yaml_float(node)

    @staticmethod
    def _refuse_sexagesimal(node: Any, text: str) -> None:
        raise ConstructorError(
            None,
            None,
            f"{text}: YAML 1.1 reads this as a base-60 number (1:30 is 90): write the "
            "number itself, or quote it if it is text",
            node.start_mark,
        )

    def flatten_mapping(self, node: Any) -> None:
        for key_node, _ in node.value:
            if key_node.tag == "tag:yaml.org,2002:merge":
                raise ConstructorError(
                    None,
                    None,
                    "a merge key (<<) is not allowed: write the keys out where they belong",
                    key_node.start_mark,
                )
        super().flatten_mapping(node)

    def construct_object(self, node: Any, deep: bool = False) -> Any:
        try:
            return super().construct_object(node, deep=deep)
        except yaml.YAMLError:
            raise
        except Exception as exc:  # PyYAML's constructors on a malformed scalar: 2001-02-30,
            # !!int "" (IndexError), !!timestamp x (AttributeError); found by fuzzing
            text = " ".join(str(exc).split())[:80]
            raise ConstructorError(
                None,
                None,
                f"cannot read this value ({type(exc).__name__}: {text})",
                node.start_mark,
            ) from None


StrictLoader.add_constructor("tag:yaml.org,2002:int", StrictLoader.construct_yaml_int)
StrictLoader.add_constructor("tag:yaml.org,2002:float", StrictLoader.construct_yaml_float)
# Replace the float resolver in place (same position in each list, same first characters).
StrictLoader.yaml_implicit_resolvers = {
    first: [(tag, FLOAT_RE if tag == FLOAT_TAG else rx) for tag, rx in resolvers]
    for first, resolvers in yaml.SafeLoader.yaml_implicit_resolvers.items()
}


def _one_line(text: str) -> str:
    return " ".join(str(text).split())[:200]


def parse_yaml(text: str, source: str, where: str = "") -> Any:
    """``text`` parsed by :class:`StrictLoader`; any failure is one ConfigError line.

    ``where`` is the key to name for errors without a line (``--set`` values).
    """
    try:
        return yaml.load(text, Loader=StrictLoader)  # a SafeLoader subclass: no objects
    except yaml.MarkedYAMLError as exc:
        mark = exc.problem_mark or exc.context_mark
        at = where or (f"line {mark.line + 1}" if mark is not None else "(file)")
        problem = exc.problem or exc.context or "invalid YAML"
        raise ConfigError(source, at, f"expected valid YAML: {_one_line(problem)}") from None
    except yaml.reader.ReaderError as exc:
        at = where or f"character {exc.position}"
        raise ConfigError(
            source, at, f"expected valid YAML: unacceptable character #x{exc.character:04x}"
        ) from None
    except yaml.YAMLError as exc:
        raise ConfigError(
            source, where or "(file)", f"expected valid YAML: {_one_line(str(exc))}"
        ) from None
    except (ValueError, OverflowError, IndexError, TypeError, AttributeError, KeyError) as exc:
        # PyYAML's scanner on odd input, e.g. "%YAML 1.<5000 digits>" (int() refuses it)
        text = " ".join(str(exc).split())[:80]
        raise ConfigError(
            source, where or "(file)", f"expected valid YAML ({type(exc).__name__}: {text})"
        ) from None
    except RecursionError:  # a safety net: MAX_DEPTH keeps the composer far from it
        raise ConfigError(
            source, where or "(file)", f"expected at most {MAX_DEPTH} levels of nesting"
        ) from None


def read_text(path: str | Path) -> str:
    """The file at ``path`` as text: at most :data:`MAX_CONFIG_BYTES`, UTF-8."""
    source = str(path)
    try:
        with open(path, "rb") as fh:
            data = fh.read(MAX_CONFIG_BYTES + 1)
    except OSError as exc:
        raise ConfigError(source, "(file)", f"cannot read: {exc.strerror or exc}") from None
    return decode_text(data, source)


def decode_text(data: bytes, source: str) -> str:
    """``data`` as text: at most :data:`MAX_CONFIG_BYTES`, UTF-8 (an error names the byte)."""
    if len(data) > MAX_CONFIG_BYTES:
        raise ConfigError(
            source,
            "(file)",
            f"expected a configuration of at most {MAX_CONFIG_BYTES} bytes (1 MiB), got more",
        )
    try:
        return data.decode("utf-8")
    except UnicodeDecodeError as exc:
        line = data.count(b"\n", 0, exc.start) + 1
        raise ConfigError(
            source,
            f"line {line}, byte {exc.start}",
            f"expected UTF-8 text, got byte 0x{data[exc.start]:02x}",
        ) from None


def load_yaml_file(path: str | Path) -> Any:
    """Read and parse a YAML file with every limit above."""
    return parse_yaml(read_text(path), str(path))


def parse_number(text: str) -> int | float:
    """A number as the configuration reads it (``5e-5``, ``1e3``, ``0x10``, ``.inf``).

    Raises ValueError (for argparse ``type=`` functions) if ``text`` is not a number.
    """
    try:
        value = parse_yaml(text, "(option)", "(value)")
    except ConfigError:
        value = None
    if isinstance(value, bool) or not isinstance(value, (int, float)):
        raise ValueError(f"expected a number, got {show(text)}")
    return value
