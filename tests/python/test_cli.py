# SPDX-License-Identifier: GPL-3.0-or-later
"""The `viscera` command: user mistakes end with exit code 2 and one line on stderr."""

import json
import subprocess
import sys

import pytest


def viscera(*args):
    return subprocess.run([sys.executable, "-m", "viscera", *args], capture_output=True, text=True, timeout=120)


@pytest.mark.parametrize("args", [
    ["bench", "step", "--repeats", "0"],
    ["bench", "step", "--sizes", "4,x"],
    ["bench", "step", "--sizes", "0"],
    ["frobnicate"],
    ["study", "consistency"],  # --out missing
])
def test_user_mistakes_exit_2_with_one_line(args):
    result = viscera(*args)
    assert result.returncode == 2, result.stderr
    lines = [line for line in result.stderr.splitlines() if line.strip()]
    assert len(lines) == 1 and "error" in lines[0], result.stderr
    assert "Traceback" not in result.stderr


def test_study_out_is_a_file(tmp_path):
    target = tmp_path / "file"
    target.write_text("mine")
    result = viscera("study", "consistency", "--quick", "--out", str(target))
    assert result.returncode == 2 and "Traceback" not in result.stderr
    assert target.read_text() == "mine"  # nothing the user gave is lost


def test_bench_step_prints_json(tmp_path):
    out = tmp_path / "bench.json"
    result = viscera("bench", "step", "--sizes", "3", "--repeats", "2", "--seconds", "0.02", "--json", str(out))
    assert result.returncode == 0, result.stderr
    figures = json.loads(result.stdout)
    row = figures["results"][0]
    assert row["n_springs"] > 0 and row["springs_per_second"]["runs"] == 2
    assert row["springs_per_second"]["min"] <= row["springs_per_second"]["median"] <= row["springs_per_second"]["max"]
    assert json.loads(out.read_text()) == figures
