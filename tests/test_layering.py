"""The layers of rt_ctrl, as import-linter contracts in pyproject.toml (.ci/lint_imports.sh).

Highest first: cli <- app <- lab <- runtime <- record <- simulation <- the virtual rig
(sim_plant) <- the drivers' clients <- transports <- codecs <- identify <- control |
analysis <- config <- friction <- errors. The rig never imports the firmware, the
loop, the record or the drivers' clients; control, friction, analysis, identification
and the codecs import no I/O library and no clock. Imports inside functions count.

These tests check the contracts themselves: that they cover every module, that the
package as installed keeps them, and that a planted upward import breaks them.
"""

from __future__ import annotations

import ast
import re
import shutil
import subprocess
import tomllib
from pathlib import Path

import pytest

ROOT = Path(__file__).resolve().parents[1]
PYPROJECT = tomllib.loads((ROOT / "pyproject.toml").read_text(encoding="utf-8"))
CONTRACTS = {c["id"]: c for c in PYPROJECT["tool"]["importlinter"]["contracts"]}
#: folder in the repository -> the package it is installed as
PACKAGE_OF_DIR = {
    "rt_ctrl": "rt_ctrl",
    "drivers": "rt_ctrl.drivers",
    "sim_plant": "rt_ctrl.sim_plant",
}
PACKAGE_OF_DIR["configs"] = "rt_ctrl.configs"


def _layer_names() -> list[list[str]]:
    """The layers of the layers contract, highest first, each a list of module names."""
    out = []
    for layer in CONTRACTS["layers"]["layers"]:
        out.append([m.strip() for m in layer.replace(":", "|").split("|") if m.strip()])
    return out


def _modules() -> dict[str, Path]:
    """Every module of the installed package: dotted name -> its file in the repository."""
    out = {}
    for folder, pkg in PACKAGE_OF_DIR.items():
        for path in sorted((ROOT / folder).rglob("*.py")):
            rel = path.relative_to(ROOT / folder).with_suffix("")
            parts = [p for p in rel.parts if p != "__init__"]
            out[".".join([pkg, *parts])] = path
    return out


def _layer_of(module: str) -> int | None:
    for i, names in enumerate(_layer_names()):
        for name in names:
            if module == name or module.startswith(name + "."):
                return i
    return None


def _lint(tree: Path, tmp_path: Path) -> subprocess.CompletedProcess[str]:
    script = ROOT / ".ci" / "lint_imports.sh"
    return subprocess.run(
        ["bash", str(script), str(ROOT / "pyproject.toml"), str(tree)],
        capture_output=True,
        text=True,
        timeout=300,
        cwd=tmp_path,
        check=False,
    )


def _copy_sources(dst: Path) -> Path:
    for folder in PACKAGE_OF_DIR:
        shutil.copytree(ROOT / folder, dst / folder, ignore=shutil.ignore_patterns("__pycache__"))
    return dst


def test_every_module_has_a_layer() -> None:
    # rt_ctrl and rt_ctrl.drivers are the only modules in no layer (the drivers' modules
    # are each in theirs): package docstrings that import nothing, but for the root's
    # finder of the compiled tick, rt_ctrl.native, in the bottom layer
    missing = [m for m in _modules() if _layer_of(m) is None]
    assert missing == ["rt_ctrl", "rt_ctrl.drivers"]
    allowed = {"rt_ctrl/__init__.py": [("rt_ctrl", "native")], "drivers/__init__.py": []}
    for rel, expected in allowed.items():
        tree = ast.parse((ROOT / rel).read_text(encoding="utf-8"))
        found = [
            (getattr(n, "module", None), a.name)
            for n in ast.walk(tree)
            if isinstance(n, ast.Import | ast.ImportFrom)
            for a in n.names
        ]
        assert found == expected, rel


