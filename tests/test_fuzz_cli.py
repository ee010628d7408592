"""Bad arguments to ``python -m pandalab``: exit code 2 and one line on stderr naming them.

Each case runs the real command line in a fresh process (no simulation starts: the
arguments are refused first), so what a student sees in a terminal is what is tested.
"""

from __future__ import annotations

import subprocess
import sys

import pytest


def _run(*args: str, cwd) -> subprocess.CompletedProcess:
    return subprocess.run([sys.executable, "-m", "pandalab", *args], capture_output=True,
                          text=True, timeout=120, cwd=cwd)


@pytest.mark.parametrize(("args", "name"), [
    (["demo", "--mass", "nan"], "--mass"),
    (["demo", "--mass", "inf"], "--mass"),
    (["demo", "--mass", "-1"], "--mass"),
    (["demo", "--mass", "11"], "--mass"),
    (["demo", "--mass", "heavy"], "--mass"),
    (["demo", "--seed", "1.5"], "--seed"),
    (["demo", "--model", "perfect"], "--model"),
    (["demo", "--colour", "red"], "--colour"),
    (["fly"], "fly"),
    ([], "command"),
    # pybullet's import banner would be a second line: these are refused before it
    # is imported, or with it imported quietly.
    (["demo", "--x", "nan"], "object_xy[0] = nan is not finite"),
    (["demo", "--y", "5"], "object_xy[1] = 5.000 m (y) is outside [-0.30, -0.10]"),
    (["demo", "--seed", "-1"], "--seed must be a non-negative integer, got -1"),
    (["train", "--seed", "-1", "--out", "{tmp}"], "--seed must be a non-negative integer"),
])
def test_bad_arguments_exit_2_with_one_line(tmp_path, args, name):
    args = [a.replace("{tmp}", str(tmp_path / "out")) for a in args]
    result = _run(*args, cwd=tmp_path)
    lines = result.stderr.splitlines()
    assert result.returncode == 2, (result.returncode, result.stderr)
    assert result.stdout == ""
    assert len(lines) == 1, lines
    assert lines[0].startswith("python -m pandalab") and "error:" in lines[0], lines[0]
    assert name in lines[0], lines[0]
    assert not (tmp_path / "out").exists()      # nothing was written either


def test_pybullet_is_imported_without_its_banner():
    # The simulator, the collision checker and the replays all import PyBullet
    # through pandalab._pybullet: the first of them leaves stderr empty.
    code = ("import sys\nfrom pandalab import sim\nimport pybullet\n"
            "print('after', file=sys.stderr)")
    result = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True,
                            timeout=120)
    assert result.returncode == 0, result.stderr
    assert result.stderr == "after\n" and result.stdout == ""
