# SPDX-License-Identifier: GPL-3.0-or-later
"""The `viscera` command: user mistakes end with exit code 2 and one line on stderr."""

import json
import os
import subprocess
import sys

import pytest
from helpers import unsanitized_only


def viscera(*args):
    return subprocess.run([sys.executable, "-m", "viscera", *args], capture_output=True, text=True, timeout=120)


@pytest.mark.parametrize("args", [
    ["bench", "step", "--repeats", "0"],
    ["bench", "step", "--sizes", "4,x"],
    ["bench", "step", "--sizes", "0"],
    ["bench", "step", "--rules", "stiff"],
    ["bench", "step", "--rules", "isotropic_fit:0.6"],
    ["bench", "step", "--rules", "isotropic_fit:nan"],
    ["bench", "refine", "--stiffness", "van_gelder,isotropic_fit"],
    ["bench", "refine", "--samples", "5"],
    ["bench", "step", "--orders", "generated,random"],
    ["frobnicate"],
    ["study", "consistency"],  # --out missing
    ["study", "consistency", "--out", "/tmp/unused", "--rules", "isotropic_fibres:paloc"],  # no edge springs to damp
    ["scenario", "organ", "--model", "low", "--stiffness", "isotropic_fibres", "--seconds", "0.01", "--out",
     "/tmp/unused"],  # its default damping is paloc
])
def test_user_mistakes_exit_2_with_one_line(args):
    result = viscera(*args)
    assert result.returncode == 2, result.stderr
    lines = [line for line in result.stderr.splitlines() if line.strip()]
    assert len(lines) == 1 and "error" in lines[0], result.stderr
    assert "Traceback" not in result.stderr


def test_json_never_overwrites_an_input_or_an_output(tmp_path):
    mesh = tmp_path / "b.vtu"
    assert viscera("mesh", "box", "--n", "2", "--out", str(mesh)).returncode == 0
    kept = mesh.read_bytes()
    for args in (["mesh", "info", str(mesh), "--json", str(mesh)],
                 ["mesh", "convert", str(mesh), str(tmp_path / "c.vtu"), "--json", str(tmp_path / "c.vtu")]):
        result = viscera(*args)
        assert result.returncode == 2, result.stderr
        assert len(result.stderr.strip().splitlines()) == 1 and "--json" in result.stderr, result.stderr
    assert mesh.read_bytes() == kept and not (tmp_path / "c.vtu").exists()


def test_json_onto_a_hard_link_of_the_input_is_refused_and_a_failed_write_keeps_the_file(tmp_path):
    mesh = tmp_path / "b.vtu"
    assert viscera("mesh", "box", "--n", "2", "--out", str(mesh)).returncode == 0
    kept = mesh.read_bytes()
    link = tmp_path / "same.json"
    link.hardlink_to(mesh)  # (the JSON replaced the input mesh)
    result = viscera("mesh", "info", str(mesh), "--json", str(link))
    assert result.returncode == 2 and "is also the path given as file" in result.stderr, result.stderr
    assert mesh.read_bytes() == kept
    # the JSON is written beside and renamed over the old one, so one that cannot be written keeps it
    # (in place, a full disk left it cut off); a device is written to, never replaced
    from viscera.io import write_text
    old = tmp_path / "old.json"
    old.write_text('{"old": true}\n')
    with pytest.raises(TypeError):
        write_text(old, None)
    assert old.read_text() == '{"old": true}\n' and [p.name for p in tmp_path.iterdir() if p.name.startswith(".")] == []
    result = viscera("mesh", "info", str(mesh), "--json", "/dev/full")
    assert result.returncode == 2 and "/dev/full" in result.stderr and os.path.exists("/dev/full")
    assert not os.path.isfile("/dev/full")


def test_an_output_files_missing_folders_are_made(tmp_path):
    # `viscera bench step --json out/bench_step.json` (as the README writes it) was refused on a fresh
    # checkout: "no such folder out"; --out DIR made its folder, --json FILE did not
    mesh = tmp_path / "new" / "b.vtu"
    assert viscera("mesh", "box", "--n", "2", "--out", str(mesh)).returncode == 0 and mesh.exists()
    figures = tmp_path / "out" / "deeper" / "info.json"
    result = viscera("mesh", "info", str(mesh), "--json", str(figures))
    assert result.returncode == 0, result.stderr
    assert json.loads(figures.read_text())["tets"] == 172
    result = viscera("mesh", "info", str(mesh), "--json", str(mesh / "info.json"))  # under a file
    assert result.returncode == 2 and "is a file, not a folder" in result.stderr, result.stderr
    # a refused command makes none (they are made once every argument is good)
    for args in (["mesh", "box", "--out", str(tmp_path / "x" / "b.badext")],
                 ["mesh", "info", str(mesh), "--json", str(tmp_path / "y" / "i.json"), "--bogus"]):
        assert viscera(*args).returncode == 2
    assert not (tmp_path / "x").exists() and not (tmp_path / "y").exists()


