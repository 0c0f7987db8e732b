"""Loading a run configuration: YAML validated into the frozen schema on load.

The loader walks the YAML mapping against the dataclasses of
:mod:`rt_ctrl.config.schema`, so an unknown key, a wrong type or an out-of-range
value stops with one line naming the file, the key and what was expected
(:class:`~rt_ctrl.errors.ConfigError`). The text is read by
:mod:`rt_ctrl.config.reader` (``yaml.safe_load`` semantics, bounded and strict:
size, UTF-8, no aliases, no duplicate keys, scientific notation). A file may give
only some sections or keys; the rest keep their defaults. Checks across fields
(:mod:`rt_ctrl.config.checks`: Fc <= Fs, the loop rate against the drive's
deadlines, the encoder against the speed limit, ...) run once on the final
configuration.
"""

from __future__ import annotations

import dataclasses
import math
import os
import typing
from collections.abc import Iterable, Mapping
from pathlib import Path
from typing import Any, Literal

from rt_ctrl import configs
from rt_ctrl.config.checks import cross_checks
from rt_ctrl.config.reader import MAX_SHOWN_CHARS, decode_text, load_yaml_file, parse_yaml, show
from rt_ctrl.config.schema import Config, LawSections
from rt_ctrl.errors import ConfigError, RegistryError
from rt_ctrl.params import describe_range
from rt_ctrl.plugins import Registry

# --------------------------------------------------------------------------- validation


def _describe(meta: Mapping[str, Any], base: str) -> str:
    rng = describe_range(meta)
    return f"{base} {rng}" if rng else base


#: Largest float that is an exact integer: integral floats up to it count as integers (1e6).
_MAX_EXACT_INT = 2**53


def _check_value(tp: Any, meta: Mapping[str, Any], value: Any, key: str, source: str) -> Any:
    origin = typing.get_origin(tp)
    if origin is Literal:
        choices = typing.get_args(tp)
        if not isinstance(value, str) or value not in choices:
            raise ConfigError(
                source, key, f"expected one of {', '.join(choices)}, got {show(value)}"
            )
        return value
    if tp is bool:
        if not isinstance(value, bool):
            raise ConfigError(source, key, f"expected true or false, got {show(value)}")
        return value
    if tp is int:
        # 1e6 is a float to YAML; an integral float is the integer it spells.
        if isinstance(value, float) and value.is_integer() and abs(value) <= _MAX_EXACT_INT:
            value = int(value)
        if isinstance(value, bool) or not isinstance(value, int):
            raise ConfigError(
                source, key, f"expected {_describe(meta, 'an integer')}, got {show(value)}"
            )
        num: float = value
    elif tp is float:
        if isinstance(value, bool) or not isinstance(value, (int, float)):
            raise ConfigError(
                source, key, f"expected {_describe(meta, 'a number')}, got {show(value)}"
            )
        if isinstance(value, float) and not math.isfinite(value):
            raise ConfigError(
                source, key, f"expected {_describe(meta, 'a finite number')}, got {show(value)}"
            )
        num = value
    elif tp is str:
        if not isinstance(value, str):
            raise ConfigError(source, key, f"expected a string, got {show(value)}")
        return value
    else:  # pragma: no cover - a programming error in the dataclasses above
        raise TypeError(f"unsupported config type {tp!r} for {key}")
    # ints compare exactly with the float bounds, so a 39-digit int never overflows here
    bad = (
        (meta.get("gt") is not None and not num > meta["gt"])
        or (meta.get("ge") is not None and not num >= meta["ge"])
        or (meta.get("lt") is not None and not num < meta["lt"])
        or (meta.get("le") is not None and not num <= meta["le"])
    )
    if bad:
        kind = "an integer" if tp is int else "a number"
        why = f" ({meta['why']})" if meta.get("why") else ""
        raise ConfigError(source, key, f"expected {_describe(meta, kind)}{why}, got {show(value)}")
    return float(value) if tp is float else value


def _name(key: Any) -> str:
    """A key as written if it is a plain short name, else its cut repr (no newline in a message)."""
    if isinstance(key, str) and len(key) <= 40 and key.isprintable() and " " not in key:
        return key
    return show(key)


def _laws_field(cls: type) -> dataclasses.Field[Any] | None:
    """The field of ``cls`` that holds plug-in laws' own sections, if it has one."""
    for f in dataclasses.fields(cls):
        if "registry" in f.metadata:
            return f
    return None


