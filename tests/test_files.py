"""Every file rt-ctrl creates: no-follow and exclusive, or renamed from a private temporary.

A planted symbolic link (``F.writer.log -> victim``) must never redirect a write:
each side file, output and record is refused or replaced as a link, and the
victim's file keeps its bytes. ``--record`` over an existing file is refused unless
``--force``; ``--record-dir`` makes a new name per run. One CSV writer writes every
table (no ``np.float64(...)`` in a cell, no CSV nobody asked for).
"""

from __future__ import annotations

import csv
import os

import pytest

from rt_ctrl.cli import main
from rt_ctrl.errors import OutputPathError
from rt_ctrl.files import atomic_output, create_new, open_append, replace_side_file

VICTIM = b"the victim's own bytes\n"


@pytest.fixture
def victim(tmp_path):
    p = tmp_path / "victim.txt"
    p.write_bytes(VICTIM)
    return p


def _plant(link, target):
    os.symlink(target, link)
    return link


def test_create_new_refuses_a_file_a_link_and_a_dangling_link(tmp_path, victim):
    (tmp_path / "f").write_bytes(b"x")
    with pytest.raises(OutputPathError, match="exists already"):
        create_new(tmp_path / "f")
    with pytest.raises(OutputPathError, match="symbolic link"):
        create_new(_plant(tmp_path / "l", victim))
    with pytest.raises(OutputPathError, match="symbolic link"):
        create_new(_plant(tmp_path / "d", tmp_path / "nowhere"))
    assert not (tmp_path / "nowhere").exists() and victim.read_bytes() == VICTIM


def test_atomic_output_replaces_a_file_and_refuses_a_link(tmp_path, victim):
    out = tmp_path / "out.txt"
    out.write_text("old")
    with atomic_output(out) as fh:
        fh.write("new")
    assert out.read_text() == "new" and not out.is_symlink()
    link = _plant(tmp_path / "link.txt", victim)
    with pytest.raises(OutputPathError, match="symbolic link"), atomic_output(link) as fh:
        fh.write("over the victim")
    assert victim.read_bytes() == VICTIM and link.is_symlink()
    # a failed write leaves the old file and no temporary behind
    with pytest.raises(RuntimeError), atomic_output(out) as fh:
        fh.write("half")
        raise RuntimeError
    assert out.read_text() == "new" and sorted(p.name for p in tmp_path.iterdir()) == [
        "link.txt", "out.txt", "victim.txt"
    ]  # fmt: skip


def test_a_link_planted_while_writing_is_replaced_never_written_through(tmp_path, victim):
    out = tmp_path / "out.txt"
    with pytest.raises(OutputPathError), atomic_output(out) as fh:
        fh.write("data")
        _plant(out, victim)  # another user's link appears before the rename
    assert victim.read_bytes() == VICTIM


def test_side_files_and_append_files_refuse_links(tmp_path, victim):
    with pytest.raises(OutputPathError, match="symbolic link"):
        replace_side_file(_plant(tmp_path / "side", victim))
    with pytest.raises(OutputPathError, match="symbolic link"):
        open_append(_plant(tmp_path / "status", victim))
    assert victim.read_bytes() == VICTIM
    (tmp_path / "old").write_bytes(b"left by an earlier run")
    os.close(replace_side_file(tmp_path / "old"))
    assert (tmp_path / "old").read_bytes() == b""


def test_the_device_outputs_are_written_as_they_are(tmp_path):
    with atomic_output("/dev/null") as fh:  # never renamed over: /dev/null stays a device
        fh.write("nothing")
    assert os.path.exists("/dev/null") and not os.path.isfile("/dev/null")


@pytest.mark.parametrize("planted", ["F.mcap", "F.mcap.writer.log"])
def test_record_side_file_links_are_refused_before_the_run(tmp_path, victim, capsys, planted):
    _plant(tmp_path / planted, victim)
    rc = main(["run", "--duration", "0.2", "--record", str(tmp_path / "F.mcap")])
    err = capsys.readouterr().err
    assert rc == 2 and "symbolic link" in err, err
    assert victim.read_bytes() == VICTIM
    assert "ticks" not in capsys.readouterr().out  # refused before the run


def test_log_csv_and_plot_links_are_refused(tmp_path, victim, capsys):
    for opt, name in (("--log", "run.csv"), ("--plot", "run.png")):
        link = _plant(tmp_path / name, victim)
        assert main(["run", "--duration", "0.1", opt, str(link)]) == 2
        assert "symbolic link" in capsys.readouterr().err
    assert victim.read_bytes() == VICTIM


def test_recover_refuses_a_planted_recovered_file(tmp_path, victim, capsys):
    rec = tmp_path / "r.mcap"
    assert main(["run", "--duration", "0.2", "--record", str(rec)]) == 0
    _plant(tmp_path / "r.recovered.mcap", victim)
    assert main(["record", "recover", str(rec)]) == 2
    assert "symbolic link" in capsys.readouterr().err
    assert victim.read_bytes() == VICTIM


def test_record_over_an_existing_file_needs_force(tmp_path, capsys):
    rec = tmp_path / "run.mcap"
    rec.write_bytes(b"an earlier run worth keeping")
    assert main(["run", "--duration", "0.2", "--record", str(rec)]) == 2
    assert "exists already" in capsys.readouterr().err
    assert rec.read_bytes() == b"an earlier run worth keeping"
    # through the config's loop.record too: refused by the writer's exclusive create, before
    # the run
    assert main(["run", "--duration", "0.2", "--set", f"loop.record={rec}"]) == 2
    assert "exists already" in capsys.readouterr().err
    assert main(["run", "--duration", "0.2", "--record", str(rec), "--force"]) == 0
    assert rec.read_bytes()[:8] == b"\x89MCAP0\r\n"


def test_record_dir_gives_each_run_a_new_name(tmp_path, capsys):
    import json

    d = tmp_path / "runs"
    names = []
    for _ in range(2):
        assert main(["run", "--duration", "0.1", "--json", "--record-dir", str(d)]) == 0
        names.append(json.loads(capsys.readouterr().out)["record_file"])
    assert names[0] != names[1]
    assert sorted(p.name for p in d.iterdir()) == sorted(os.path.basename(n) for n in names)
    assert all(os.path.basename(n).startswith("run-") and n.endswith(".mcap") for n in names)
    assert main(["run", "--record", "x.mcap", "--record-dir", str(d)]) == 2


def test_a_missing_record_directory_is_refused_before_the_run(tmp_path, capsys):
    rc = main(["run", "--set", f"loop.record={tmp_path}/nowhere/x.mcap"])
    out = capsys.readouterr()
    assert rc == 2 and "No such file or directory" in out.err and "ticks" not in out.out


def test_replay_writes_its_csv_only_when_asked_and_plain_numbers(tmp_path, capsys):
    rec = tmp_path / "r.mcap"
    assert main(["run", "--duration", "0.3", "--record", str(rec)]) == 0
    before = set(os.listdir(tmp_path))
    assert main(["replay", str(rec), "--set", "controller.L=60"]) == 0
    assert set(os.listdir(tmp_path)) == before  # no CSV nobody asked for
    out = tmp_path / "whatif.csv"
    assert main(["replay", str(rec), "--set", "controller.L=60", "--csv", str(out)]) == 0
    text = out.read_text()
    assert "np." not in text and "float64" not in text
    rows = list(csv.DictReader(text.splitlines()))
    assert len(rows) == 300 and float(rows[0]["t_s"]) == 0.0
    for r in rows:
        diff = float(r["replayed_u_nm"]) - float(r["recorded_u_nm"])
        assert float(r["difference_nm"]) == diff
