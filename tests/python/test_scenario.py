# SPDX-License-Identifier: GPL-3.0-or-later
"""The organ scenario: `viscera scenario organ`, its outputs and its Python use (small and short here)."""

import json
import subprocess
import sys

import numpy as np
import pytest

import viscera as vs
import viscera.io
from viscera.scenario import organ
from helpers import unsanitized_only

SMALL = ["--seconds", "0.5", "--h-coarse", "0.05", "--h-min", "0.02", "--quiet"]

# whole scenario runs in subprocesses: under a sanitizer (make test-asan sets VISCERA_SANITIZED) they
# take minutes of the CI's budget, and the C++ they run is what the sanitized C++ tests run
end_to_end = unsanitized_only("whole scenario runs are left to the unsanitized suite (make test)")


def viscera(*args):
    return subprocess.run([sys.executable, "-m", "viscera", *args], capture_output=True, text=True, timeout=600)


def test_the_generated_organ_is_liver_sized_and_closed():
    vertices, faces = organ.organ_surface()
    extent = vertices.max(axis=0) - vertices.min(axis=0)
    assert extent == pytest.approx([0.20, 0.15, 0.10], rel=0.1)
    assert vs.check_surface(vertices, faces) == []


def test_the_trajectory_touches_indents_slides_and_leaves():
    vertices, faces = organ.organ_surface()
    options = organ.ScenarioOptions(seconds=2.0)
    path, contact = organ.trajectory(vertices, faces, options)
    top = organ.surface_height(vertices, faces, contact[0], contact[1])
    assert path.at(0.0).position[2] == pytest.approx(top + 0.03)
    assert path.at(0.4).position[2] == pytest.approx(top)                 # touching at 20 %
    assert path.at(0.8).position[2] == pytest.approx(top - 0.015)         # deepest at 40 %
    assert path.at(1.4).position[0] - path.at(0.8).position[0] == pytest.approx(0.04)  # slid by 70 %
    assert path.at(2.0).position[2] > path.at(1.7).position[2]            # away


def test_inverted_tets_counts_the_folded_ones():
    model = vs.make_model(vs.box(2), fixed=lambda x: x[:, 2] < 1e-9)
    state = vs.State(model)
    assert organ.inverted_tets(model, state) == 0
    tets = np.array(model.tets)
    x = np.array(state.positions)
    t = tets[0]
    # the first corner through the opposite face: its reflection in that face's plane
    a, b, c = x[t[1]], x[t[2]], x[t[3]]
    n = np.cross(b - a, c - a)
    n /= np.linalg.norm(n)
    x[t[0]] -= 2 * np.dot(x[t[0]] - a, n) * n
    state.positions = x
    folded = sum(t[0] in tet for tet in tets)  # every tet at that corner is touched; tet 0 is inverted
    assert 1 <= organ.inverted_tets(model, state) <= folded
    p = x[tets[0]]
    assert np.dot(np.cross(p[2] - p[0], p[3] - p[0]), p[1] - p[0]) < 0


