"""The compiled tick (rt_ctrl/native.py): loaded only from a build of the sources installed,
all modules or none, and, built, the pure modules' results bit for bit."""

from __future__ import annotations

import json
import os
import subprocess
import sys
from pathlib import Path

import pytest

from rt_ctrl import native
from rt_ctrl.app import native_build
from rt_ctrl.cli import main

ROOT = Path(__file__).resolve().parents[1]


def fake_build(root: Path, key: str, *, drop: str | None = None) -> Path:
    """A build directory with a manifest and (empty) files for every module."""
    build = root / key
    ext = ".so"
    names = (*native.NATIVE_MODULES, *native.NATIVE_C_MODULES)
    modules = {n: n.replace(".", "/") + ext for n in names}
    modules["abc__mypyc"] = "abc__mypyc" + ext
    for name, rel in modules.items():
        if name == drop:
            continue
        (build / rel).parent.mkdir(parents=True, exist_ok=True)
        (build / rel).write_bytes(b"")
    doc = {"key": key, "group": "abc__mypyc", "modules": modules}
    (build / native.MANIFEST).write_text(json.dumps(doc))
    return build


def resolve(monkeypatch, tmp_path, **env: str) -> native._Finder:
    monkeypatch.setenv(native.NATIVE_DIR_ENV, str(tmp_path))
    monkeypatch.delenv(native.NATIVE_ENV, raising=False)
    monkeypatch.delenv("RT_CTRL_KERNEL", raising=False)
    for k, v in env.items():
        monkeypatch.setenv(k, v)
    f = native._Finder()
    f._resolve()
    return f


def test_a_build_of_these_sources_serves_every_module_and_its_shared_library(monkeypatch, tmp_path):
    build = fake_build(tmp_path, native.source_key())
    f = resolve(monkeypatch, tmp_path)
    assert f.files is not None
    assert set(f.files) == {*native.NATIVE_MODULES, *native.NATIVE_C_MODULES, "abc__mypyc"}
    assert f.build == build
    assert f.reason.startswith(f"compiled: {len(native.NATIVE_MODULES)} modules")
    spec = f.find_spec("rt_ctrl.control.safety")
    assert spec is not None and spec.origin == str(build / "rt_ctrl/control/safety.so")
    assert f.find_spec("rt_ctrl.runtime.summary") is None  # not in the set: the pure module


def test_no_build_another_key_or_half_a_build_is_the_pure_modules(monkeypatch, tmp_path):
    f = resolve(monkeypatch, tmp_path)
    assert f.files == {} and "no build for these sources" in f.reason
    fake_build(tmp_path, "0" * 24)  # a build of other sources (one was edited since)
    assert resolve(monkeypatch, tmp_path).files == {}
    fake_build(tmp_path, native.source_key(), drop="rt_ctrl.sim_plant.rig")
    f = resolve(monkeypatch, tmp_path)
    assert f.files == {} and f.find_spec("rt_ctrl.control.safety") is None
    fake_build(tmp_path / "c", native.source_key(), drop="rt_ctrl.drivers._can_message")
    f = resolve(monkeypatch, tmp_path / "c")
    assert f.files == {} and f.find_spec("rt_ctrl.drivers._can_message") is None


def test_a_build_others_could_write_is_never_loaded(monkeypatch, tmp_path):
    build = fake_build(tmp_path, native.source_key())
    one = build / "rt_ctrl/control/safety.so"
    one.chmod(0o666)
    assert resolve(monkeypatch, tmp_path).files == {}
    one.chmod(0o644)
    build.chmod(0o777)
    assert resolve(monkeypatch, tmp_path).files == {}
    build.chmod(0o700)
    assert resolve(monkeypatch, tmp_path).files


@pytest.mark.parametrize(("var", "value"), [(native.NATIVE_ENV, "0"), ("RT_CTRL_KERNEL", "python")])
def test_the_switch_keeps_the_pure_modules_whatever_is_built(monkeypatch, tmp_path, var, value):
    fake_build(tmp_path, native.source_key())
    f = resolve(monkeypatch, tmp_path, **{var: value})
    assert f.files == {} and f.reason == f"off ({var}={value})"


def test_the_key_follows_every_source_of_the_set(monkeypatch):
    key = native.source_key()
    real = native.source_path

    def edited(name: str) -> Path:
        p = real(name)
        return p.with_name("law.py") if name == "rt_ctrl.control.reference" else p

    monkeypatch.setattr(native, "source_path", edited)
    assert native.source_key() != key
    monkeypatch.setattr(native, "source_path", real)
    assert native.source_key() == key
    c_real = native.c_source_path
    # the C modules' sources count too
    monkeypatch.setattr(native, "c_source_path", lambda name: real("rt_ctrl.control.reference"))
    assert native.source_key() != key
    assert c_real("rt_ctrl.drivers._can_message").name == "_can_message.c"


def test_the_suite_itself_runs_the_pure_modules():
    st = native.status()
    assert os.environ[native.NATIVE_ENV] == "0"
    assert st["modules_imported"] and st["modules_compiled"] == [] and not st["compiled"]
    from rt_ctrl.drivers import can_frame

    assert can_frame._C_FRAME is None and "rt_ctrl.drivers._can_message" not in sys.modules


