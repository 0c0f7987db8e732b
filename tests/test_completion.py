"""Shell completion scripts: generated from the parsers, and they complete in bash."""

from __future__ import annotations

import shutil
import subprocess
import sys

import pytest


def _script(cmd: str, shell: str) -> str:
    out = subprocess.run(
        [sys.executable, "-m", cmd, "--print-completion", shell],
        capture_output=True, text=True, check=True,
    )  # fmt: skip
    return out.stdout


@pytest.mark.skipif(shutil.which("bash") is None, reason="needs bash")
@pytest.mark.parametrize(
    ("words", "expected"),
    [
        (["rt-ctrl", "an"], "analyze"),
        (["rt-ctrl", "analyze", "bi"], "bifurcation"),
        (["rt-ctrl", "run", "--dur"], "--duration"),
        (["rt-ctrl", "record", "rec"], "recover"),
    ],
)
def test_bash_completes_subcommands_and_options(tmp_path, words, expected):
    script = tmp_path / "rt-ctrl.bash"
    script.write_text(_script("rt_ctrl", "bash"))
    words_sh = " ".join(words)
    out = subprocess.run(
        ["bash", "-c", f'source {script}; COMP_WORDS=({words_sh}); COMP_CWORD={len(words) - 1}; '
         '_shtab_rt_ctrl; echo "${COMPREPLY[@]}"'],
        capture_output=True, text=True, check=True,
    )  # fmt: skip
    assert expected in out.stdout.split()


def test_zsh_script_and_sim_plant_script():
    assert "#compdef rt-ctrl" in _script("rt_ctrl", "zsh")
    assert "serve" in _script("rt_ctrl.sim_plant", "bash")
