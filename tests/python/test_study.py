# SPDX-License-Identifier: GPL-3.0-or-later
"""Tests of the consistency study: its analysis on synthetic signals, and the command end to end."""

from __future__ import annotations

import json
import math
import subprocess
import sys

import numpy as np
import pytest

from viscera.study import analysis, consistency
from helpers import SANITIZED, unsanitized_only


def damped_sine(f=12.0, zeta=0.1, amplitude=1.5e-3, duration=1.0, dt=5e-4):
    """A released-from-rest damped oscillation y(t) [m] of frequency f [Hz] and damping ratio zeta."""
    t = np.arange(0.0, duration, dt)
    wd = 2 * np.pi * f
    s = zeta * wd / math.sqrt(1 - zeta**2)  # decay rate of a mode with damped frequency f
    phase = math.atan2(-s, wd)              # zero velocity at t = 0
    return t, amplitude / math.cos(phase) * np.exp(-s * t) * np.cos(wd * t + phase)


# --- analysis on synthetic signals -------------------------------------------------------------

@pytest.mark.parametrize("f,zeta", [(12.0, 0.1), (7.5, 0.02), (30.0, 0.3)])
def test_frequency_and_decrement_of_a_damped_sine(f, zeta):
    t, y = damped_sine(f, zeta)
    freq, fit = analysis.frequency(t, y)
    assert freq.reason is None and freq.value == pytest.approx(f, rel=1e-3)
    delta = 2 * math.pi * zeta / math.sqrt(1 - zeta**2)
    decrement = analysis.log_decrement(fit)
    assert decrement.value == pytest.approx(delta, rel=1e-3)
    assert analysis.damping_ratio(decrement.value) == pytest.approx(zeta, rel=1e-3)
    assert analysis.log_decrement_peaks(t, y, freq.value).value == pytest.approx(delta, rel=2e-2)
    assert analysis.log_decrement_peaks(t, y).value == pytest.approx(delta, rel=2e-2)


def test_two_modes_the_dominant_one_is_reported():
    # a bounce (20 Hz, strongly damped, large) over a slow rocking (8.6 Hz, weakly damped, small)
    t, bounce = damped_sine(20.0, 0.2, 1.0e-3)
    _, rock = damped_sine(8.6, 0.02, 0.15e-3)
    freq, fit = analysis.frequency(t, bounce + rock)
    assert freq.value == pytest.approx(20.0, rel=1e-2)
    assert fit.other_frequency == pytest.approx(8.6, rel=1e-2)
    delta = 2 * math.pi * 0.2 / math.sqrt(1 - 0.2**2)
    assert analysis.log_decrement(fit).value == pytest.approx(delta, rel=2e-2)


def test_fit_survives_a_higher_mode_and_noise():
    t, y = damped_sine(10.0, 0.1)
    rng = np.random.default_rng(1)
    y = y + 2e-4 * np.exp(-20 * t) * np.sin(2 * np.pi * 73 * t) + 1e-6 * rng.standard_normal(t.size)
    freq, _ = analysis.frequency(t, y)
    assert freq.value == pytest.approx(10.0, rel=1e-2)


def test_fft_peak_is_near_the_frequency():
    t, y = damped_sine(12.0, 0.05)
    assert analysis.fft_peak_frequency(t, y) == pytest.approx(12.0, abs=0.5)


def test_first_overshoot_is_the_first_trough():
    f, zeta, a = 12.0, 0.1, 1.5e-3
    t, y = damped_sine(f, zeta, a)
    overshoot = analysis.first_overshoot(t, y)
    # released from rest: the first trough, half a period on, is a exp(-pi zeta / sqrt(1 - zeta^2))
    assert overshoot.value == pytest.approx(a * math.exp(-math.pi * zeta / math.sqrt(1 - zeta**2)), rel=1e-3)
    # a deeper trough later on (beats, a knock) is not the first overshoot
    knocked = y - np.where((t > 0.5) & (t < 0.52), 2 * a, 0.0)
    assert analysis.first_overshoot(t, knocked).value == pytest.approx(overshoot.value)
    # a higher-mode wiggle (smaller than the band) around the crossings is not the overshoot
    wiggly = y + 0.015 * a * np.sin(2 * np.pi * 150 * t)
    assert analysis.first_overshoot(t, wiggly).value == pytest.approx(overshoot.value, rel=0.03)


