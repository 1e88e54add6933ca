# SPDX-License-Identifier: GPL-3.0-or-later
"""The block consistency study of the paper's section 2.1 (its Figs. 1-3), with measured numbers.

``viscera study consistency [--quick] --out DIR [--json FILE]``

A cube of tissue (side 0.1 m, D = 1000 kg/m^3, E = 3e4 Pa), its base held, is released from rest
under gravity and oscillates about its static sag for 1 s. The run is repeated on several meshes
(box n in its two layouts, bcc and five; combined n|2n: half at n, half at 2n; the online mesh; a
CGAL Mesh_3 quality mesh of the cube's surface) for every stiffness rule times every damping rule
at a Poisson ratio of 1/4, and for the rules that take one (van_gelder, isotropic_fit, isotropic_fibres)
at 0.45 too.
Each run tracks the top-face centre and measures (see ``viscera.study.analysis``):

- ``frequency_hz``: frequency of the dominant vertical mode (damped-sine fit of z - z_static);
- ``amplitude_m``: the first overshoot below the static height after release;
- ``sag_m``: the static sag (static equilibrium solve on a fresh state);
- ``log_decrement`` and ``damping_ratio``: decay per period of that mode (from the fit), and
  ``log_decrement_peaks`` from the successive peaks as a cross-check;
- ``lateral_m``: the largest horizontal drift of the top centre; ``static_lateral_m`` its offset at rest;
- ``poisson_ratio`` (the run's; 0.25 unless it sets one) and ``sag_fem_ratio``: its sag over that of a
  linear FEM (P1) on the same mesh at the same Poisson ratio.

An undefined quantity is null, with a reason in ``<quantity>_reason``. For each (stiffness,
damping, Poisson ratio), ``spread`` gives (max - min) / mean over the meshes of frequency, amplitude,
sag and damping ratio, and ``n_meshes`` the number of non-null values each was taken over. The
``fem`` section compares the static sag of the tet-based rules with a linear tetrahedral FEM on the
same mesh and on a fine one, and, when ../shared/data holds it, on a Mesh_3 mesh of a liver.

Writes DIR/consistency.json, DIR/consistency.md and the figures DIR/fig1_block.png,
DIR/fig2_stiffness.png, DIR/fig3_damping.png.
"""

from __future__ import annotations

import argparse
import dataclasses
import json
import math
import re
import sys
import time
import warnings
from dataclasses import dataclass
from pathlib import Path

import numpy as np

from viscera.io import write_text
from viscera.study import analysis, online

STIFFNESS_RULES = ("constant", "inverse_length", "van_gelder", "isotropic_fit", "isotropic_fibres")
# the rules that take a Poisson ratio other than 1/4, and the (stiffness, damping) pairs run at 0.45 too
POISSON_RULES = ("van_gelder", "isotropic_fit", "isotropic_fibres")
HIGH_POISSON = 0.45
HIGH_POISSON_PAIRS = (("van_gelder", "paloc"), ("isotropic_fit", "paloc"), ("isotropic_fibres", "none"))
# isotropic_fit runs with the damping rules that damp its feature springs (kelvin_voigt) or that the
# paper uses (paloc) only: a step of it costs about 4 times one of eq. 2 (viscera bench step --rules),
# and kelvin_voigt at nu = 0.45 takes a much smaller damped step (run it with --rules isotropic_fit:kelvin_voigt:0.45)
FIT_DAMPING_RULES = ("paloc", "kelvin_voigt")
# isotropic_fibres has no springs on the edges for the spring damping rules to damp: kelvin_voigt only
# (the model refuses critical, paloc and paloc_literal); at nu = 0.45 undamped, as kelvin_voigt damps
# the volume term too and its damped step is then some 10 times smaller (the static sag, which the
# FEM comparison uses, does not depend on the damping)
FIBRE_DAMPING_RULES = ("kelvin_voigt",)


def default_damping(stiffness: str) -> str:
    """The damping rule that benchmarks use with a stiffness rule: paloc (the paper's), kelvin_voigt for
    isotropic_fibres, which has no edge springs for paloc to damp."""
    return FIBRE_DAMPING_RULES[0] if stiffness == "isotropic_fibres" else "paloc"

# "none" is the undamped run, "paloc_literal" eq. 3 taken literally (lengths in metres)
DAMPING_RULES = ("none", "constant", "critical", "paloc", "kelvin_voigt", "paloc_literal")
# combined8|16 (about 35k springs) costs tens of minutes: its damping-limited runs and the literal eq. 3 (full study only)
QUICK_MESHES = ("box2", "box4", "box8", "five4", "five8", "combined2|4", "combined4|8", "online2|4", "online4|8")
FULL_MESHES = ("box2", "box4", "box8", "box16", "five4", "five8", "five16", "combined2|4", "combined4|8",
               "combined8|16", "online2|4", "online4|8")
# meshes of the static comparison with the FEM only: the Mesh_3 meshes have slivers (min dihedral angle
# about 0.5 degrees, no exudation), whose stiff feature springs and short edges make a 1 s run take
# minutes (run them with --meshes to have them anyway)
QUICK_STATIC_MESHES = ("mesh3_20",)
FULL_STATIC_MESHES = ("mesh3_20", "mesh3_12")
# the surface of the FEM section's liver (--liver, e.g. ../shared/data/meshes/liver-smooth.obj) is scaled
# to metres by this, meshed at this edge length [m] and held along a band of this width [m] at its smallest x
LIVER_SCALE, LIVER_EDGE, LIVER_BAND = 0.03, 0.015, 0.03
# the online runs of this rule pair are repeated with plain interpolation of the new vertices
ONLINE_INTERPOLATE_PAIR = ("van_gelder", "paloc")
FEM_POISSON = (0.25, 0.45)
# the linear response: the static sag under this fraction of gravity, divided by it (a strain of ~3e-4
# at the base, against ~3e-2 under gravity, where the geometric nonlinearity moves the sag by 1-2 %)
LINEAR_LOAD = 0.01
FINE_FEM_N = 16  # the box of the converged FEM reference
# each run takes the cheaper of the explicit step and implicit damping (whose automatic step is the
# undamped limit): where damping limits the explicit step, implicit damping takes fewer, dearer steps
EXPLICIT = "symplectic_euler"
IMPLICIT_DAMPING = "implicit_damping"
IMPLICIT_CG_TOLERANCE = 1e-6  # relative residual of the implicit-damping solve of each step
SAMPLE_INTERVAL = 5e-4  # [s] between recorded probe positions
FIG1_EXAGGERATION = 10.0
STATIC_TOLERANCE = 1e-6  # largest residual force of an accepted static solve, relative to the largest weight