@end_to_end
def test_compare_writes_every_output_and_the_models_share_their_reference_vertices(tmp_path):
    run = viscera("scenario", "organ", "--compare", *SMALL, "--out", str(tmp_path), "--json", str(tmp_path / "c.json"))
    assert run.returncode == 0, run.stderr
    comparison = json.loads((tmp_path / "compare.json").read_text())
    assert json.loads((tmp_path / "c.json").read_text()) == comparison
    for kind in ("low", "multires"):
        c = comparison[kind]
        assert set(c) >= {"iteration_rate_ratio", "realtime_ratio", "force_rms_error_rel", "displacement_error_rel"}
        assert np.isfinite(c["force_rms_error_rel"]) and np.isfinite(c["displacement_error_rel"])
    assert set(comparison["high"]) >= {"iteration_rate_hz", "realtime_ratio"}
    assert (tmp_path / "forces.png").stat().st_size > 0
    summaries = {}
    for kind in organ.MODELS:
        folder = tmp_path / kind
        s = json.loads((folder / "summary.json").read_text())
        summaries[kind] = s
        assert s["model"] == kind and s["iterations"] > 0
        assert s["inverted_tets_max"] >= 0
        assert set(s["phase_ms"]) == {"collision", "refinement", "relaxation"}
        forces = np.array(s["force_N"])
        assert forces.shape[1] == 4 and np.all(np.diff(forces[:, 0]) > 0)
        assert np.min(np.diff(forces[:, 0])) >= 1e-3 - 1e-12  # at most 1 kHz
        assert forces[:, 3].max() > 0  # the tissue pushed the tool up
        for frame in ("approach", "deepest", "slide"):
            assert (folder / f"frame_{frame}.png").stat().st_size > 0
            assert vs.io.read_mesh(folder / f"frame_{frame}.vtu").tets.shape[0] > 0
        assert (folder / "phases.png").stat().st_size > 0
    # the same coarse mesh: low's vertex count is multires' least and high's the most
    assert summaries["low"]["vertices"]["min"] == summaries["multires"]["vertices"]["min"]
    assert summaries["multires"]["vertices"]["max"] > summaries["low"]["vertices"]["max"]
    assert summaries["high"]["vertices"]["min"] > summaries["multires"]["vertices"]["max"]
    assert summaries["multires"]["phase_ms"]["refinement"]["p99"] > 0
    assert summaries["low"]["phase_ms"]["refinement"]["p99"] == 0
    # the model's lock held by the refinement: part of its time, and none without one
    locked, refinement = summaries["multires"]["locked_ms"], summaries["multires"]["phase_ms"]["refinement"]
    assert 0 < locked["max"] and locked["p99"] <= min(locked["max"], refinement["p99"])
    assert locked["median"] <= refinement["median"]
    assert summaries["low"]["locked_ms"]["max"] == 0


@pytest.mark.parametrize("args, message", [
    (["--out", "X"], "either --model"),
    (["--model", "low", "--compare", "--out", "X"], "either --model"),
    (["--model", "medium", "--out", "X"], "invalid choice"),
    (["--model", "low", "--mesh", "/no/such.obj", "--out", "X"], "no such file"),
    (["--model", "low", "--h-min", "0.05", "--h-coarse", "0.02", "--out", "X"], "--h-min (0.05 m) must be below --h-coarse"),
    (["--model", "low", "--seconds", "nan", "--out", "X"], "seconds"),
    (["--model", "low", "--h-min", "0.02,0.01", "--out", "X"], "need --compare"),
    (["--compare", "--h-min", "0.02,0.02", "--out", "X"], "repeated"),
    (["--compare", "--h-min", "0.02,0.06", "--out", "X"], "--h-min (0.06 m)"),
    (["--model", "low", "--stiffness", "hooke", "--out", "X"], "unknown stiffness rule"),
    (["--model", "low", "--stiffness", "isotropic_fit:0.6", "--out", "X"], "Poisson ratio"),
    (["--model", "low", "--damping", "viscous", "--out", "X"], "invalid choice"),
    (["--model", "low", "--integrator", "leapfrog", "--out", "X"], "invalid choice"),
    (["--model", "low", "--rounding", "-0.001", "--out", "X"], "--rounding"),
    (["--model", "low", "--rounding", "0.06", "--out", "X"], "--rounding"),
    (["--model", "low", "--tip-width", "0.01", "--rounding", "0.006", "--out", "X"], "--rounding must be in [0, min(--tip-width"),
    (["--model", "low", "--rounding", "0.012", "--out", "X"], "= [0, 0.01] m"),  # the 20 mm tip's half length
    (["--model", "low", "--tip-width", "0", "--out", "X"], "--tip-width"),
    (["--model", "low", "--tip-width", "0.2", "--out", "X"], "--tip-width"),
    (["--model", "low", "--mass-damping", "-1", "--out", "X"], "--mass-damping"),
    (["--model", "low", "--slope", "0", "--out", "X"], "--slope"),
    (["--model", "low", "--mass-damping", "nan", "--out", "X"], "--mass-damping"),
    (["--model", "low", "--ring-sweeps", "-1", "--out", "X"], "--ring-sweeps"),
    # high would refine the organ to 1e13 tets (it ran on, its memory growing)
    (["--model", "high", "--h-min", "1e-5", "--seconds", "0.01", "--out", "X"], "--h-min 1e-05 m would refine the body"),
    (["--model", "low", "--seconds", "0.01", "--out", "X", "--json", "X"], "--json"),  # the JSON would be lost after the run
    # any value of a trade-off list (only the first was checked: the run reached 1e-5 m and grew on)
    (["--compare", "--h-min", "0.02,1e-5", "--seconds", "0.01", "--out", "X"], "--h-min 1e-05 m would refine the body"),
    # --json onto a file the run writes (the frame became JSON, which ParaView then could not read)
    (["--model", "low", "--seconds", "0.01", "--out", "X", "--json", "X/low/frame_deepest.vtu"], "which the command writes itself"),
    (["--compare", "--seconds", "0.01", "--out", "X", "--json", "X/compare.json"], "which the command writes itself"),
    # options of a --mesh without one (ignored, then recorded in the summary as if applied)
    (["--model", "low", "--seconds", "0.01", "--scale", "2", "--out", "X"], "--scale applies to a --mesh"),
    (["--model", "low", "--seconds", "0.01", "--allow-self-intersections", "--out", "X"], "--allow-self-intersections applies"),
])
def test_mistakes_exit_2_with_one_line(tmp_path, args, message):
    args = [a.replace("X", str(tmp_path / "o")) if a == "X" or a.startswith("X/") else a for a in args]
    run = viscera("scenario", "organ", *args)
    assert run.returncode == 2
    assert message in run.stderr and len(run.stderr.strip().splitlines()) == 1