def _merge_law(
    cls_instance: Any, laws_field: dataclasses.Field[Any], key: str, value: Any, full: str,
    source: str,
) -> LawSections:  # fmt: skip
    """``cls_instance``'s law sections with law ``key``'s section merged from ``value``."""
    registry: Registry[type] = laws_field.metadata["registry"]
    try:
        law_cls: Any = registry.get(key)
    except RegistryError as exc:
        raise ConfigError(source, full, str(exc)) from None
    sections: LawSections = getattr(cls_instance, laws_field.name)
    if law_cls.Params is None:
        uses: tuple[str, ...] = tuple(getattr(law_cls, "uses", None) or law_cls.model_keys)
        raise ConfigError(
            source, full, f"the {registry.kind} {key} has no parameters of its own "
            f"(it reads {', '.join(uses) or 'none'})",
        )  # fmt: skip
    merged = _merge(sections.get(key, law_cls.Params), value, full + ".", source)
    return sections.with_section(key, merged)


def _merge(cls_instance: Any, data: Any, prefix: str, source: str) -> Any:
    """Return ``cls_instance`` with the keys of mapping ``data`` validated and replaced.

    A key that is no field but the name of a law of the section's registry (a
    ``LawSections`` field: ``controller.<law>``, ``model.<friction law>``) is that
    law's own section, validated against its ``Params``.
    """
    if not isinstance(data, Mapping):
        where = prefix.rstrip(".") or "(top level)"
        raise ConfigError(source, where, f"expected a mapping of keys, got {show(data)}")
    cls = type(cls_instance)
    hints = typing.get_type_hints(cls)
    laws_field = _laws_field(cls)
    fields = {f.name: f for f in dataclasses.fields(cls) if f is not laws_field}
    changes: dict[str, Any] = {}
    for key, value in data.items():
        full = prefix + _name(key)
        if key not in fields:
            if laws_field is not None and isinstance(key, str):
                registry: Registry[type] = laws_field.metadata["registry"]
                if key in registry:
                    base = changes.get(laws_field.name)
                    holder = cls_instance if base is None else _Holder(laws_field.name, base)
                    changes[laws_field.name] = _merge_law(
                        holder, laws_field, key, value, full, source
                    )
                    continue
                known = ", ".join(fields) + f"; or a {registry.kind}'s own section"
            else:
                known = ", ".join(fields)
            raise ConfigError(source, full, f"unknown key (known here: {known})")
        tp = hints[key]
        current = getattr(cls_instance, key)
        if dataclasses.is_dataclass(current):
            changes[key] = _merge(current, value, full + ".", source)
        else:
            changes[key] = _check_value(tp, fields[key].metadata, value, full, source)
    return dataclasses.replace(cls_instance, **changes) if changes else cls_instance


class _Holder:
    """An object with one attribute, the law sections merged so far in this mapping."""

    def __init__(self, name: str, value: LawSections) -> None:
        setattr(self, name, value)


def parse_config(
    data: Any, source: str, base: Config | None = None, *, deployment: bool = True
) -> Config:
    """Validate a mapping (as from YAML) onto ``base`` (default: the documented defaults).

    ``deployment=False``: a configuration read back from a record, not one to run a drive
    with: the checks of a drive's deployment are left out (checks.cross_checks)."""
    cfg = _merge(base or Config(), {} if data is None else data, "", source)
    cross_checks(cfg, source, deployment=deployment)
    return cfg


def _override_source(text: str) -> str:
    plain = len(text) <= MAX_SHOWN_CHARS and text.isprintable()
    return f"--set {text if plain else show(text)}"


def parse_override(text: str) -> tuple[list[str], Any]:
    """Split ``section.key=value`` into its key path and its value, read as in a file."""
    source = _override_source(text)
    if "=" not in text:
        raise ConfigError(source, show(text), "expected section.key=value")
    path, raw = text.split("=", 1)
    keys = [k for k in path.strip().split(".")]
    if len(keys) < 2 or not all(keys):
        raise ConfigError(source, _name(path), "expected section.key=value")
    value = parse_yaml(raw, source, _name(path)) if raw.strip() else ""
    return keys, value


def apply_overrides(
    cfg: Config, overrides: Iterable[str], base_source: str = "", *, deployment: bool = True
) -> Config:
    """Apply ``section.key=value`` overrides, each validated like the file.

    Values are checked one by one (an error names that override); the checks across
    fields run once on the result, so ``--set`` order never matters.
    ``base_source`` names where ``cfg`` came from in a cross-field error; ``deployment``
    as :func:`parse_config`'s.
    """
    texts = list(overrides)
    for text in texts:
        keys, value = parse_override(text)
        nested: Any = value
        for k in reversed(keys):
            nested = {k: nested}
        cfg = _merge(cfg, nested, "", _override_source(text))
    if texts:
        sets = _override_source(texts[0]) if len(texts) == 1 else f"{len(texts)} --set overrides"
        where = f"{base_source} with {sets}" if base_source else sets
        cross_checks(cfg, where, deployment=deployment)
    return cfg