def test_a_full_disk_and_a_newline_in_a_path_give_one_line(tmp_path):
    mesh = tmp_path / "b.vtu"
    assert viscera("mesh", "box", "--n", "2", "--out", str(mesh)).returncode == 0
    for args in (["mesh", "info", str(mesh), "--json", "/dev/full"],  # ENOSPC (it was a traceback)
                 ["mesh", "box", "--out", str(mesh / "no\nsuch" / "b.vtu")]):  # (under a file)
        result = viscera(*args)
        assert result.returncode == 2, result.stderr
        assert len(result.stderr.strip().splitlines()) == 1 and "Traceback" not in result.stderr, result.stderr


@pytest.mark.parametrize("content, message", [
    ("", "empty"),
    ("v 0 0 0\nv 1 0 0\nv 0 1 0\nv 0 0 1\nf 1 2 3 4\n", "triangles only"),
    ("v 0 0 0\nv 1 0 0\nv 0 1 0\nf 1 2 3\n", "not closed"),
])
def test_a_bad_liver_surface_is_refused_before_the_study_runs(tmp_path, content, message):
    surface = tmp_path / "s.obj"
    surface.write_text(content)
    out = tmp_path / "out"
    result = viscera("study", "consistency", "--meshes", "box2", "--duration", "0.05", "--rules", "van_gelder:paloc",
                     "--out", str(out), "--liver", str(surface))
    assert result.returncode == 2, result.stderr
    lines = result.stderr.strip().splitlines()
    assert len(lines) == 1 and message in lines[0] and "s.obj" in lines[0], result.stderr
    assert not out.exists()  # refused before any run (it failed after all of them, with a traceback)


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


def test_bench_refine_and_step_take_isotropic_fibres():
    result = viscera("bench", "refine", "--n", "3", "--samples", "20", "--repeats", "1", "--stiffness", "isotropic_fibres")
    assert result.returncode == 0, result.stderr
    assert json.loads(result.stdout)["stiffness"] == "isotropic_fibres"
    result = viscera("bench", "step", "--sizes", "3", "--repeats", "1", "--seconds", "0.02", "--rules",
                     "isotropic_fit,isotropic_fibres")
    assert result.returncode == 0, result.stderr
    assert {row["stiffness"] for row in json.loads(result.stdout)["results"]} == {"isotropic_fit", "isotropic_fibres"}


def test_bench_integrators_take_rules():
    result = viscera("bench", "step", "--integrators", "--sizes", "2", "--repeats", "1", "--rules",
                     "isotropic_fit:0.45,isotropic_fibres")
    assert result.returncode == 0, result.stderr
    rows = json.loads(result.stdout)["results"]
    # each rule with its damping rules, each with the three integrators
    assert sorted({(r["stiffness"], r["poisson_ratio"], r["damping"]) for r in rows}) == [
        ("isotropic_fibres", 0.25, "kelvin_voigt"), ("isotropic_fit", 0.45, "kelvin_voigt"), ("isotropic_fit", 0.45, "paloc")]
    assert len(rows) == 9 and all(not r["diverged"] and r["max_error_m"] < 1e-3 for r in rows)