def test_build_without_what_it_needs_names_it_in_one_line(monkeypatch, capsys):
    monkeypatch.setattr(
        native_build, "requirements", lambda: ["a C compiler (cc, as this Python was built with)"]
    )
    assert main(["native", "build"]) == 3
    err = capsys.readouterr().err.strip().splitlines()
    assert err == ["rt-ctrl: cannot build the compiled tick: missing a C compiler (cc, as this "
                   "Python was built with)"]  # fmt: skip


def test_build_into_a_cache_that_cannot_be_written_is_refused_before_compiling(
    monkeypatch, tmp_path, capsys
):
    blocker = tmp_path / "a-file"
    blocker.write_text("")
    monkeypatch.setenv(native.NATIVE_DIR_ENV, str(blocker / "native"))
    monkeypatch.setattr(native_build, "requirements", lambda: [])
    monkeypatch.setattr(native_build.subprocess, "run", lambda *a, **k: pytest.fail("compiled"))
    assert main(["native", "build"]) == 3
    err = capsys.readouterr().err.strip().splitlines()
    assert len(err) == 1 and f"its cache {blocker / 'native'} cannot be written" in err[0]
    assert native.NATIVE_DIR_ENV in err[0]


def test_status_and_clean(monkeypatch, tmp_path, capsys):
    monkeypatch.setenv(native.NATIVE_DIR_ENV, str(tmp_path))
    fake_build(tmp_path, "1" * 24)
    (tmp_path / ".half-built").mkdir()
    (tmp_path / "keep").mkdir()  # not a build: left alone
    assert main(["native", "status", "--json"]) == 0
    st = json.loads(capsys.readouterr().out)
    assert st["compiled"] is False and st["cache"] == str(tmp_path)
    assert main(["native", "clean"]) == 0
    assert sorted(p.name for p in tmp_path.iterdir()) == ["keep"]


needs_build = pytest.mark.skipif(
    bool(native_build.requirements()),
    reason="cannot build here: " + "; ".join(native_build.requirements()),
)

#: test modules that exercise the tick and patch nothing in it: run compiled too
COMPILED_TESTS = (
    "tests/test_speed_golden.py", "tests/test_firmware.py", "tests/test_observer.py",
    "tests/test_reference.py", "tests/test_plant.py", "tests/test_plant_substeps.py",
    "tests/test_safe_stop.py",
    "tests/test_faults.py", "tests/test_closed_loop.py", "tests/test_friction_laws.py",
    # the protocol stack: the CiA 402 driver, its supervision, the codecs, the virtual drive
    "tests/test_can_stack.py", "tests/test_cia402.py", "tests/test_drive_bringup.py",
    "tests/test_drive_exits.py", "tests/test_drive_supervision.py", "tests/test_freshness.py",
    "tests/test_virtual_drive.py", "tests/test_blind_window.py", "tests/test_driver_loop.py",
)  # fmt: skip


@needs_build
def test_built_the_tick_runs_compiled_with_the_same_results_bit_for_bit(tmp_path):
    env = {**os.environ, native.NATIVE_DIR_ENV: str(tmp_path / "cache"), native.NATIVE_ENV: "1"}
    env.pop("RT_CTRL_KERNEL", None)
    out = subprocess.run(
        [sys.executable, "-m", "rt_ctrl", "native", "build", "--json"],
        env=env, capture_output=True, text=True, timeout=900, check=False,
    )  # fmt: skip
    assert out.returncode == 0, out.stderr
    assert json.loads(out.stdout)["built"] is True
    st = subprocess.run(
        [sys.executable, "-m", "rt_ctrl", "native", "status", "--json"],
        env=env, capture_output=True, text=True, timeout=300, check=True,
    )  # fmt: skip
    status = json.loads(st.stdout)
    assert status["compiled"] and status["modules_compiled"] == sorted(native.NATIVE_MODULES)
    assert status["c_modules"] == sorted(native.NATIVE_C_MODULES)  # can_frame loaded its twin
    ran = subprocess.run(
        [sys.executable, "-m", "rt_ctrl", "run", "--duration", "0.5", "--json"],
        cwd=tmp_path, env=env, capture_output=True, text=True, timeout=300, check=True,
    )  # fmt: skip
    assert json.loads(ran.stdout)["native_tick"] is True  # the summary says which ran
    # the golden digests (every tick of rest, moving, stack and a noisy run) and the shell's
    # behaviour tests, compiled
    run = subprocess.run(
        [sys.executable, "-m", "pytest", "-p", "no:cacheprovider", "-q", *COMPILED_TESTS],
        cwd=ROOT, env=env, capture_output=True, text=True, timeout=1800, check=False,
    )  # fmt: skip
    assert run.returncode == 0, run.stdout[-3000:] + run.stderr[-2000:]
    # a source edited after the build: the next process runs the pure modules
    env_edit = {**env, "PYTHONPATH": str(_edited_tree(tmp_path))}
    st = subprocess.run(
        [sys.executable, "-m", "rt_ctrl", "native", "status", "--json"],
        cwd=tmp_path, env=env_edit, capture_output=True, text=True, timeout=300, check=True,
    )  # fmt: skip
    edited = json.loads(st.stdout)
    assert edited["compiled"] is False and "no build for these sources" in edited["reason"]


def _edited_tree(tmp_path: Path) -> Path:
    """The package in its installed shape with one compiled module's source edited."""
    tree = tmp_path / "tree"
    native_build._package_tree(tree)
    ref = tree / "rt_ctrl" / "control" / "reference.py"
    ref.write_text(ref.read_text() + "\n# edited\n")
    return tree