@dataclass(frozen=True)
class Block:
    """The default block: a cube [0, side]^3 [m], its base z = 0 held, released from rest.

    Fields: ``side`` [m], ``density`` D [kg/m^3], ``young`` E [Pa], ``gravity`` [m/s^2] (along -z),
    ``duration`` of a run [s]."""

    side: float = 0.1              # [m]
    density: float = 1000.0        # D [kg/m^3]
    young: float = 3.0e4           # E [Pa]
    gravity: float = 9.81          # [m/s^2], along -z
    duration: float = 1.0          # [s]

    @property
    def gravity_vector(self) -> tuple[float, float, float]:
        return (0.0, 0.0, -self.gravity)

    @property
    def top_centre(self) -> np.ndarray:
        return np.array([0.5 * self.side, 0.5 * self.side, self.side])


class StudyError(RuntimeError):
    """A run that did not produce a result (NaN or inf): a failure of the engine, not a user's."""


# --- meshes and models -------------------------------------------------------------------------

def parse_mesh_name(name: str) -> tuple[str, int]:
    """("box", n) for "boxN", ("five", n) for "fiveN" (the 5-tet layout), ("combined", n) for
    "combinedN|2N", ("online", n) for "onlineN|2N", ("mesh3", h) for "mesh3_H" (a Mesh_3 mesh of the
    cube's surface at edge length H mm); raises UserError otherwise."""
    from viscera.cli import UserError

    for kind in ("box", "five"):
        match = re.fullmatch(kind + r"(\d+)", name)
        if match and 1 <= int(match.group(1)) <= 128:
            return kind, int(match.group(1))
    match = re.fullmatch(r"mesh3_(\d+)", name)
    if match and 5 <= int(match.group(1)) <= 100:
        return "mesh3", int(match.group(1))
    for kind in ("combined", "online"):
        match = re.fullmatch(kind + r"(\d+)\|(\d+)", name)
        n = int(match.group(1)) if match else 0
        if match and int(match.group(2)) == 2 * n and n >= 2 and n % 2 == 0:
            return kind, n
    raise UserError(f"unknown mesh {name!r}: expected boxN, fiveN, combinedN|2N or onlineN|2N with N even, "
                    f"or mesh3_H with H in [5, 100] mm (for instance box4, five4, combined4|8, online4|8, mesh3_20)")


def make_mesh(name: str, block: Block):
    """The vs.TetMesh named ``name`` (see parse_mesh_name), filling the block's cube: boxN and fiveN
    as vs.box makes them (layouts bcc and five), combinedN|2N as the online mesh makes it (the
    Delaunay tetrahedralisation of its grid points, see viscera.study.online), for onlineN|2N its
    refined mesh (the same), and mesh3_H as vs.mesh_surface makes it from the cube's surface, with
    the top-face centre inserted as a vertex (the probe) by the live mesh."""
    import viscera as vs
    from viscera import shapes

    kind, n = parse_mesh_name(name)
    if kind in ("box", "five"):
        return vs.box(n, side=block.side, layout="bcc" if kind == "box" else "five")
    if kind == "mesh3":
        vertices, faces = shapes.box_surface(block.side, 2)
        model = vs.make_model(vs.mesh_surface(vertices, faces, n * 1e-3))
        vs.Multiresolution(model, []).insert([block.top_centre])
        return model.rest_mesh()
    return online.delaunay_combined(n, block.side)


def top_centre_index(vertices: np.ndarray, block: Block, mesh_name: str = "mesh") -> int:
    """Index of the vertex at the top-face centre (within 1e-9 m); raises ValueError if none."""
    distance = np.linalg.norm(np.asarray(vertices) - block.top_centre, axis=1)
    index = int(np.argmin(distance))
    if distance[index] > 1e-9:
        x, y, z = block.top_centre
        raise ValueError(f"mesh {mesh_name} has no vertex at the top-face centre ({x:g}, {y:g}, {z:g}) m")
    return index


def base_mask(vertices: np.ndarray, block: Block) -> np.ndarray:
    """(#V,) bool: the vertices of the base z = 0, held at rest."""
    return np.abs(np.asarray(vertices)[:, 2]) < 1e-9 * block.side


def make_model(mesh, stiffness: str, damping: str, block: Block, poisson: float = 0.25):
    """The vs.Model of the block on ``mesh`` with the named rules (library defaults for scales)."""
    import viscera as vs

    return vs.make_model(mesh, material=vs.Material(density=block.density, young=block.young, poisson=poisson),
                         stiffness=stiffness, damping=damping, gravity=block.gravity_vector,
                         fixed=base_mask(mesh.vertices, block))


def static_positions(mesh, stiffness: str, block: Block, poisson: float = 0.25) -> np.ndarray:
    """(#V,3) [m]: the static equilibrium under gravity (damping plays no part in it).

    Accepted when the largest free-vertex force is below STATIC_TOLERANCE times the largest vertex
    weight, even if the solver did not reach its own (tighter) tolerance.
    """
    return np.array(static_state(make_model(mesh, stiffness, "none", block, poisson)).positions, copy=True)


def static_state(model):
    """A vs.State of the model at its static equilibrium under its gravity, accepted as static_positions
    says; StudyError otherwise."""
    import viscera as vs

    state = vs.State(model)
    info = vs.solve_static(model, state)
    weight = float(np.max(np.asarray(model.masses))) * float(np.linalg.norm(model.options.gravity))
    if not (info.residual <= STATIC_TOLERANCE * weight and np.all(np.isfinite(np.asarray(state.positions)))):
        raise StudyError(f"static solve with {model.options.stiffness} stiffness did not converge "
                         f"(residual {info.residual:g} N after {info.iterations} iterations)")
    return state


# --- one run -----------------------------------------------------------------------------------