def test_bench_refine_prints_json_for_a_rule():
    result = viscera("bench", "refine", "--n", "3", "--samples", "20", "--repeats", "1", "--stiffness", "isotropic_fit:0.45")
    assert result.returncode == 0, result.stderr
    figures = json.loads(result.stdout)
    assert (figures["stiffness"], figures["poisson_ratio"]) == ("isotropic_fit", 0.45)
    for operation in ("insert", "remove"):
        row = figures[operation]
        assert 0 < row["bare_median_us"] and 0 < row["median_us"] <= row["p99_us"]
        assert row["ratio"] == row["median_us"] / row["bare_median_us"]
        # its parts: the live mesh's and the model's update
        assert 0 < row["mesh_median_us"] and 0 < row["model_median_us"] <= row["model_p99_us"]
        # of the model's update, the locks a stepping thread waits for: in all, and the longest hold
        assert 0 < row["locked_median_us"] <= row["model_median_us"] and row["locked_median_us"] <= row["locked_p99_us"]
        assert 0 < row["longest_lock_median_us"] <= row["locked_median_us"]
        assert row["longest_lock_median_us"] <= row["longest_lock_p99_us"]
        assert row["mesh_ratio"] == row["mesh_median_us"] / row["bare_median_us"]
    # growing insertions without and with reserve
    growth = figures["growth"]
    assert growth["insertions"] == 500
    for case in ("no_reserve", "reserved"):
        g = growth[case]
        assert g["insertions"] == 500
        assert 0 < g["longest_lock_median_us"] <= g["longest_lock_max_us"] and g["first_longest_lock_us"] <= g["longest_lock_max_us"]
    assert growth["reserved"]["reserve_ms"] > 0 and "reserve_ms" not in growth["no_reserve"]
    assert "churn" not in figures  # (by default)
    result = viscera("bench", "refine", "--n", "3", "--samples", "20", "--repeats", "1", "--growth", "0", "--churn", "30")
    assert result.returncode == 0, result.stderr
    figures = json.loads(result.stdout)
    assert "growth" not in figures
    churn = figures["churn"]
    assert 0 < churn["pairs"] <= 30 and churn["step_us_fresh"] > 0 and churn["ratio"] == churn["step_us_after"] / churn["step_us_fresh"]


def test_bench_step_times_vertex_orders_side_by_side():
    result = viscera("bench", "step", "--sizes", "3", "--repeats", "2", "--seconds", "0.02",
                     "--orders", "generated,shuffled,renumbered")
    assert result.returncode == 0, result.stderr
    rows = json.loads(result.stdout)["results"]
    assert [r["order"] for r in rows] == ["generated", "shuffled", "renumbered"]
    assert len({(r["n_vertices"], r["n_springs"]) for r in rows}) == 1 and rows[0]["step_cost_ratio"] == 1.0


def test_bench_step_times_rules_side_by_side():
    result = viscera("bench", "step", "--sizes", "2", "--repeats", "2", "--seconds", "0.02",
                     "--rules", "van_gelder,isotropic_fit:0.45")
    assert result.returncode == 0, result.stderr
    rows = json.loads(result.stdout)["results"]
    assert [(r["stiffness"], r["poisson_ratio"]) for r in rows] == [("van_gelder", 0.25), ("isotropic_fit", 0.45)]
    assert rows[0]["step_cost_ratio"] == 1.0
    assert rows[1]["step_cost_ratio"] == rows[1]["step_us"]["median"] / rows[0]["step_us"]["median"]
    assert rows[0]["n_tets"] == rows[1]["n_tets"] > 0


# --- hardening (item 11): every mistake is caught before any work, with one line and exit code 2

@pytest.mark.parametrize("args", [
    ["mesh", "box", "--n", "2147483648", "--out", "{tmp}/b.vtu"],
    ["mesh", "box", "--n", "100000", "--out", "{tmp}/b.vtu"],
    ["mesh", "box", "--n", "-3", "--out", "{tmp}/b.vtu"],
    ["mesh", "box", "--side", "1e300", "--out", "{tmp}/b.vtu"],
    ["mesh", "box", "--side", "1e-300", "--out", "{tmp}/b.vtu"],
    ["mesh", "box", "--side", "nan", "--out", "{tmp}/b.vtu"],
    ["mesh", "combined", "--n", "3", "--out", "{tmp}/b.vtu"],
    ["mesh", "box", "--out", "{tmp}"],
    ["mesh", "box", "--out", "/dev/null/no/such/b.vtu"],  # (a missing folder is made; one under a file cannot be)
    ["mesh", "info", "{tmp}/missing.vtu"],
    ["mesh", "info", "{tmp}"],
    ["bench", "step", "--sizes", "2", "--seconds", "inf"],
    ["bench", "step", "--sizes", "2", "--seconds", "nan"],
    ["bench", "step", "--sizes", "2", "--seconds", "1e9"],
    ["bench", "step", "--sizes", "2", "--seconds", "-1"],
    ["bench", "step", "--sizes", "100000"],
    ["bench", "step", "--sizes", "2", "--repeats", "99999999999"],
    ["bench", "step", "--integrators", "--dt-scale", "inf"],
    ["bench", "step", "--sizes", "2", "--json", "{tmp}"],
    ["study", "consistency", "--quick", "--out", "{tmp}/s", "--json", "{tmp}"],
    ["study", "consistency", "--quick", "--out", "{tmp}/s", "--json", "/dev/null/no/such/c.json"],
    # --json onto a file the command writes into --out (the figure became JSON; or the JSON was lost)
    ["study", "consistency", "--quick", "--out", "{tmp}/s", "--json", "{tmp}/s/fig2_stiffness.png"],
    ["study", "consistency", "--quick", "--out", "{tmp}/s", "--json", "{tmp}/s/consistency.md"],
    ["mesh", "box", "--n", "2", "--out", "{tmp}/b.vtu", "--json", "/proc/viscera.json"],  # (root: os.access says yes)
    ["bench", "step", "--sizes", "2,2"],  # (timed twice)
    ["bench", "step", "--orders", "generated,generated"],
])
def test_mistakes_are_caught_up_front(args, tmp_path):
    # before, these ended in a traceback, ran for hours, or failed only after the whole study
    result = viscera(*[a.replace("{tmp}", str(tmp_path)) for a in args])
    assert result.returncode == 2, result.stderr[-2000:]
    lines = [line for line in result.stderr.splitlines() if line.strip()]
    assert len(lines) == 1 and "error" in lines[0], result.stderr[-2000:]
    assert not (tmp_path / "s").exists()  # the study did not start