def test_undamped_sine_has_zero_decrement():
    t, y = damped_sine(9.0, 0.0)
    decrement = analysis.log_decrement(analysis.frequency(t, y)[1])
    assert abs(decrement.value) < 1e-3
    assert abs(analysis.log_decrement_peaks(t, y).value) < 1e-3


def test_a_single_slow_crossing_is_not_an_oscillation():
    t = np.arange(0.0, 1.0, 5e-4)
    y = 1.5e-3 * (1.0 - 40 * t) * np.exp(-40 * t)  # critically damped: one shallow undershoot
    freq, fit = analysis.frequency(t, y)
    assert freq.value is None and fit is None and freq.reason
    assert analysis.first_overshoot(t, y).value == pytest.approx(1.5e-3 * math.exp(-2), rel=1e-3)


def test_over_damped_exponential_is_null_with_a_reason():
    t = np.arange(0.0, 1.0, 5e-4)
    y = 1.5e-3 * (1.2 * np.exp(-3 * t) - 0.2 * np.exp(-18 * t))  # no zero crossing
    freq, fit = analysis.frequency(t, y)
    overshoot = analysis.first_overshoot(t, y)
    decrement = analysis.log_decrement(fit, freq.reason)
    peaks = analysis.log_decrement_peaks(t, y)
    assert freq.value is None and "over-damped" in freq.reason and fit is None
    assert overshoot.value is None and "over-damped" in overshoot.reason
    assert decrement.value is None and "over-damped" in decrement.reason
    assert peaks.value is None and "over-damped" in peaks.reason
    assert analysis.damping_ratio(None) is None


def test_lobes_ignore_wiggles_inside_the_band():
    t = np.linspace(0.0, 1.0, 1001)
    y = 1.0 - 1.5 * t + 0.01 * np.sin(2 * np.pi * 200 * t)  # crosses once, wiggles of 1% (band is 2%)
    parts = analysis.lobes(t, y)
    assert len(parts) == 2
    assert y[parts[1][0]] < 0 <= y[parts[1][0] - 1]


def test_lateral_drift():
    track = np.array([[0.05, 0.05, 0.1], [0.053, 0.054, 0.09], [0.05, 0.049, 0.095]])
    assert analysis.lateral_drift(track, [0.05, 0.05, 0.1]) == pytest.approx(5e-3)
    with pytest.raises(ValueError):
        analysis.lateral_drift(np.array([[np.nan, 0.0, 0.0]]), [0, 0, 0])


def test_spread():
    value, n = analysis.spread([1.0, None, 2.0, 3.0])
    assert n == 3 and value.value == pytest.approx(1.0) and value.reason is None
    value, n = analysis.spread([None, 4.0])
    assert n == 1 and value.value is None and "two" in value.reason


def test_non_finite_signal_is_an_error():
    t, y = damped_sine()
    y[10] = np.nan
    with pytest.raises(ValueError):
        analysis.frequency(t, y)


# --- the command end to end --------------------------------------------------------------------

QUANTITIES = {"frequency_hz": "frequency_reason", "amplitude_m": "amplitude_reason",
              "log_decrement": "log_decrement_reason", "damping_ratio": "damping_ratio_reason",
              "log_decrement_peaks": "log_decrement_peaks_reason"}


def _finite_or_reasoned(entry, key, reason_key):
    value = entry[key]
    if value is None:
        return isinstance(entry[reason_key], str) and entry[reason_key]
    return isinstance(value, (int, float)) and math.isfinite(value) and entry[reason_key] is None


@pytest.fixture(scope="module")
def small_study(tmp_path_factory):
    """A shrunk study: two meshes, three rule pairs, 0.3 s (a minute under a sanitizer, whose C++ the
    sanitized unit tests run: left to the unsanitized suite)."""
    if SANITIZED:
        pytest.skip("the whole study run is left to the unsanitized suite (make test)")
    from viscera.cli import main

    out = tmp_path_factory.mktemp("study")
    extra = out / "copy.json"
    code = main(["study", "consistency", "--out", str(out), "--json", str(extra),
                 "--meshes", "box2,combined2|4", "--duration", "0.3",
                 "--rules", "van_gelder:paloc,constant:none,van_gelder:paloc_literal,isotropic_fit:kelvin_voigt:0.45"])
    assert code == 0
    return out, json.loads((out / "consistency.json").read_text()), json.loads(extra.read_text())


