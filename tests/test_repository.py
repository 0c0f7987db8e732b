"""What the repository promises about itself: it points nowhere outside itself, one version."""

from __future__ import annotations

import subprocess
import sys
from pathlib import Path

import rt_ctrl

ROOT = Path(__file__).resolve().parents[1]
TEXT_SUFFIXES = {".py", ".md", ".yaml", ".toml", ".txt", ".cfg", ".sh", ""}


def _tracked_text_files() -> list[Path]:
    out = subprocess.run(
        ["git", "ls-files"], cwd=ROOT, capture_output=True, text=True, check=True
    ).stdout.split()
    return [ROOT / p for p in out if Path(p).suffix in TEXT_SUFFIXES and (ROOT / p).is_file()]


def test_no_file_points_outside_the_repository():
    # docs/model.md is the project's copy of the model; nothing may cite the seed's folder
    bad = []
    for path in _tracked_text_files():
        if path.name == "test_repository.py":
            continue
        text = path.read_text(encoding="utf-8", errors="replace")
        for needle in ("MODEL.md", "../shared", "shared/seed"):
            if needle in text:
                bad.append(f"{path.relative_to(ROOT)}: {needle}")
    assert not bad, bad


def test_the_version_has_one_source():
    pyproject = (ROOT / "pyproject.toml").read_text(encoding="utf-8")
    assert 'dynamic = ["version"]' in pyproject
    assert rt_ctrl.__version__ in (ROOT / "CHANGELOG.md").read_text(encoding="utf-8")
    out = subprocess.run(
        [sys.executable, "-m", "rt_ctrl", "--version"], capture_output=True, text=True, check=True
    )
    assert out.stdout.strip() == f"rt-ctrl {rt_ctrl.__version__}"


def test_every_config_key_is_in_the_readme_table_with_its_default():
    from rt_ctrl.config import describe_fields

    readme = (ROOT / "README.md").read_text(encoding="utf-8")
    rows = [ln.split("|") for ln in readme.splitlines() if ln.startswith("| `")]
    table = {(r[1].strip(), r[2].strip()) for r in rows if len(r) > 3}
    for key, _doc, default in describe_fields():
        assert (f"`{key}`", repr(default)) in table, f"README's config table: {key} {default!r}"


def test_ci_runs_the_readme_test_command_verbatim_in_a_venv():
    readme = (ROOT / "README.md").read_text(encoding="utf-8")
    block = readme.split("```sh\n", 1)[1].split("```", 1)[0]
    run_line, test_line = (line.split("   #")[0].strip() for line in block.splitlines()[:2])
    for line in (run_line, test_line):  # a venv first: Debian's pip refuses the system python
        assert line.startswith("python3 -m venv .venv && . .venv/bin/activate && pip install")
    ci = (ROOT / ".ci" / "run").read_text(encoding="utf-8")
    assert test_line in ci.splitlines()
    # the fast suite, the wheel check, then the wall-clock tests apart
    assert test_line.index('-m "not wallclock"') < test_line.index("wheel_check")
    assert test_line.index("wheel_check") < test_line.index("-m wallclock")