def test_a_surface_in_other_units_says_which_file_and_scale(tmp_path):
    from viscera import shapes

    vertices, faces = shapes.box_surface(10.0, 1)  # 10 m: a surface in millimetres, say, without --scale
    surface = tmp_path / "big.obj"
    surface.write_text("".join(f"v {x} {y} {z}\n" for x, y, z in vertices) + "".join(f"f {a + 1} {b + 1} {c + 1}\n" for a, b, c in faces))
    run = viscera("scenario", "organ", "--model", "low", "--seconds", "0.01", "--mesh", str(surface), "--out", str(tmp_path / "o"))
    assert run.returncode == 2 and len(run.stderr.strip().splitlines()) == 1, run.stderr
    assert "big.obj (scaled by 1) at --h-coarse 0.025 m" in run.stderr


def test_a_body_too_small_for_the_probes_slide_says_so(tmp_path):
    from viscera import shapes

    vertices, faces = shapes.box_surface(0.01, 1)  # a 1 cm cube: "no point over (-0.015, 0.005) m", off the body
    surface = tmp_path / "small.obj"
    surface.write_text("".join(f"v {x} {y} {z}\n" for x, y, z in vertices) + "".join(f"f {a + 1} {b + 1} {c + 1}\n" for a, b, c in faces))
    run = viscera("scenario", "organ", "--model", "low", "--seconds", "0.01", "--mesh", str(surface), "--out", str(tmp_path / "o"))
    assert run.returncode == 2 and len(run.stderr.strip().splitlines()) == 1, run.stderr
    assert "the body is 0.01 m long in x, and the probe slides 0.04 m" in run.stderr


@end_to_end
def test_a_surface_file_works_too(tmp_path):
    liver = __import__("pathlib").Path(__file__).resolve().parents[2].parent / "shared/data/meshes/liver.obj"
    if not liver.exists():
        pytest.skip(f"no {liver}: the shared data folder is missing")
    short = ["--seconds", "0.2", "--h-coarse", "0.05", "--h-min", "0.02", "--quiet"]
    run = viscera("scenario", "organ", "--model", "multires", "--mesh", str(liver), "--scale", "0.03", *short,
                  "--out", str(tmp_path))
    assert run.returncode == 0, run.stderr
    s = json.loads((tmp_path / "multires" / "summary.json").read_text())
    assert s["vertices"]["max"] > s["vertices"]["min"]