def config_from_bytes(data: bytes, source: str = "<bytes>") -> Config:
    """A configuration from the bytes of a file, read and validated as :func:`load_config` does."""
    text = decode_text(data, source)
    parsed = parse_yaml(text, source)
    return parse_config(parsed, source)


def config_file(path: str | Path) -> str:
    """The file of a ``--config`` value: a packaged configuration by its name (``hil``,
    ``bus``, ``rig``; ``rt-ctrl config list``) where no such file is here, else ``path``.
    A directory of that name (a rig's ``--link-dir desk``, say) is not a file: the name
    still means the packaged configuration."""
    text = str(path)
    if "/" not in text and not os.path.isfile(text):
        name = text if text.endswith(".yaml") else f"{text}.yaml"
        if name in configs.names():
            return str(configs.path(name))
    return text


def load_config(path: str | Path | None = None, overrides: Iterable[str] = ()) -> Config:
    """Load and validate a YAML run configuration, then apply ``--set`` overrides.

    ``path=None`` gives the documented defaults (the same as configs/default.yaml);
    a name of a packaged configuration (``hil``) reads that one (:func:`config_file`).
    The file is read by :mod:`rt_ctrl.config.reader` (size limit, UTF-8, strict YAML).
    """
    texts = list(overrides)
    if path is None:
        return apply_overrides(Config(), texts)
    source = str(path)
    data = load_yaml_file(config_file(path))
    cfg = _merge(Config(), {} if data is None else data, "", source)
    if not texts:
        cross_checks(cfg, source)
        return cfg
    return apply_overrides(cfg, texts, source)


def _shown_laws(
    cfg: Config, laws_field: dataclasses.Field[Any], sections: LawSections
) -> list[str]:
    """The law sections a configuration shows: those given, and those its laws use."""
    if laws_field.metadata["registry"].kind == "control law":
        used = [cfg.controller.law]
    else:
        used = [cfg.plant.friction_law, cfg.controller.friction_law]
    names = list(sections.names())
    registry: Registry[type] = laws_field.metadata["registry"]
    for name in used:
        law_cls: Any = registry.get(name)
        if law_cls.Params is not None and name not in names:
            names.append(name)
    return names


def entries(cfg: Config, inst: Any) -> list[tuple[str, str, Any]]:
    """(name, doc, value) of each entry of section ``inst`` of ``cfg``, in order: its
    fields, with a law-sections field expanded to each shown law's ``Params``."""
    out: list[tuple[str, str, Any]] = []
    for f in dataclasses.fields(inst):
        value = getattr(inst, f.name)
        if "registry" in f.metadata:
            registry: Registry[type] = f.metadata["registry"]
            for name in _shown_laws(cfg, f, value):
                law_cls: Any = registry.get(name)
                doc = f"{registry.kind} {name}'s own parameters"
                out.append((name, doc, value.get(name, law_cls.Params)))
        else:
            out.append((f.name, f.metadata.get("doc", ""), value))
    return out


def _walk(cfg: Config, inst: Any, prefix: str) -> list[tuple[str, str, Any]]:
    """(key, doc, value) of every leaf of ``inst``, law sections included."""
    out: list[tuple[str, str, Any]] = []
    for name, doc, value in entries(cfg, inst):
        if dataclasses.is_dataclass(value):
            out.extend(_walk(cfg, value, f"{prefix}{name}."))
        else:
            out.append((f"{prefix}{name}", doc, value))
    return out


def describe_fields(cfg: Config | None = None) -> list[tuple[str, str, Any]]:
    """(key, doc, value) of every leaf field of ``cfg`` (default: the defaults), for docs,
    ``config show`` and ``--help``; the sections of the laws it uses or gives are included."""
    cfg = Config() if cfg is None else cfg
    return _walk(cfg, cfg, "")


def config_to_dict(cfg: Config) -> dict[str, Any]:
    """``cfg`` as the nested mapping a YAML file would give (law sections in place): what a
    record stores and :func:`parse_config` reads back to the same configuration."""
    out: dict[str, Any] = {}
    for key, _, value in _walk(cfg, cfg, ""):
        node = out
        *parents, leaf = key.split(".")
        for part in parents:
            node = node.setdefault(part, {})
        node[leaf] = value
    return out