def measure(times: np.ndarray, top: np.ndarray, z_static: float, rest: np.ndarray) -> dict:
    """The measured fields of one run from the top centre's track.

    ``times`` (#K,) [s], ``top`` (#K,3) [m] positions, ``z_static`` [m] its static height,
    ``rest`` (3,) [m] its rest position. Returns the run's JSON fields (numbers or None, reasons).
    """
    y = top[:, 2] - z_static
    freq, fit = analysis.frequency(times, y)
    amplitude = analysis.first_overshoot(times, y)
    decrement = analysis.log_decrement(fit, freq.reason)
    peaks = analysis.log_decrement_peaks(times, y, freq.value)
    return {
        "frequency_hz": freq.value, "frequency_reason": freq.reason,
        "amplitude_m": amplitude.value, "amplitude_reason": amplitude.reason,
        "sag_m": float(rest[2] - z_static),
        "log_decrement": decrement.value, "log_decrement_reason": decrement.reason,
        "damping_ratio": analysis.damping_ratio(decrement.value), "damping_ratio_reason": decrement.reason,
        "log_decrement_peaks": peaks.value, "log_decrement_peaks_reason": peaks.reason,
        "lateral_m": analysis.lateral_drift(top, rest),
        "fit_r2": fit.r2 if fit is not None else None,
        "second_mode_hz": fit.other_frequency if fit is not None else None,
    }


def choose_integrator(model) -> str:
    """The cheaper integrator for this model: symplectic_euler costs one force pass a step at the damped
    explicit step; implicit_damping costs (2 + its conjugate-gradient iterations, counted on a few trial
    steps from rest) passes a step at its own automatic step."""
    import viscera as vs

    if model.dt_damped * 4 > model.dt_undamped:  # damping barely limits the explicit step
        return EXPLICIT
    options = vs.StepOptions(integrator=IMPLICIT_DAMPING, dt="auto", cg_tolerance=IMPLICIT_CG_TOLERANCE)
    info = vs.step(model, vs.State(model), options, n=3)
    implicit_cost = (2 + info.cg_iterations) / vs.stable_dt(model, IMPLICIT_DAMPING)
    explicit_cost = 1.0 / vs.stable_dt(model, EXPLICIT)
    return IMPLICIT_DAMPING if implicit_cost < explicit_cost else EXPLICIT


def simulate_run(model, integrator: str, block: Block, probe: int, sample_interval: float):
    """Releases the block from rest and records the probe vertex.

    Returns (times (#K,) [s], positions (#K,3) [m], dt [s], n_steps). Raises StudyError on NaN/inf.
    """
    import viscera as vs

    dt = float(vs.stable_dt(model, integrator))
    options = vs.StepOptions(integrator=integrator, dt=dt, cg_tolerance=IMPLICIT_CG_TOLERANCE)
    state = vs.State(model)
    times, positions = vs.simulate(model, state, options, block.duration, probes=[probe],
                                   sample_interval=max(sample_interval, dt))
    times, positions = np.asarray(times), np.asarray(positions)[:, 0, :]
    if not (np.all(np.isfinite(positions)) and np.all(np.isfinite(state.positions))):
        raise StudyError(f"the run produced NaN or inf (integrator {integrator}, dt {dt:g} s)")
    return times, positions, dt, int(math.ceil(block.duration / dt - 1e-9))


# --- across meshes -----------------------------------------------------------------------------

def spreads(runs: list[dict]) -> list[dict]:
    """For each (stiffness, damping, Poisson ratio) of ``runs``, the spread (max - min) / mean across
    meshes of frequency, amplitude, sag and damping ratio, with reasons where undefined and the counts
    used (n_meshes)."""
    groups = list(dict.fromkeys((r["stiffness"], r["damping"], r["poisson_ratio"]) for r in runs))
    result = []
    for stiffness, damping, poisson in groups:
        group = [r for r in runs if (r["stiffness"], r["damping"], r["poisson_ratio"]) == (stiffness, damping, poisson)]
        entry = {"stiffness": stiffness, "damping": damping, "poisson_ratio": poisson,
                 "meshes": [r["mesh"] for r in group], "n_meshes": {}}
        for name, key in (("frequency", "frequency_hz"), ("amplitude", "amplitude_m"), ("sag", "sag_m"),
                          ("damping_ratio", "damping_ratio")):
            value, count = analysis.spread([r[key] for r in group])
            entry[name] = value.value
            entry[f"{name}_reason"] = value.reason
            entry["n_meshes"][name] = count
        ratios = [r["damping_ratio"] for r in group if r["damping_ratio"] is not None]
        entry["damping_ratio_range"] = [min(ratios), max(ratios)] if ratios else None
        fem = [r["sag_fem_ratio"] for r in group if r.get("sag_fem_ratio") is not None]
        entry["sag_fem_ratio_range"] = [min(fem), max(fem)] if fem else None
        result.append(entry)
    return result


def online_summary(runs: list[dict]) -> list[dict]:
    """For each online run: whether its frequency and sag lie within the range of the box meshes'
    runs with the same rules (the spread of the box meshes)."""
    result = []
    for r in runs:
        if "transfer" not in r:
            continue
        boxes = [b for b in runs if b["mesh"].startswith("box") and b["stiffness"] == r["stiffness"]
                 and b["damping"] == r["damping"] and b["poisson_ratio"] == r["poisson_ratio"]]
        entry = {"mesh": r["mesh"], "stiffness": r["stiffness"], "damping": r["damping"],
                 "poisson_ratio": r["poisson_ratio"], "transfer": r["transfer"],
                 "frequency_hz": r["frequency_hz"], "sag_m": r["sag_m"], "box_meshes": [b["mesh"] for b in boxes]}
        for key, name in (("frequency_hz", "frequency"), ("sag_m", "sag")):
            values = [b[key] for b in boxes if b[key] is not None]
            entry[f"box_{name}_range"] = [min(values), max(values)] if values else None
            entry[f"{name}_in_box_range"] = (bool(values) and r[key] is not None
                                            and min(values) <= r[key] <= max(values))
        result.append(entry)
    return result


