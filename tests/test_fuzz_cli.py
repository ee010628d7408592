"""Bad arguments to ``python -m pandalab``: exit code 2 and one line on stderr naming them.

Each case runs the real command line in a fresh process (no simulation starts: the
arguments are refused first), so what a student sees in a terminal is what is tested.
"""

from __future__ import annotations

import subprocess
import sys

import pytest

BANNER = ("pybullet's import banner ('pybullet build time: ...') is a second line on stderr: "
          "__main__ imports pybullet (through task/pretrained) before it rejects the argument")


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
    pytest.param(["demo", "--x", "nan"], "object_xy",
                 marks=pytest.mark.xfail(reason=BANNER, strict=True)),
    pytest.param(["demo", "--y", "5"], "object_xy",
                 marks=pytest.mark.xfail(reason=BANNER, strict=True)),
    pytest.param(["demo", "--seed", "-1"], "seed",
                 marks=pytest.mark.xfail(reason=BANNER + "; and the tqdm bar is drawn before "
                                         "pick_and_place rejects the seed", strict=True)),
    pytest.param(["train", "--seed", "-1", "--out", "{tmp}"], "seed",
                 marks=pytest.mark.xfail(reason=BANNER, strict=True)),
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