def test_study_json_schema(small_study):
    out, result, copy = small_study
    assert copy == result
    runs = result["runs"]
    assert len(runs) == 2 * 4
    assert {(r["stiffness"], r["damping"], r["poisson_ratio"]) for r in runs} == {
        ("van_gelder", "paloc", 0.25), ("constant", "none", 0.25), ("van_gelder", "paloc_literal", 0.25),
        ("isotropic_fit", "kelvin_voigt", 0.45)}
    for r in runs:
        for key in ("stiffness", "damping", "mesh", "frequency_hz", "amplitude_m", "sag_m", "log_decrement",
                    "lateral_m", "static_lateral_m", "integrator", "dt_s", "n_vertices", "n_springs", "wall_s"):
            assert key in r, key
        for key, reason in QUANTITIES.items():
            assert _finite_or_reasoned(r, key, reason), (r["mesh"], r["damping"], key, r[key], r[reason])
        for key in ("sag_m", "lateral_m", "static_lateral_m", "dt_s", "wall_s"):
            assert math.isfinite(r[key]) and r[key] >= 0
        assert 0 < r["sag_m"] < 0.02  # metres: about a millimetre for this block
        assert r["dt_s"] > 0
        assert 0.2 < r["sag_fem_ratio"] < 5.0  # (constant k: 2.1 on box2)
    assert len(result["spread"]) == 4
    for s in result["spread"]:
        for key in ("frequency", "amplitude", "sag"):
            assert _finite_or_reasoned(s, key, f"{key}_reason")
            assert isinstance(s["n_meshes"][key], int)
        assert s["n_meshes"]["sag"] == 2
    assert "fem" in result and result["fem"]["poisson"] == [0.25, 0.45]
    # the FEM comparison has each tet-based rule of the study at both Poisson ratios, on both meshes
    assert {(c["mesh"], c["stiffness"], c["poisson"]) for c in result["fem"]["comparisons"]} == {
        (m, k, nu) for m in ("box2", "combined2|4") for k in ("van_gelder", "isotropic_fit") for nu in (0.25, 0.45)}
    for c in result["fem"]["comparisons"]:  # the linear response beside the sag under gravity
        assert c["linear_ratio"] == pytest.approx(c["linear_sag_m"] / c["fem_sag_m"])
        assert 0.5 < c["linear_sag_m"] / c["mss_sag_m"] < 2.0
    for g in result["fem"]["sag_spread"]:  # no mesh here is at n >= 4
        assert g["n_meshes"] == 2 and g["n_meshes_n4"] == 0 and g["spread_n4"] is None
    assert result["fem"]["liver"]["reason"]  # none given
    for name in ("consistency.md", "fig1_block.png", "fig2_stiffness.png", "fig3_damping.png"):
        assert (out / name).stat().st_size > 0


def test_study_physics(small_study):
    _, result, _ = small_study
    by = {(r["stiffness"], r["damping"], r["mesh"]): r for r in result["runs"]}
    # the damped block oscillates at some Hz and its overshoot is below the initial offset (the sag)
    r = by[("van_gelder", "paloc", "box2")]
    assert 2.0 < r["frequency_hz"] < 60.0
    assert 0 < r["amplitude_m"] < r["sag_m"]
    assert r["damping_ratio"] > 0
    # the literal eq. 3 over-damps: no frequency, no overshoot, an implicit integrator
    for mesh in ("box2", "combined2|4"):
        lit = by[("van_gelder", "paloc_literal", mesh)]
        assert lit["frequency_hz"] is None and "over-damped" in lit["frequency_reason"]
        assert lit["integrator"] == consistency.IMPLICIT_DAMPING  # damping limits the explicit step
    # the sag does not depend on damping
    assert by[("van_gelder", "paloc", "box2")]["sag_m"] == pytest.approx(
        by[("van_gelder", "paloc_literal", "box2")]["sag_m"])
    # the undamped run does not decay
    assert abs(by[("constant", "none", "box2")]["damping_ratio"]) < 0.02
    # isotropic_fit sags nearly as the FEM on the same mesh at nu = 0.45 too (measured on these n = 2
    # meshes: 0.984 and 0.939; within 3 % from n = 4 on, see test_stiffness_rules.py)
    for mesh in ("box2", "combined2|4"):
        assert by[("isotropic_fit", "kelvin_voigt", mesh)]["sag_fem_ratio"] == pytest.approx(1.0, abs=0.08)