def test_a_box_that_mesh_box_writes_is_one_that_mesh_info_reads(tmp_path):
    for side in ("1e-6", "1e3"):
        out = tmp_path / f"box{side}.vtu"
        assert viscera("mesh", "box", "--n", "2", "--side", side, "--out", str(out)).returncode == 0
        assert viscera("mesh", "info", str(out)).returncode == 0


def test_convert_onto_itself_keeps_the_file(tmp_path):
    path = tmp_path / "b.vtu"
    assert viscera("mesh", "box", "--n", "2", "--out", str(path)).returncode == 0
    before = path.read_bytes()
    result = viscera("mesh", "convert", str(path), str(path))
    assert result.returncode in (0, 2), result.stderr
    assert path.exists() and viscera("mesh", "info", str(path)).returncode == 0
    if result.returncode == 2:
        assert path.read_bytes() == before


@unsanitized_only("memory under a sanitizer's allocator is not the program's (and the run takes 40 s there)")
def test_mesh_info_memory_grows_slowly_with_the_mesh(tmp_path):
    # item 13: `viscera mesh info` on a 128^3 box needed 11 GB (about 470 bytes a tet, measured on box24
    # before the fix); now 2.7 GB there (105 bytes a tet). Measured here on box32 (4.1e5 tets) as the
    # child's peak resident size above its imports, per tet: 127 bytes when this test was written
    import resource

    path = tmp_path / "b.vtu"
    assert viscera("mesh", "box", "--n", "32", "--out", str(path)).returncode == 0
    code = (
        "import resource, sys\n"
        "from viscera.cli import main\n"
        f"rc = main(['mesh', 'info', {str(path)!r}])\n"
        "print('peak_kb', resource.getrusage(resource.RUSAGE_SELF).ru_maxrss)\n"
        "import viscera\n"
        f"print('tets', len(viscera.io.read_mesh({str(path)!r}).tets))\n"
    )
    baseline = subprocess.run([sys.executable, "-c", "import resource, viscera.cli, viscera.io, viscera\n"
                               "print('peak_kb', resource.getrusage(resource.RUSAGE_SELF).ru_maxrss)"],
                              capture_output=True, text=True, timeout=120)
    result = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True, timeout=300)
    assert result.returncode == 0, result.stderr
    figures = dict(line.split() for line in result.stdout.splitlines() if line.startswith(("peak_kb", "tets")))
    base = float(baseline.stdout.split()[1])
    per_tet = (float(figures["peak_kb"]) - base) * 1024 / float(figures["tets"])
    assert per_tet < 200, f"{per_tet:.0f} bytes a tet above the import baseline"


def test_ctrl_c_ends_a_command_with_one_line_and_130():
    import signal
    import time

    child = subprocess.Popen([sys.executable, "-m", "viscera", "bench", "step", "--sizes", "6", "--repeats", "50",
                              "--seconds", "60"], stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True)
    time.sleep(3.0)
    child.send_signal(signal.SIGINT)
    out, err = child.communicate(timeout=60)
    assert child.returncode == 130, err
    assert err.strip().splitlines()[-1] == "viscera: interrupted" and "Traceback" not in err