class FemSags:
    """The sag [m] of the linear P1 FEM at the top-face centre, per (mesh name, Poisson ratio), computed
    once each."""

    def __init__(self, meshes: dict, block: Block):
        from viscera.study.fem import linear_fem_static

        self._solve, self._meshes, self._block, self._cache = linear_fem_static, meshes, block, {}

    def __call__(self, name: str, poisson: float) -> float:
        if (name, poisson) not in self._cache:
            mesh, block = self._meshes[name], self._block
            vertices, tets = np.asarray(mesh.vertices), np.asarray(mesh.tets)
            top = top_centre_index(vertices, block, name)
            displacement = np.asarray(self._solve(vertices, tets, block.young, poisson, block.density,
                                                  block.gravity_vector, base_mask(vertices, block)))
            sag = float(-displacement[top, 2])
            if not (math.isfinite(sag) and sag > 0):
                raise StudyError(f"the FEM reference gave a sag of {sag} m on {name}")
            self._cache[(name, poisson)] = sag
        return self._cache[(name, poisson)]


def read_liver(path: Path) -> tuple[np.ndarray, np.ndarray]:
    """The ``--liver`` surface (vertices in its file's units, faces), read and checked before the study
    runs (scaled by LIVER_SCALE, its crossing faces allowed, as liver_comparison meshes it); raises
    UserError naming the file."""
    import viscera as vs
    from viscera.cli import UserError, _first_line
    from viscera.io import _shown, read_surface

    try:
        vertices, faces = read_surface(path)
        defects = vs.check_surface(vertices * LIVER_SCALE, faces, allow_self_intersections=True)
    except (ValueError, OSError) as error:
        text = _first_line(error)
        shown = _shown(path)
        raise UserError(text if shown in text else f"--liver {shown}: {text}") from None
    for message in defects:  # (what it allows, said: liver-smooth.obj's crossing faces were meshed in silence)
        warnings.warn(f"--liver {_shown(path)}: {message} (meshed anyway)", vs.MeshWarning, stacklevel=2)
    return vertices, faces


def liver_comparison(path: Path | None, block: Block, rules: list[str],
                     surface: tuple[np.ndarray, np.ndarray] | None = None) -> dict:
    """The tet-based rules against the linear FEM on a Mesh_3 mesh of a closed surface (``--liver``,
    e.g. ../shared/data/meshes/liver-smooth.obj, in its units scaled by LIVER_SCALE): held along a
    band at its smallest x, under gravity; the sag is the vertical displacement of the vertex that the
    FEM moves most, and ``compliance_ratio`` the ratio of the work of gravity (a whole-body
    stiffness). Null with a reason without a surface. ``surface``: read_liver(path), when read already."""
    import viscera as vs
    from viscera.study.fem import linear_fem_static

    section = {"surface": str(path) if path else None, "scale": LIVER_SCALE, "edge_length_m": LIVER_EDGE,
               "band_m": LIVER_BAND, "comparisons": [], "reason": None}
    if path is None:
        section["reason"] = "no surface given (--liver FILE)"
        return section
    points, faces = surface if surface is not None else read_liver(path)
    # (the shared liver-smooth.obj crosses itself in 7 pairs of faces: meshed anyway, a small defect)
    mesh = vs.mesh_surface(points, faces, LIVER_EDGE, scale=LIVER_SCALE, allow_self_intersections=True)
    section["surface_defects"] = vs.check_surface(np.asarray(points) * LIVER_SCALE, faces, allow_self_intersections=True)
    vertices, tets = np.asarray(mesh.vertices), np.asarray(mesh.tets)
    fixed = vertices[:, 0] < vertices[:, 0].min() + LIVER_BAND
    section.update({"n_vertices": int(len(vertices)), "n_tets": int(len(tets))})
    for poisson in FEM_POISSON:
        fem = np.asarray(linear_fem_static(vertices, tets, block.young, poisson, block.density, block.gravity_vector, fixed))
        probe = int(np.argmax(np.linalg.norm(fem, axis=1)))
        for stiffness in rules:
            model = vs.make_model(mesh, material=vs.Material(block.density, block.young, poisson), stiffness=stiffness,
                                  damping="none", gravity=block.gravity_vector, fixed=fixed)
            state = vs.State(model)
            info = vs.solve_static(model, state)
            u = np.asarray(state.positions) - vertices
            weights = np.asarray(model.masses)[:, None] * np.asarray(block.gravity_vector)[None, :]
            section["comparisons"].append({
                "stiffness": stiffness, "poisson": poisson, "converged": bool(info.converged),
                "mss_sag_m": float(-u[probe, 2]), "fem_sag_m": float(-fem[probe, 2]),
                "ratio": float(u[probe, 2] / fem[probe, 2]),
                "compliance_ratio": float(np.sum(weights * u) / np.sum(weights * fem))})
    return section


def _resolution_at_least_4(name: str) -> bool:
    """Whether the mesh named ``name`` has n >= 4 (boxN, fiveN, combinedN|2N) or is a Mesh_3 mesh."""
    kind, n = parse_mesh_name(name)
    return kind == "mesh3" or n >= 4