@pytest.mark.parametrize("option,value", [("--meshes", "box2,sphere3"), ("--meshes", "combined2|5"),
                                          ("--rules", "van_gelder:sticky"), ("--rules", "springy:paloc"),
                                          ("--rules", "van_gelder:paloc:0.6"), ("--rules", "constant:paloc:0.3"),
                                          ("--rules", "van_gelder:paloc:soft"), ("--liver", "/nonexistent.obj"),
                                          ("--duration", "-1")])
def test_bad_names_exit_2_with_one_line(tmp_path, option, value):
    proc = subprocess.run([sys.executable, "-m", "viscera", "study", "consistency", "--out", str(tmp_path),
                           "--meshes", "box2", option, value], capture_output=True, text=True, timeout=120)
    assert proc.returncode == 2
    lines = proc.stderr.strip().splitlines()
    assert len(lines) == 1 and lines[0].startswith("viscera: error:"), proc.stderr


def test_combined_meshes_build_at_every_size():
    # at the block's size the lattice of combined8|16 rounds into nearly flat tets, which the live mesh
    # refuses; it is then triangulated at integer coordinates and scaled
    from viscera.study import online

    mesh = online.delaunay_combined(8, 0.1)
    vertices, tets = np.asarray(mesh.vertices), np.asarray(mesh.tets)
    import viscera as vs

    assert len(vertices) == len(vs.box(8).vertices) + len(online.fine_points(8, 0.1))  # box8's and the fine half's
    e1, e2, e3 = (vertices[tets[:, c]] - vertices[tets[:, 0]] for c in (1, 2, 3))
    volumes = np.einsum("ij,ij->i", e1, np.cross(e2, e3)) / 6.0
    assert volumes.min() > 1e-6 * volumes.max() and volumes.sum() == pytest.approx(1e-3, rel=1e-12)


def test_top_centre_must_exist():
    block = consistency.Block()
    vertices = np.array([[0.0, 0.0, 0.0], [0.05, 0.05, 0.1 + 1e-6]])
    with pytest.raises(ValueError):
        consistency.top_centre_index(vertices, block)
    assert consistency.top_centre_index(np.array([[0, 0, 0], [0.05, 0.05, 0.1]]), block) == 1


@unsanitized_only("a whole study run (40 s under a sanitizer) is left to the unsanitized suite (make test)")
def test_online_mesh_records_its_changes(tmp_path):
    out = tmp_path / "online"
    run = subprocess.run([sys.executable, "-m", "viscera", "study", "consistency", "--out", str(out),
                          "--meshes", "box2,online2|4", "--duration", "1.0", "--rules", "van_gelder:paloc"],
                         capture_output=True, text=True, timeout=600)
    assert run.returncode == 0, run.stderr
    result = json.loads((out / "consistency.json").read_text())
    online = [r for r in result["runs"] if r["mesh"] == "online2|4"]
    assert sorted(r["transfer"] for r in online) == ["interpolate", "relax"]
    changes = result["online_changes"]
    assert [c["kind"] for c in changes if c["transfer"] == "relax"] == ["refine", "coarsen"]
    for c in changes:
        assert set(c) >= {"time", "inserted", "removed", "energy_jump_rel", "momentum_jump_rel"}
        assert math.isfinite(c["energy_jump_rel"]) and math.isfinite(c["momentum_jump_rel"])
        # no state of the new mesh has less energy than its static equilibrium: the floor bounds the jump
        assert 0.0 <= c["energy_jump_floor_rel"] <= c["energy_jump_rel"] + 1e-6
        assert math.isfinite(c["static_energy_change_rel"])
        # both transfers keep the old vertices' state: the held floor bounds an insertion's jump
        if c["kind"] == "refine":
            assert 0.0 <= c["held_energy_jump_floor_rel"] <= c["energy_jump_rel"] + 1e-6
        else:
            assert c["held_energy_jump_floor_rel"] is None
    refine = [c for c in changes if c["kind"] == "refine"]
    assert all(c["inserted"] == 121 and c["removed"] == 0 for c in refine)  # the fine half's grid points
    coarsen = [c for c in changes if c["kind"] == "coarsen"]
    assert all(c["removed"] == 121 for c in coarsen)
    # relaxing the new vertices (refined at 0.03 s, mid-swing) leaves less energy than interpolating them
    jump = {c["transfer"]: c["energy_jump_rel"] for c in refine}
    assert jump["relax"] < jump["interpolate"]
    assert {o["transfer"] for o in result["online"]} == {"relax", "interpolate"}
    assert "Online changes" in (out / "consistency.md").read_text()
