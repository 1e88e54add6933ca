# SPDX-License-Identifier: GPL-3.0-or-later
"""`viscera bench step` and `viscera bench refine`: inputs that crashed, hung or gave a silent wrong
answer end with exit code 2 and one line on stderr naming the flag; what a run measured is what it
reports."""

import json
import subprocess

import pytest
from helpers import unsanitized_only
from test_cli import viscera  # (python -m viscera in a subprocess, with a timeout)

import viscera as vs

TINY_REFINE = ["bench", "refine", "--n", "2", "--repeats", "1", "--growth", "0"]
TINY_INTEGRATORS = ["bench", "step", "--integrators", "--sizes", "2", "--repeats", "1"]


def refused(args, flag, *words):
    """Runs the command (a hang, as before the fixes, fails on the timeout) and checks exit code 2 and one
    stderr line that names the flag (and the words given)."""
    try:
        result = viscera(*args)
    except subprocess.TimeoutExpired:
        pytest.fail(f"{' '.join(args)} did not end")
    assert result.returncode == 2, result.stderr[-2000:]
    lines = [line for line in result.stderr.splitlines() if line.strip()]
    assert len(lines) == 1 and "error" in lines[0], result.stderr[-2000:]
    assert "Traceback" not in result.stderr
    assert flag in lines[0], lines[0]
    for word in words:
        assert word in lines[0], lines[0]
    return lines[0]


# --- bench refine --step: every insertion refused (a traceback: IndexError on 0 samples, exit 1)

@pytest.mark.parametrize("args", [
    [*TINY_REFINE, "--samples", "10", "--step", "1e-6"],
    [*TINY_REFINE, "--samples", "10", "--step", "1e-9"],
    [*TINY_REFINE, "--samples", "10", "--step", "1e-300"],
    ["bench", "refine", "--repeats", "1", "--growth", "0", "--samples", "10", "--step", "1e-5"],  # the default n
])
def test_refine_step_too_small_for_the_walk_is_refused_up_front(args):
    line = refused(args, "--step", "--samples", "minimum edge length")
    assert "at least" in line  # the step that would do


def test_refine_run_without_a_sample_is_refused():
    # above the up-front bound, but the walk (seed 1) still stays in reach of its start vertex
    refused([*TINY_REFINE, "--samples", "10", "--step", "3e-5"], "--step", "no sample")


def test_refine_up_front_bound_is_the_live_meshs_minimum_edge_length():
    from viscera.bench_refine import _min_edge_length

    mesh = vs.box(2)
    model = vs.make_model(mesh, fixed=lambda x: x[:, 2] < 1e-9)
    assert _min_edge_length(mesh.vertices) == pytest.approx(vs.Multiresolution(model).min_edge_length, rel=1e-12)


def test_refine_reports_the_samples_it_collected(tmp_path):
    # before: 4 samples measured, "samples_per_run": 100 reported
    out = tmp_path / "r.json"
    result = viscera(*TINY_REFINE, "--samples", "100", "--step", "1e-5", "--json", str(out))
    assert result.returncode == 0, result.stderr[-2000:]
    figures = json.loads(result.stdout)
    assert json.loads(out.read_text()) == figures
    count = figures["samples_per_run"]
    assert figures["samples_requested"] == 100 and figures["samples_by_run"] == [count]
    assert 0 < count < 100  # most points of this walk are refused (near its start vertex)
    assert f"{count} of 100 samples" in result.stderr
    # a walk that leaves its start at once: every run's own count, the fewest as samples_per_run
    result = viscera("bench", "refine", "--n", "3", "--repeats", "2", "--growth", "0", "--samples", "20")
    assert result.returncode == 0, result.stderr[-2000:]
    figures = json.loads(result.stdout)
    assert figures["samples_requested"] == 20 and len(figures["samples_by_run"]) == 2
    assert figures["samples_per_run"] == min(figures["samples_by_run"]) and 0 < figures["samples_per_run"] <= 20


# --- bench step --integrators --dt-scale: absurd step counts (a hang; or no step at all, reported as exact)

@pytest.mark.parametrize("scale", ["1e-6", "1e-300"])
def test_integrators_with_too_many_steps_are_refused(scale):
    refused([*TINY_INTEGRATORS, "--dt-scale", scale], "--dt-scale", "1e7", "between")


def test_integrators_with_a_step_longer_than_the_run_are_refused():
    # before: dt 1.09 s for the 0.2 s simulated, no step taken, "max_error_m": 0.0, "diverged": false
    refused([*TINY_INTEGRATORS, "--dt-scale", "1000"], "--dt-scale", "fewer than 10", "between")


@unsanitized_only("the arguments' logic, in Python; 6-11 s under ASan")
def test_integrators_whose_reference_would_take_too_many_steps_are_refused():
    # box20 under paloc_literal: its reference run (a quarter of symplectic Euler's 5.7e-8 s) 1.4e7 steps
    refused(["bench", "step", "--integrators", "--sizes", "20", "--repeats", "1"], "--sizes 20", "1e7")


def test_integrators_help_states_the_step_bounds():
    result = viscera("bench", "step", "--help")
    assert result.returncode == 0
    text = " ".join(result.stdout.split())
    assert "between 10 and 1e7 steps" in text


@unsanitized_only("the arguments' logic, in Python; 6-11 s under ASan")
def test_integrators_report_their_steps():
    result = viscera(*TINY_INTEGRATORS, "--dt-scale", "2")
    assert result.returncode == 0, result.stderr[-2000:]
    figures = json.loads(result.stdout)
    assert figures["dt_scale"] == 2.0 and figures["duration_s"] == 0.2
    for row in figures["results"]:
        assert row["steps"] == round(0.2 / row["dt_s"]) >= 10


# --- options the chosen benchmark ignored

@pytest.mark.parametrize("args, flag", [
    ([*TINY_INTEGRATORS, "--seconds", "1"], "--seconds"),
    ([*TINY_INTEGRATORS, "--orders", "shuffled"], "--orders"),
    (["bench", "step", "--sizes", "2", "--repeats", "1", "--seconds", "0.01", "--dt-scale", "2"], "--dt-scale"),
])
def test_options_that_do_not_apply_are_refused(args, flag):
    refused(args, flag, "--integrators")