def fem_comparison(meshes: dict, statics: dict, block: Block, fem_sags: FemSags, rules: list[str],
                   liver: Path | None, liver_surface: tuple[np.ndarray, np.ndarray] | None = None) -> dict:
    """Static sag of the tet-based rules against a linear tetrahedral FEM on the same meshes.

    ``meshes``: name -> vs.TetMesh; ``statics``: (name, stiffness, poisson) -> (#V,3) static positions.
    Returns {"poisson": [...], "comparisons": [{mesh, stiffness, poisson, mss_sag_m, fem_sag_m, ratio,
    ratio_to_fine_fem, linear_sag_m, linear_ratio}], "sag_spread", "fine_fem", "liver", "reason": None or why
    there is no comparison}. ``linear_sag_m``: the sag under LINEAR_LOAD times gravity, divided by
    LINEAR_LOAD (the linear response, which the linear FEM is); ``sag_spread`` per rule and Poisson ratio
    over all the meshes and (``*_n4``) over those at n >= 4 and Mesh_3's: of the sag, of the linear sag
    and of the FEM's own.
    """
    section = {"poisson": list(FEM_POISSON), "comparisons": [], "reason": None,
               "note": "ratio = mss_sag_m / fem_sag_m at the top-face centre; linear elasticity, "
                       "small strain, same mesh, same fixed base"}
    for name, mesh in meshes.items():
        vertices = np.asarray(mesh.vertices)
        top = top_centre_index(vertices, block, name)
        for stiffness in rules:
            for poisson in FEM_POISSON:
                if (name, stiffness, poisson) not in statics:
                    statics[(name, stiffness, poisson)] = static_positions(mesh, stiffness, block, poisson)
                mss_sag = float(vertices[top, 2] - statics[(name, stiffness, poisson)][top, 2])
                light = static_positions(mesh, stiffness, dataclasses.replace(block, gravity=LINEAR_LOAD * block.gravity),
                                         poisson)
                linear_sag = float(vertices[top, 2] - light[top, 2]) / LINEAR_LOAD
                fem_sag = fem_sags(name, poisson)
                section["comparisons"].append({"mesh": name, "stiffness": stiffness, "poisson": poisson,
                                               "mss_sag_m": mss_sag, "fem_sag_m": fem_sag, "ratio": mss_sag / fem_sag,
                                               "linear_sag_m": linear_sag, "linear_ratio": linear_sag / fem_sag})
    # the FEM on one mesh is itself too stiff; a fine FEM (box16) is the reference for all meshes
    fine = make_mesh(f"box{FINE_FEM_N}", block)
    fine_sags = FemSags({"fine": fine}, block)
    section["fine_fem"] = {"mesh": f"box{FINE_FEM_N}", "sag_m": {str(p): fine_sags("fine", p) for p in FEM_POISSON}}
    for c in section["comparisons"]:
        c["ratio_to_fine_fem"] = c["mss_sag_m"] / section["fine_fem"]["sag_m"][str(c["poisson"])]
    # per rule and Poisson ratio, the spread of the sag over the meshes
    section["sag_spread"] = []
    for stiffness in rules:
        for poisson in FEM_POISSON:
            group = [c for c in section["comparisons"] if c["stiffness"] == stiffness and c["poisson"] == poisson]
            value, count = analysis.spread([c["mss_sag_m"] for c in group])
            ratios = [c["ratio"] for c in group]
            # the fidelity issue's target: over the meshes at n >= 4 (and the Mesh_3 ones); and the linear response's
            fine = [c for c in group if _resolution_at_least_4(c["mesh"])]
            fine_value, fine_count = analysis.spread([c["mss_sag_m"] for c in fine])
            linear_value, _ = analysis.spread([c["linear_sag_m"] for c in fine])
            fem_value, _ = analysis.spread([c["fem_sag_m"] for c in fine])
            section["sag_spread"].append({"stiffness": stiffness, "poisson": poisson, "spread": value.value,
                                          "n_meshes": count, "ratio_range": [min(ratios), max(ratios)] if ratios else None,
                                          "spread_n4": fine_value.value, "n_meshes_n4": fine_count,
                                          "linear_spread_n4": linear_value.value, "fem_spread_n4": fem_value.value,
                                          "linear_ratio_range": [min(c["linear_ratio"] for c in group),
                                                                 max(c["linear_ratio"] for c in group)] if group else None})
    section["liver"] = liver_comparison(liver, block, rules, liver_surface)
    return section


# --- outputs -----------------------------------------------------------------------------------

def _fmt(value, digits: int = 4) -> str:
    """A table cell: a number to ``digits`` significant digits, or a dash for None."""
    return "-" if value is None else f"{value:.{digits}g}"