@end_to_end
def test_a_list_of_h_min_makes_the_tradeoff_curve(tmp_path):
    short = ["--seconds", "0.3", "--h-coarse", "0.05", "--quiet"]
    run = viscera("scenario", "organ", "--compare", *short, "--h-min", "0.03,0.02", "--out", str(tmp_path),
                  "--json", str(tmp_path / "t.json"))
    assert run.returncode == 0, run.stderr
    curve = json.loads((tmp_path / "tradeoff.json").read_text())
    assert json.loads((tmp_path / "t.json").read_text()) == curve
    assert (curve["stiffness"], curve["poisson"], curve["damping"]) == ("isotropic_fit", 0.25, "paloc")
    assert [row["h_min"] for row in curve["runs"]] == [0.03, 0.02]  # coarsest first
    assert (tmp_path / "tradeoff.png").stat().st_size > 0
    for row in curve["runs"]:
        folder = tmp_path / f"h_min_{1000 * row['h_min']:g}mm"
        comparison = json.loads((folder / "compare.json").read_text())
        assert {kind: row[kind] for kind in comparison} == comparison
        assert json.loads((folder / "multires" / "summary.json").read_text())["options"]["h_min"] == row["h_min"]
    # the finer h_min refines more, in high and at the tool
    coarse, fine = curve["runs"]
    assert fine["vertices"]["high"]["min"] > coarse["vertices"]["high"]["max"]
    assert fine["vertices"]["multires"]["max"] > coarse["vertices"]["multires"]["max"]
    # low runs once (out/low), and is compared with each row's high
    assert (tmp_path / "low" / "summary.json").exists() and not (tmp_path / "h_min_20mm" / "low").exists()
    assert coarse["low"]["iteration_rate_hz"] == fine["low"]["iteration_rate_hz"]
    assert coarse["low"]["force_rms_error_rel"] != fine["low"]["force_rms_error_rel"]


@end_to_end
def test_the_stiffness_and_damping_rules_given_reach_the_model(tmp_path):
    run = viscera("scenario", "organ", "--model", "low", "--seconds", "0.02", "--h-coarse", "0.05", "--h-min", "0.02",
                  "--quiet", "--stiffness", "van_gelder:0.3", "--damping", "kelvin_voigt", "--tip-width", "0.02",
                  "--integrator", "implicit_damping", "--mass-damping", "5", "--slope", "0.3", "--out", str(tmp_path))
    assert run.returncode == 0, run.stderr
    summary = json.loads((tmp_path / "low" / "summary.json").read_text())
    assert [summary["options"][k] for k in ("stiffness", "poisson", "damping")] == ["van_gelder", 0.3, "kelvin_voigt"]
    assert summary["options"]["mass_damping"] == 5.0
    assert summary["options"]["slope"] == 0.3
    damped = organ.Organ("low", organ.ScenarioOptions(seconds=0.3, h_coarse=0.05, h_min=0.02, mass_damping=5.0))
    assert damped.model.options.mass_damping == 5.0
    assert summary["options"]["integrator"] == "implicit_damping"
    assert summary["options"]["tip_width"] == 0.02
    # the same mesh under the default rules (isotropic_fit, paloc) has another stable step
    default = organ.Organ("low", organ.ScenarioOptions(seconds=0.3, h_coarse=0.05, h_min=0.02))
    assert summary["dt"]["min"] != pytest.approx(default.model.dt_damped, rel=1e-3)
    # the probe's tip is the default's width (the summary's options are what ran)
    tool = default.interaction.tool
    tip = tool.world_box(list(tool.box_names).index("tip"))
    assert list(tip.half_extents)[:2] == pytest.approx([organ.ScenarioOptions.tip_width / 2] * 2)  # across the tip


@end_to_end
def test_the_fibres_multires_run_at_its_undamped_step_does_not_diverge():
    # make demo's comparison under isotropic_fibres with --damping none --mass-damping 17: its multires
    # model diverged at 0.32 s (vertices at 1e8 m/s), since the stable step did not count the
    # inversion barrier, which stiffens a tet as it turns inside out (about 100 were, from 0.22 s)
    options = organ.ScenarioOptions(seconds=0.5, h_min=0.009, stiffness="isotropic_fibres", damping="none",
                                    mass_damping=17.0)
    summary = organ.run("multires", options, progress=False)
    assert summary["iterations"] > 0 and np.all(np.isfinite(summary["force_N"]))
    assert summary["dt"]["max"] < 0.000117  # (the step before the barrier was counted: low's 117 us)
