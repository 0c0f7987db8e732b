"""The layers of rt_ctrl, lowest first; a module imports only from its own layer or below.

    core     errors, model, config, fault_plan, configs (data)
    control  firmware, observer, reference, analysis   (no I/O library)
    codecs   the pure wire codecs in drivers/          (no I/O library, no clock)
    devices  drivers and transports in drivers/
    runtime  loop, summary, stop, record (the run record: writer process, reader), realtime,
             latency, doctor (the lab PC: RT settings, latency self-test, preflight)
    rig      the virtual rig, sim_plant/
    app      the one composition root: a config in, a configured session out; replay
    cli      rt_ctrl.cli and the ``python -m`` launchers (``__main__``)

Imports inside functions count as well: a lazy import is still a dependency.
"""

from __future__ import annotations

import ast
from pathlib import Path

import pytest

ROOT = Path(__file__).resolve().parents[1]

#: (layer, directory, module names or "*" for the rest of that directory), lowest first.
LAYERS: list[tuple[str, str, tuple[str, ...]]] = [
    (
        "core",
        "rt_ctrl",
        ("__init__", "errors", "model", "config_reader", "config_checks", "config", "fault_plan"),
    ),
    ("core", "configs", ("*",)),
    ("control", "rt_ctrl", ("safety", "firmware", "observer", "reference")),
    ("control", "rt_ctrl", ("identify_plan", "identify_experiments")),
    ("control", "rt_ctrl", ("identify_fit", "identify_inertia", "identify_result")),
    ("control", "rt_ctrl/analysis", ("*",)),
    ("codecs", "drivers", ("canopen_codec", "cia402", "slcan_codec", "encoder_codec")),
    ("devices", "drivers", ("*",)),
    (
        "runtime",
        "rt_ctrl",
        ("loop", "summary", "stop", "record", "record_format", "record_writer", "record_file"),
    ),
    ("runtime", "rt_ctrl", ("realtime", "latency", "doctor_host", "doctor_devices", "doctor")),
    ("cli", "sim_plant", ("__main__",)),
    ("rig", "sim_plant", ("*",)),
    ("app", "rt_ctrl", ("app", "replay", "identify")),
    ("cli", "rt_ctrl/cli", ("*",)),
    ("cli", "rt_ctrl", ("__main__",)),
]
ORDER = ["core", "control", "codecs", "devices", "runtime", "rig", "app", "cli"]

#: Third-party and stdlib modules that do I/O or keep time: not in control or codecs.
IO_MODULES = {"can", "serial", "yaml", "matplotlib", "socket", "select", "time", "os", "csv"}
PURE_LAYERS = {"control", "codecs"}

PACKAGE_OF_DIR = {
    "rt_ctrl": "rt_ctrl",
    "rt_ctrl/analysis": "rt_ctrl.analysis",
    "rt_ctrl/cli": "rt_ctrl.cli",
    "drivers": "rt_ctrl.drivers",
    "sim_plant": "rt_ctrl.sim_plant",
    "configs": "rt_ctrl.configs",
}


def _modules() -> dict[str, tuple[str, Path]]:
    """Dotted module name -> (layer, file) for every module of the package."""
    out: dict[str, tuple[str, Path]] = {}
    for layer, folder, names in LAYERS:
        pkg = PACKAGE_OF_DIR[folder]
        for path in sorted((ROOT / folder).glob("*.py")):
            stem = path.stem
            dotted = pkg if stem == "__init__" else f"{pkg}.{stem}"
            if dotted in out:
                continue
            if names == ("*",) or stem in names:
                out[dotted] = (layer, path)
    return out


MODULES = _modules()


def _imports(path: Path, dotted: str) -> set[str]:
    tree = ast.parse(path.read_text(encoding="utf-8"))
    pkg = dotted if path.stem == "__init__" else dotted.rpartition(".")[0]
    names: set[str] = set()
    for node in ast.walk(tree):
        if isinstance(node, ast.Import):
            names.update(a.name for a in node.names)
        elif isinstance(node, ast.ImportFrom):
            if node.level:
                base = pkg.rsplit(".", node.level - 1)[0] if node.level > 1 else pkg
                mod = f"{base}.{node.module}" if node.module else base
            else:
                mod = node.module or ""
            names.add(mod)
            # ``from pkg import module`` imports the module itself
            names.update(f"{mod}.{a.name}" for a in node.names)
    return names


def _layer_of(name: str) -> str | None:
    while name:
        if name in MODULES:
            return MODULES[name][0]
        name = name.rpartition(".")[0]
    return None


def test_every_module_has_a_layer():
    for folder in PACKAGE_OF_DIR:
        for path in (ROOT / folder).glob("*.py"):
            assert any(p == path for _, p in MODULES.values()), f"{path} has no layer"


@pytest.mark.parametrize("dotted", sorted(MODULES))
def test_imports_only_downward(dotted):
    layer, path = MODULES[dotted]
    rank = ORDER.index(layer)
    for name in sorted(_imports(path, dotted)):
        if not name.startswith("rt_ctrl"):
            if layer in PURE_LAYERS:
                assert name.split(".")[0] not in IO_MODULES, (
                    f"{path.relative_to(ROOT)} ({layer}) imports the I/O module {name}"
                )
            continue
        target = _layer_of(name)
        if target is None:
            continue  # a name imported from a package's __init__, checked through the package
        assert ORDER.index(target) <= rank, (
            f"{path.relative_to(ROOT)} ({layer}) imports {name} ({target}): upward"
        )


def test_no_module_starts_another_by_a_higher_layers_name():
    """``python -m rt_ctrl.cli...`` spawned from the rig is an upward dependency too."""
    for layer, path in MODULES.values():
        text = path.read_text(encoding="utf-8")
        for other, (other_layer, _) in MODULES.items():
            if ORDER.index(other_layer) > ORDER.index(layer) and f'"{other}"' in text:
                pytest.fail(f"{path.relative_to(ROOT)} ({layer}) names {other} ({other_layer})")


def test_the_wheel_has_one_top_level_package():
    import tomllib

    cfg = tomllib.loads((ROOT / "pyproject.toml").read_text(encoding="utf-8"))
    packages = cfg["tool"]["setuptools"]["packages"]
    assert {p.split(".")[0] for p in packages} == {"rt_ctrl"}