def write_markdown(path: Path, result: dict) -> None:
    """DIR/consistency.md: the runs, the spreads and the FEM comparison as markdown tables."""
    lines = ["# Block consistency study", "",
             f"Command: `{result['command']}`", "",
             f"Block: cube of side {result['block']['side_m']} m, D = {result['block']['density']} kg/m^3, "
             f"E = {result['block']['young']} Pa, g = {result['block']['gravity']} m/s^2, base fixed, "
             f"released from rest, {result['block']['duration_s']} s; the top-face centre is tracked. "
             f"Total wall time {result['wall_s']:.1f} s.", "",
             "## Spread across meshes, (max - min) / mean", "",
             "| stiffness | damping | nu | frequency | amplitude | sag | damping ratio (range) | sag / FEM same mesh "
             "| n (f, a, s) |", "|---|---|---|---|---|---|---|---|---|"]
    rng = (lambda r, d=3: "-" if r is None else f"{_fmt(r[0], d)} - {_fmt(r[1], d)}")
    for s in result["spread"]:
        n = s["n_meshes"]
        lines.append(f"| {s['stiffness']} | {s['damping']} | {s['poisson_ratio']:g} | {_fmt(s['frequency'], 3)} | "
                     f"{_fmt(s['amplitude'], 3)} | {_fmt(s['sag'], 3)} | {_fmt(s['damping_ratio'], 3)} "
                     f"({rng(s['damping_ratio_range'])}) | {rng(s['sag_fem_ratio_range'])} | "
                     f"{n['frequency']}, {n['amplitude']}, {n['sag']} |")
    lines += ["", "## Runs", "",
              "| stiffness | damping | nu | mesh | integrator | dt [s] | f [Hz] | overshoot [mm] | sag [mm] | sag / FEM "
              "| log decrement (fit, peaks) | damping ratio | lateral [mm] | wall [s] |",
              "|---|---|---|---|---|---|---|---|---|---|---|---|---|---|"]
    mm = (lambda v: None if v is None else 1e3 * v)
    for r in result["runs"]:
        mesh = r["mesh"] + (f" ({r['transfer']})" if "transfer" in r else "")
        lines.append(f"| {r['stiffness']} | {r['damping']} | {r['poisson_ratio']:g} | {mesh} | {r['integrator']} | "
                     f"{_fmt(r['dt_s'], 3)} | {_fmt(r['frequency_hz'])} | {_fmt(mm(r['amplitude_m']))} | "
                     f"{_fmt(mm(r['sag_m']))} | {_fmt(r['sag_fem_ratio'], 3)} | "
                     f"{_fmt(r['log_decrement'], 3)}, {_fmt(r['log_decrement_peaks'], 3)} | "
                     f"{_fmt(r['damping_ratio'], 3)} | "
                     f"{_fmt(mm(r['lateral_m']), 3)} | {r['wall_s']:.2f} |")
    reasons = sorted({r[k] for r in result["runs"] for k in r if k.endswith("_reason") and r[k]})
    if reasons:
        lines += ["", "A dash is an undefined value: " + "; ".join(reasons) + "."]
    if result.get("online_changes"):
        lines += ["", "## Online changes: the block refined to 2n in one half and coarsened back while it runs", "",
                  "| mesh | stiffness | damping | transfer | time [s] | change | inserted | removed "
                  "| energy jump | its floor | held floor | static energy change | momentum jump |",
                  "|---|---|---|---|---|---|---|---|---|---|---|---|---|"]
        for c in result["online_changes"]:
            lines.append(f"| {c['mesh']} | {c['stiffness']} | {c['damping']} | {c['transfer']} | {c['time']:.3g} | "
                         f"{c['kind']} | {c['inserted']} | {c['removed']} | {_fmt(c['energy_jump_rel'], 3)} | "
                         f"{_fmt(c.get('energy_jump_floor_rel'), 3)} | {_fmt(c.get('held_energy_jump_floor_rel'), 3)} | "
                         f"{_fmt(c.get('static_energy_change_rel'), 3)} | "
                         f"{_fmt(c['momentum_jump_rel'], 3)} |")
        lines += ["", "Energy jump: |change of kinetic + elastic + gravitational energy| / (kinetic + elastic energy "
                  "before); its floor: max(0, static energy of the new mesh - energy before) / the same, the least jump "
                  "of any transfer; held floor (insertions): max(0, the least energy with the old vertices' state kept "
                  "and the new ones at rest in their static equilibrium - energy before) / the same, the least jump of a "
                  "transfer that keeps the old vertices' state (relax and interpolate do); static energy change: (static energy after - before) / the same, the jump of a "
                  "transfer that keeps the oscillation about the equilibrium; momentum jump: |change of momentum| / "
                  "(mass x RMS vertex speed).", "",
                  "| mesh | stiffness | damping | transfer | f [Hz] | box range [Hz] | sag [mm] | box range [mm] |",
                  "|---|---|---|---|---|---|---|---|"]
        for o in result["online"]:
            f, g = o["box_frequency_range"], o["box_sag_range"]
            lines.append(f"| {o['mesh']} | {o['stiffness']} | {o['damping']} | {o['transfer']} | {_fmt(o['frequency_hz'])} "
                         f"| {_fmt(f[0]) if f else '-'} - {_fmt(f[1]) if f else '-'} | {_fmt(1e3 * o['sag_m'])} | "
                         f"{_fmt(1e3 * g[0]) if g else '-'} - {_fmt(1e3 * g[1]) if g else '-'} |")
    fem = result["fem"]
    lines += ["", "## Static sag against a linear tetrahedral FEM (P1) on the same mesh", ""]
    if fem["reason"]:
        lines.append(fem["reason"])
    else:
        lines += [f"| mesh | stiffness | Poisson ratio | MSS sag [mm] | FEM sag [mm] | MSS / FEM | MSS / FEM on "
                  f"{fem['fine_fem']['mesh']} | linear MSS / FEM |", "|---|---|---|---|---|---|---|---|"]
        for c in fem["comparisons"]:
            lines.append(f"| {c['mesh']} | {c['stiffness']} | {c['poisson']} | {_fmt(1e3 * c['mss_sag_m'])} | "
                         f"{_fmt(1e3 * c['fem_sag_m'])} | {_fmt(c['ratio'], 3)} | {_fmt(c['ratio_to_fine_fem'], 3)} | "
                         f"{_fmt(c['linear_ratio'], 4)} |")
        lines += ["", "| stiffness | Poisson ratio | sag spread over the meshes | MSS / FEM (range) | sag spread, n >= 4 "
                  "| linear sag spread, n >= 4 | FEM's spread, n >= 4 | linear MSS / FEM (range) |",
                  "|---|---|---|---|---|---|---|---|"]
        for g in fem["sag_spread"]:
            lines.append(f"| {g['stiffness']} | {g['poisson']} | {_fmt(g['spread'], 3)} | {rng(g['ratio_range'])} | "
                         f"{_fmt(g['spread_n4'], 3)} | {_fmt(g['linear_spread_n4'], 3)} | {_fmt(g['fem_spread_n4'], 3)} | "
                         f"{rng(g['linear_ratio_range'], 4)} |")
        liver = fem["liver"]
        lines += ["", f"Liver ({liver['surface']}, scaled {liver['scale']:g}, Mesh_3 at {liver['edge_length_m']:g} m, "
                  f"held along {liver['band_m']:g} m at its smallest x): "]
        if liver["reason"]:
            lines[-1] += liver["reason"] + "."
        else:
            lines[-1] += f"{liver['n_tets']} tets; sag at the vertex the FEM moves most, compliance = work of gravity."
            lines += ["", "| stiffness | Poisson ratio | MSS sag [mm] | FEM sag [mm] | MSS / FEM | compliance MSS / FEM |",
                      "|---|---|---|---|---|---|"]
            for c in liver["comparisons"]:
                lines.append(f"| {c['stiffness']} | {c['poisson']} | {_fmt(1e3 * c['mss_sag_m'])} | {_fmt(1e3 * c['fem_sag_m'])} "
                             f"| {_fmt(c['ratio'], 3)} | {_fmt(c['compliance_ratio'], 3)} |")
    lines += ["", f"Integrators (dt auto): {result['integrator_rule']}."]
    path.write_text("\n".join(lines) + "\n")