def test_every_package_folder_is_installed() -> None:
    packages = set(PYPROJECT["tool"]["setuptools"]["packages"])
    for folder, pkg in PACKAGE_OF_DIR.items():
        for init in (ROOT / folder).rglob("__init__.py"):
            rel = init.parent.relative_to(ROOT / folder).parts
            assert ".".join([pkg, *rel]) in packages, f"{init.parent} is not in the wheel"
    assert {p.split(".")[0] for p in packages} == {"rt_ctrl"}


def test_the_package_keeps_its_contracts(tmp_path: Path) -> None:
    out = _lint(ROOT, tmp_path)
    assert out.returncode == 0, out.stdout[-3000:] + out.stderr[-2000:]
    assert f"{len(CONTRACTS)} kept, 0 broken" in out.stdout


@pytest.mark.parametrize(
    ("module", "line", "contract"),
    [
        # the rig may not know the firmware: a lazy import inside a function counts
        (
            "sim_plant/plant.py",
            "def _planted():\n    from rt_ctrl.control import firmware\n",
            "rig",
        ),
        ("rt_ctrl/friction/stribeck.py", "from rt_ctrl.runtime import loop\n", "layers"),
        ("drivers/canopen_codec.py", "import time\n", "pure"),
    ],
)
def test_a_planted_import_breaks_a_contract(
    tmp_path: Path, module: str, line: str, contract: str
) -> None:
    tree = _copy_sources(tmp_path / "src")
    target = tree / module
    target.write_text(target.read_text(encoding="utf-8") + "\n\n" + line, encoding="utf-8")
    out = _lint(tree, tmp_path)
    assert out.returncode != 0
    assert f"{CONTRACTS[contract]['name'][:40]}" in " ".join(out.stdout.split())
    assert "BROKEN" in out.stdout


def test_no_module_starts_another_by_a_higher_layers_name() -> None:
    """``python -m rt_ctrl.cli...`` spawned from the rig is an upward dependency too."""
    started = re.compile(r"""["']-m["'],\s*["'](rt_ctrl[\w.]*)["']|-m (rt_ctrl[\w.]*)""")
    for module, path in _modules().items():
        rank = _layer_of(module)
        if rank is None:
            continue
        for m in started.finditer(path.read_text(encoding="utf-8")):
            other = m.group(1) or m.group(2)
            other_rank = _layer_of(other)
            if other_rank is not None and other_rank < rank:
                pytest.fail(f"{path.relative_to(ROOT)} starts {other}, a higher layer")


def _readme_layout() -> dict[str, set[str]]:
    """README's layout table: folder -> the module names its row gives in backticks."""
    readme = (ROOT / "README.md").read_text(encoding="utf-8")
    section = readme.split("## Layout", 1)[1].split("\n## ", 1)[0]
    out = {}
    for line in section.splitlines():
        cells = line.split("|")
        if len(cells) < 4 or not cells[1].strip().startswith("`"):
            continue
        folder = cells[1].strip().strip("`").rstrip("/")
        out[folder] = set(re.findall(r"`([\w.]+)`", cells[3]))
    return out


@pytest.mark.parametrize(
    "folder",
    [
        "rt_ctrl",
        "drivers",
        "sim_plant",
        *(
            str(d.parent.relative_to(ROOT))
            for d in sorted((ROOT / "rt_ctrl").rglob("*/__init__.py"))
        ),
    ],
)
def test_the_readme_layout_names_every_module_of_a_folder(folder: str) -> None:
    table = _readme_layout()
    assert folder in table, f"README's layout has no row for {folder}/"
    have = {p.stem for p in (ROOT / folder).glob("*.py") if p.stem != "__init__"}
    named = {n for n in table[folder] if not n.endswith((".py", ".c"))}
    assert have == named, (
        f"{folder}/: not in README {sorted(have - named)}, gone {sorted(named - have)}"
    )
    # the C sources too (the compiled tick's): each named, and each named one there
    c_have = {p.name for p in (ROOT / folder).glob("*.c")}
    c_named = {n for n in table[folder] if n.endswith(".c")}
    assert c_have == c_named, f"{folder}/: C sources {sorted(c_have)}, README {sorted(c_named)}"