def write_figures(out: Path, traces: dict, meshes: dict, statics: dict, mesh_names: list[str],
                  block: Block) -> list[Path]:
    """Figs. 1-3 as PNG files in ``out``; ``traces``: (stiffness, damping, mesh) -> (times, z)."""
    from viscera import plots

    def panel(stiffness, damping, title):
        return plots.TracePanel(title, [plots.Trace(m, *traces[(stiffness, damping, m)])
                                        for m in mesh_names if (stiffness, damping, m) in traces])

    written = []
    # fig. 2: the stiffness rules, damping fixed at paloc
    panels = [panel(k, "paloc", f"k: {k}") for k in STIFFNESS_RULES]
    if any(p.traces for p in panels):
        written.append(plots.plot_trace_panels(
            out / "fig2_stiffness.png", panels, ylabel="top centre z [mm]", yscale=1e3,
            suptitle="Top-centre height, stiffness rules (damping: paloc, eq. 3 with l_ref)"))
    # fig. 3: the damping rules, stiffness fixed at van_gelder (eq. 2)
    panels = [panel("van_gelder", c, f"c: {c}") for c in ("constant", "critical", "paloc", "kelvin_voigt",
                                                          "paloc_literal", "none")]
    if any(p.traces for p in panels):
        written.append(plots.plot_trace_panels(
            out / "fig3_damping.png", panels, ylabel="top centre z [mm]", yscale=1e3,
            suptitle="Top-centre height, damping rules (stiffness: van_gelder, eq. 2)"))
    # fig. 1: the block at rest and in static equilibrium, single and combined resolutions
    boxes = [m for m in mesh_names if m.startswith("box")]
    combined = [m for m in mesh_names if m.startswith("combined")]
    box = "box8" if "box8" in boxes else (boxes[-1] if boxes else None)
    comb = "combined4|8" if "combined4|8" in combined else (combined[0] if combined else None)
    wanted = [(box, "van_gelder", "eq. 2"), (box, "isotropic_fit", "isotropic_fit"), (comb, "inverse_length", "k = a / l"),
              (comb, "van_gelder", "eq. 2"), (comb, "isotropic_fit", "isotropic_fit")]
    views = []
    first = box or comb
    if first:
        faces = np.asarray(meshes[first].boundary_faces())
        views.append(plots.BlockView(f"{first} at rest", np.asarray(meshes[first].vertices), faces))
    for name, stiffness, title in wanted:
        if name is None:
            continue
        if (name, stiffness, 0.25) not in statics:
            statics[(name, stiffness, 0.25)] = static_positions(meshes[name], stiffness, block)
        rest = np.asarray(meshes[name].vertices)
        displacement = statics[(name, stiffness, 0.25)] - rest
        views.append(plots.BlockView(f"{name}, {title}", rest + FIG1_EXAGGERATION * displacement,
                                     np.asarray(meshes[name].boundary_faces()),
                                     np.linalg.norm(displacement, axis=1)))
    if views:
        written.append(plots.plot_block_panels(
            out / "fig1_block.png", views, colour_label="displacement [mm]", colour_scale=1e3,
            suptitle=f"Block under gravity, static equilibrium, displacements exaggerated "
                     f"{FIG1_EXAGGERATION:g}x"))
    return written


# --- the command -------------------------------------------------------------------------------

def add_arguments(parser: argparse.ArgumentParser) -> None:
    """Options of ``viscera study consistency``."""
    from viscera.cli import number, output_file, output_folder

    parser.add_argument("--quick", action="store_true",
                        help="meshes up to n = 8 (no box16, no combined8|16); what `make study` runs")
    parser.add_argument("--out", type=output_folder, required=True, metavar="DIR",
                        help="folder for the JSON, markdown and figures (made if missing)")
    parser.add_argument("--json", type=output_file, metavar="FILE", help="also write the JSON here")
    parser.add_argument("--liver", type=_existing_file, metavar="FILE",
                        help="a closed surface (e.g. ../shared/data/meshes/liver-smooth.obj, scaled by "
                             f"{LIVER_SCALE:g}) for the FEM comparison on a Mesh_3 mesh of an organ")
    # a smaller study (the tests', and the README's single figures)
    parser.add_argument("--meshes", metavar="LIST",
                        help="only these meshes, a comma list (e.g. box2,combined2|4,online2|4; default: all of "
                             "the study, or of --quick)")
    parser.add_argument("--duration", type=number(0.0, 1000.0, " s"), metavar="SECONDS",
                        help="simulated time of each run [s] (default 1)")
    parser.add_argument("--rules", metavar="LIST",
                        help="only these rules, a comma list of STIFFNESS:DAMPING[:POISSON] (e.g. "
                             "van_gelder:paloc,isotropic_fit:kelvin_voigt:0.45; default: every pair)")


def _existing_file(text: str) -> Path:
    """A path that names an existing file (argparse type; its error is a usage error, exit 2)."""
    path = Path(text)
    if not path.is_file():
        raise argparse.ArgumentTypeError(f"no such file: {text}")
    return path


def _parse_rules(text: str | None) -> list[tuple[str, str, float]]:
    """[(stiffness, damping, Poisson ratio)]: every combination at 0.25 (isotropic_fit with
    FIT_DAMPING_RULES only, isotropic_fibres with FIBRE_DAMPING_RULES) and HIGH_POISSON_PAIRS at HIGH_POISSON, or those of "k:c[:nu],...";
    raises UserError."""
    from viscera.cli import UserError

    if text is None:
        return ([(k, c, 0.25) for k in STIFFNESS_RULES for c in DAMPING_RULES
                 if c in {"isotropic_fit": FIT_DAMPING_RULES, "isotropic_fibres": FIBRE_DAMPING_RULES}.get(k, DAMPING_RULES)]
                + [(k, c, HIGH_POISSON) for k, c in HIGH_POISSON_PAIRS])
    rules = []
    for item in text.split(","):
        stiffness, damping, *rest = item.strip().split(":") + ([] if item.count(":") else [""])
        if stiffness not in STIFFNESS_RULES:
            raise UserError(f"unknown stiffness rule {stiffness!r} in --rules (one of {', '.join(STIFFNESS_RULES)})")
        if damping not in DAMPING_RULES:
            raise UserError(f"unknown damping rule {damping!r} in --rules (one of {', '.join(DAMPING_RULES)})")
        poisson = 0.25
        if rest:
            try:
                poisson = float(rest[0])
            except ValueError:
                poisson = math.nan
            if len(rest) > 1 or not 0.25 <= poisson <= 0.495 or (poisson != 0.25 and stiffness not in POISSON_RULES):
                raise UserError(f"bad Poisson ratio in --rules item {item!r}: a number in [0.25, 0.495], and only "
                                f"for {' or '.join(POISSON_RULES)}")
        # the rules' own checks (e.g. isotropic_fibres takes no spring damping rule), before any run: on a
        # one-cell box
        import viscera as vs

        try:
            vs.make_model(vs.box(1), stiffness=stiffness, damping=damping, material=vs.Material(poisson=poisson))
        except ValueError as error:
            raise UserError(f"--rules item {item!r}: {error}") from None
        rules.append((stiffness, damping, poisson))
    return rules


def _command_line(args: argparse.Namespace) -> str:
    """The command that reproduces this study (for the JSON and markdown)."""
    words = ["viscera study consistency"] + (["--quick"] if args.quick else []) + [f"--out {args.out}"]
    for option in ("json", "liver", "meshes", "duration", "rules"):
        if getattr(args, option) is not None:
            words.append(f"--{option} {getattr(args, option)}")
    return " ".join(words)


def outputs(args: argparse.Namespace) -> list[Path]:
    """The files the study writes into --out (a --json among them would be overwritten)."""
    return [Path(args.out) / name for name in ("consistency.json", "consistency.md", "fig1_block.png",
                                               "fig2_stiffness.png", "fig3_damping.png")]


def run(args: argparse.Namespace) -> int:
    """Runs the study and writes its outputs; returns 0."""
    from tqdm import tqdm

    from viscera.cli import UserError

    # options
    block = Block()
    if args.duration is not None:
        block = Block(duration=args.duration)
    if args.meshes is not None:
        mesh_names = [m.strip() for m in args.meshes.split(",") if m.strip()]
    else:
        mesh_names = list(QUICK_MESHES if args.quick else FULL_MESHES)
    if not mesh_names:
        raise UserError("--meshes names no mesh")
    for name in mesh_names:
        parse_mesh_name(name)
    rules = _parse_rules(args.rules)
    liver_surface = read_liver(args.liver) if args.liver is not None else None  # (its mistakes before any run)
    out = args.out
    out.mkdir(parents=True, exist_ok=True)
    started = time.perf_counter()

    # meshes, their probes and static equilibria (one per stiffness rule and Poisson ratio)
    meshes = {name: make_mesh(name, block) for name in mesh_names}
    static_meshes = {name: make_mesh(name, block) for name in
                     ((QUICK_STATIC_MESHES if args.quick else FULL_STATIC_MESHES) if args.meshes is None else ())}
    probes = {name: top_centre_index(mesh.vertices, block, name) for name, mesh in meshes.items()}
    elastic = list(dict.fromkeys((k, nu) for k, _, nu in rules))
    statics = {(name, k, nu): static_positions(mesh, k, block, nu) for name, mesh in meshes.items() for k, nu in elastic}
    fem_sags = FemSags(meshes, block)

    # the runs
    runs, traces = [], {}
    bar = tqdm(total=len(meshes) * len(rules), desc="consistency", unit="run", file=sys.stderr)
    online_changes = []
    for name, mesh in meshes.items():
        probe = probes[name]
        rest = np.asarray(mesh.vertices)[probe]
        kind, n = parse_mesh_name(name)
        for stiffness, damping, poisson in rules:
            bar.set_postfix_str(f"{name} {stiffness}:{damping}:{poisson:g}")
            interpolate = (stiffness, damping) == ONLINE_INTERPOLATE_PAIR and poisson == 0.25
            transfers = ["relax"] + (["interpolate"] if interpolate else [])

            def model_of(mesh, stiffness, damping, block, poisson=poisson):
                return make_model(mesh, stiffness, damping, block, poisson)

            for transfer in (transfers if kind == "online" else [None]):
                start = time.perf_counter()
                try:
                    if kind == "online":
                        times, top, fields, changes, _ = online.run_online(
                            n, stiffness, damping, block, transfer, SAMPLE_INTERVAL, choose_integrator, model_of,
                            lambda x: top_centre_index(x, block, name), IMPLICIT_CG_TOLERANCE)
                    else:
                        model = model_of(mesh, stiffness, damping, block)
                        integrator = choose_integrator(model)
                        times, top, dt, n_steps = simulate_run(model, integrator, block, probe, SAMPLE_INTERVAL)
                        fields = {"integrator": integrator, "dt_s": dt, "n_steps": n_steps,
                                  "n_vertices": model.n_vertices, "n_springs": model.n_springs}
                except StudyError as error:
                    raise StudyError(f"{name} {stiffness}:{damping}:{poisson:g}: {error}") from None
                wall = time.perf_counter() - start
                z_static = float(statics[(name, stiffness, poisson)][probe, 2])
                record = {"stiffness": stiffness, "damping": damping, "poisson_ratio": poisson, "mesh": name}
                record.update(fields)
                record.update(measure(times, top, z_static, rest))
                record["sag_fem_ratio"] = record["sag_m"] / fem_sags(name, poisson)
                # the sideways offset of the top centre at static equilibrium (a lean) [m]
                record["static_lateral_m"] = float(np.hypot(*(statics[(name, stiffness, poisson)][probe, :2] - rest[:2])))
                record["wall_s"] = wall
                runs.append(record)
                if kind == "online":
                    for c in changes:
                        online_changes.append({"mesh": name, "stiffness": stiffness, "damping": damping,
                                               "poisson_ratio": poisson, "transfer": transfer, **c})
                if transfer in (None, "relax") and poisson == 0.25:
                    traces[(stiffness, damping, name)] = (times, top[:, 2])
            bar.update()
    bar.close()

    # across meshes, the FEM reference, outputs
    result = {
        "command": _command_line(args),
        "block": {"side_m": block.side, "density": block.density, "young": block.young,
                  "gravity": block.gravity, "duration_s": block.duration, "probe": "top-face centre",
                  "fixed": "base z = 0"},
        "sample_interval_s": SAMPLE_INTERVAL,
        "band": analysis.BAND,
        "meshes": [{"mesh": n, "n_vertices": int(len(m.vertices)), "n_tets": int(len(m.tets))}
                   for n, m in meshes.items()],
        "integrator_rule": f"the cheaper of {EXPLICIT} and {IMPLICIT_DAMPING} (CG tolerance "
                           f"{IMPLICIT_CG_TOLERANCE:g}), by force passes per simulated second (choose_integrator)",
        "runs": runs,
        "spread": spreads([r for r in runs if "transfer" not in r]),
        "online": online_summary(runs),
        "online_changes": online_changes,
        "fem": fem_comparison({**{k: m for k, m in meshes.items() if parse_mesh_name(k)[0] != "online"}, **static_meshes},
                              statics, block, FemSags({**meshes, **static_meshes}, block),
                              [k for k in POISSON_RULES if k in {r[0] for r in rules}], args.liver, liver_surface),
    }
    figures = write_figures(out, traces, meshes, statics, mesh_names, block)
    result["wall_s"] = time.perf_counter() - started
    text = json.dumps(result, indent=1, allow_nan=False)
    write_text(out / "consistency.json", text)
    if args.json:
        write_text(args.json, text)
    write_markdown(out / "consistency.md", result)
    print(f"consistency study: {len(runs)} runs in {result['wall_s']:.1f} s; wrote {out / 'consistency.json'}, "
          f"{out / 'consistency.md'}" + "".join(f", {f}" for f in figures))
    return 0
