# SPDX-License-Identifier: GPL-3.0-or-later
"""The organ scenario (the paper's section 3 and Fig. 4): a probe indents a liver-sized organ, slides
and leaves, on three models that share the domain and the reference vertices:

- ``low``: the coarse mesh (Mesh_3 of the surface at edge length ``h_coarse``);
- ``high``: the same mesh refined uniformly, with the live mesh's own refinement, to ``h_min``;
- ``multires``: the coarse mesh refined online around the tool (:class:`viscera.ToolRefinement`) to
  ``h_min`` at the contact, coarsened again when the tool has left.

An iteration is one pass of collision detection, refinement (multires only) and one relaxation step
of the stable size the current mesh allows (symplectic Euler). The organ starts at its static
equilibrium under gravity, held along a band of its underside (its ligament).

Python use::

    from viscera.scenario import organ
    result = organ.run("multires", organ.ScenarioOptions(seconds=0.2), out="out/organ")
    curve = organ.tradeoff(organ.ScenarioOptions(seconds=0.5, stiffness="isotropic_fit"),
                           [0.012, 0.009], out="out/tradeoff")   # the comparison at each h_min [m]
"""

from __future__ import annotations

import argparse
import json
import math
import re
import sys
import time
import warnings
from dataclasses import asdict, dataclass, field, replace
from pathlib import Path

import numpy as np

import viscera as vs
from viscera import shapes
from viscera.io import write_text

MODELS = ("low", "high", "multires")
# the trajectory's keyframes at the default 20 s, as fractions of the duration: above, touching,
# deepest, slid, back at the surface, away
_KEYS = (0.0, 0.2, 0.4, 0.7, 0.85, 1.0)
_CONTACT = (0.2, 0.85)  # the contact phase (touching to back at the surface)
_FRAMES = {"approach": 0.15, "deepest": 0.4, "slide": 0.55}


TIP_LENGTH = 0.02  # [m] of the probe's tip


@dataclass
class ScenarioOptions:
    """The scenario's parameters (lengths [m], times [s])."""

    seconds: float = 20.0      # simulated time; the trajectory is time-scaled to it
    h_coarse: float = 0.025    # edge length of the coarse mesh (Mesh_3)
    h_min: float = 0.006       # the finest edge length: high everywhere, multires at the contact
    slope: float = 0.5         # multires' sizing field growth away from the contact [m per m]
    indentation: float = 0.015  # depth of the indentation under the rest surface
    slide: float = 0.04        # length of the slide along x
    band: float = 0.25         # the fixed band: the lowest band * height of the organ (its bed and ligament)
    # the fidelity issue's rule: the same linear elasticity on every mesh (under eq. 2, "van_gelder",
    # the coarse model is 2-3 times too stiff under the probe and the body folds under it)
    stiffness: str = "isotropic_fit"
    damping: str = "paloc"
    # alpha [1/s] of a mass-proportional damping beside the springs' rule (ModelOptions.mass_damping);
    # with damping "none" it is the damping isotropic_fibres can step explicitly (kelvin_voigt's damped
    # explicit step is far too short on the refined organ). 17 /s damps the default block's
    # fundamental mode (13.7 Hz) by a ratio of 0.1
    mass_damping: float = 0.0
    # the step: symplectic_euler at the stable step of the mesh, or implicit_damping (the damping
    # implicit, at the undamped stable step: for kelvin_voigt, whose damped explicit step is short)
    integrator: str = "symplectic_euler"
    poisson: float = 0.25      # the material's Poisson ratio (above 1/4 adds the tets' volume term)
    mesh: str | None = None    # a closed surface file; None: the generated organ
    scale: float = 1.0         # applied to --mesh's coordinates
    allow_self_intersections: bool = False  # mesh a surface whose faces cross (a small fold: a small defect)
    budget: int = 64           # refinement operations per iteration (multires)
    adapt_interval: int = 64   # iterations between the sizing field's passes (multires)
    ring_sweeps: int = 0       # multires: the relaxation of each removal's ring at the tool (ToolRefinement)
    # the probe's square tip, 20 mm long, on a shaft as wide (at least 8 mm). 30 mm, a blunt probe: the
    # contact then spans several of the finest tets at the h_min high can be run at (6-12 mm); a 10 mm
    # tip is narrower than one of them, and the comparison measures which vertex happens to sit on its
    # edges (README, the organ scenario)
    tip_width: float = 0.03
    rounding: float = 0.0      # radius of the probe's rounded edges in the contact (0: sharp boxes)
    frames: dict = field(default_factory=lambda: dict(_FRAMES))


# --- the organ and the trajectory ----------------------------------------------------------------

def organ_surface() -> tuple[np.ndarray, np.ndarray]:
    """A smooth, liver-sized closed surface: about 20 x 15 x 10 cm [m], thick at -x and thin at +x,
    its top arched. (vertices (#V, 3) [m], faces (#F, 3), outward.)"""
    vertices, faces = shapes.icosphere(1.0, 4)
    x, y, z = vertices.T
    out = np.column_stack([0.10 * x, 0.075 * y * (1 - 0.15 * x), 0.05 * z * (1 - 0.4 * x) + 0.015 * (x * x - 0.5)])
    return out, faces


def surface_height(vertices: np.ndarray, faces: np.ndarray, x: float, y: float) -> float:
    """The highest z [m] of the surface over (x, y); raises ValueError if the vertical misses it."""
    a, b, c = (vertices[faces[:, k]] for k in range(3))
    d = (b[:, 0] - a[:, 0]) * (c[:, 1] - a[:, 1]) - (c[:, 0] - a[:, 0]) * (b[:, 1] - a[:, 1])
    with np.errstate(divide="ignore", invalid="ignore"):
        wb = ((x - a[:, 0]) * (c[:, 1] - a[:, 1]) - (c[:, 0] - a[:, 0]) * (y - a[:, 1])) / d
        wc = ((b[:, 0] - a[:, 0]) * (y - a[:, 1]) - (x - a[:, 0]) * (b[:, 1] - a[:, 1])) / d
        hit = (d != 0) & (wb >= 0) & (wc >= 0) & (wb + wc <= 1)
        z = a[:, 2] + wb * (b[:, 2] - a[:, 2]) + wc * (c[:, 2] - a[:, 2])  # (not finite where d = 0: not hit)
    if not hit.any():
        raise ValueError(f"the surface has no point over ({x:.4g}, {y:.4g}) m")
    return float(z[hit].max())


def trajectory(vertices: np.ndarray, faces: np.ndarray, options: ScenarioOptions):
    """The probe's path over a surface (the organ's at rest under gravity): down over the top's middle
    from 3 cm above, touching, to `indentation` under the surface, slid by `slide` along x, back up
    and away. Returns the Trajectory and the touching point [m]."""
    lo, hi = vertices.min(axis=0), vertices.max(axis=0)
    if not hi[0] - lo[0] > options.slide:  # (said as "no point over (x, y)", a point off the body)
        raise ValueError(f"the body is {hi[0] - lo[0]:.3g} m long in x, and the probe slides {options.slide:g} m "
                         f"along the middle of its top: give a larger body (--scale) or surface")
    x0, y0 = (lo[0] + hi[0]) / 2 - options.slide / 2, (lo[1] + hi[1]) / 2
    x1 = x0 + options.slide
    z0, z1 = surface_height(vertices, faces, x0, y0), surface_height(vertices, faces, x1, y0)
    d = options.indentation
    points = [(x0, y0, z0 + 0.03), (x0, y0, z0), (x0, y0, z0 - d), (x1, y0, z1 - d), (x1, y0, z1), (x1, y0, z1 + 0.03)]
    times = [k * options.seconds for k in _KEYS]
    return vs.Trajectory(times, [vs.Pose(p) for p in points]), np.array([x0, y0, z0])


# --- one model ------------------------------------------------------------------------------------

def _surface(options: ScenarioOptions) -> tuple[np.ndarray, np.ndarray]:
    if options.mesh is None:
        return organ_surface()
    from viscera.io import read_surface

    vertices, faces = read_surface(options.mesh)
    return np.asarray(vertices, dtype=float) * options.scale, faces


def _check(options: ScenarioOptions) -> None:
    for name in ("seconds", "h_coarse", "h_min", "indentation", "band", "scale", "tip_width", "slope"):
        value = getattr(options, name)
        if not (math.isfinite(value) and value > 0):
            raise ValueError(f"{name} must be finite and > 0, got {value}")
    # the contact refuses a rounding beyond a box's smallest half extent: the tip's is the smallest
    # (the shaft is at least as wide), checked here before the meshing and the static solve
    most = min(options.tip_width, TIP_LENGTH) / 2
    if not (math.isfinite(options.rounding) and 0 <= options.rounding <= most):
        raise ValueError(f"rounding must be in [0, min(tip_width, tip length {TIP_LENGTH} m) / 2] = [0, {most}] m, "
                         f"got {options.rounding}")
    if not (math.isfinite(options.mass_damping) and 0 <= options.mass_damping <= 1e6):
        raise ValueError(f"mass_damping must be in [0, 1e6] 1/s, got {options.mass_damping}")
    if not options.h_min < options.h_coarse:
        raise ValueError(f"h_min ({options.h_min} m) must be below h_coarse ({options.h_coarse} m)")


@dataclass
class Plan:
    """What the three models share: the coarse mesh, its fixed band, and the probe's path planned on
    the coarse model's static equilibrium under gravity (so the probe meets the surface where it is)."""

    mesh: object                # viscera.TetMesh, the coarse mesh (its vertices: the reference vertices)
    fixed: np.ndarray           # (#V,) bool, the band held
    path: object                # viscera.Trajectory
    contact_rest: np.ndarray    # [m] the rest position of the surface vertex nearest the touching point
    sag: float                  # [m] the largest static displacement of the coarse model


def plan(options: ScenarioOptions, surface=None) -> Plan:
    """Meshes the surface (Mesh_3 at h_coarse), holds the lowest `band` of it, and plans the path."""
    _check(options)
    vertices, faces = surface if surface is not None else _surface(options)
    try:
        mesh = vs.mesh_surface(vertices, faces, options.h_coarse, allow_self_intersections=options.allow_self_intersections)
    except ValueError as error:  # (its edge_length is h_coarse here, and the surface is scaled by `scale`)
        what = f"{options.mesh} (scaled by {options.scale:g})" if options.mesh is not None else "the organ"
        raise ValueError(f"meshing {what} at h_coarse {options.h_coarse:g} m: {error}") from None
    if options.allow_self_intersections:  # (what it allowed, said, as viscera mesh surface says it)
        for message in vs.check_surface(vertices, faces, allow_self_intersections=True):
            warnings.warn(f"{options.mesh or 'the organ'}: {message} (meshed anyway)", vs.MeshWarning, stacklevel=2)
    # the high model refines all of it to h_min (and multires the contact): refused up front where
    # that would be more tets than mesh_surface makes (about 10 per h^3 of volume, at most 5e6)
    volume = float(np.asarray(mesh.tet_volumes()).sum())
    estimate = 10.0 * volume / options.h_min**3
    if estimate > 5e6:
        raise ValueError(f"h_min {options.h_min:g} m would refine the body ({volume:.3g} m^3) to about {estimate:.3g} "
                         f"tets, more than 5e6: use at least {options.h_min * (estimate / 5e6) ** (1 / 3):.3g} m")
    z = mesh.vertices[:, 2]
    fixed = z < z.min() + options.band * (z.max() - z.min())
    model = vs.make_model(mesh, fixed=fixed, material=vs.Material(poisson=options.poisson),
                          stiffness=options.stiffness, damping=options.damping, mass_damping=options.mass_damping)
    state = vs.State(model)
    vs.solve_static(model, state)
    x = np.array(state.positions)
    boundary = mesh.boundary_faces()
    path, touch = trajectory(x, boundary, options)
    nearest = np.unique(boundary)[np.argmin(np.linalg.norm(x[np.unique(boundary)] - touch, axis=1))]
    return Plan(mesh, fixed, path, mesh.vertices[nearest].copy(), float(np.linalg.norm(x - mesh.vertices, axis=1).max()))


class Organ:
    """One model of the scenario, ready to run: the organ at its static equilibrium, its live mesh,
    the probe and (multires) the refinement at it."""

    def __init__(self, kind: str, options: ScenarioOptions, shared: Plan | None = None):
        if kind not in MODELS:
            raise ValueError(f"model must be one of {', '.join(MODELS)}, got {kind!r}")
        _check(options)
        self.kind, self.options = kind, options
        shared = shared if shared is not None else plan(options)
        self.path, self.contact_point = shared.path, shared.contact_rest
        self.model = vs.make_model(shared.mesh, fixed=shared.fixed, material=vs.Material(poisson=options.poisson),
                                   stiffness=options.stiffness, damping=options.damping,
                                   mass_damping=options.mass_damping)
        self.reference_vertices = shared.mesh.vertices.shape[0]
        self.state = vs.State(self.model)
        self.multires = vs.Multiresolution(self.model, [self.state], min_edge_length=0.3 * options.h_min)
        if kind == "high":
            self.multires.adapt(options.h_min, h_max=options.h_min, refine=True, coarsen=False)
        elif kind == "multires":
            # room for the finest mesh the tool makes (770-2915 vertices at h_min 4 mm), so that no change
            # copies a grown array while it holds the model's lock
            self.multires.reserve(4 * self.model.n_vertices, 8 * self.model.n_tets)
        vs.solve_static(self.model, self.state)
        tool = vs.make_probe(shaft_length=0.1, shaft_width=max(0.008, options.tip_width), tip_length=TIP_LENGTH,
                             tip_width=options.tip_width)
        self.interaction = vs.Interaction(self.model, self.state, tool, multires=self.multires,
                                          rounding=options.rounding)
        self.refinement = (vs.ToolRefinement(self.multires, options.h_min, slope=options.slope,
                                             adapt_interval=options.adapt_interval, ring_sweeps=options.ring_sweeps)
                           if kind == "multires" else None)

    def run_until(self, t: float) -> dict:
        """Runs the contact loop (steps, collisions, refinement) until simulated time t [s]; returns its
        record (see :func:`viscera.run_contact_loop`)."""
        return vs.run_contact_loop(self.interaction, self.path, t, refinement=self.refinement,
                                   integrator=self.options.integrator, max_operations=self.options.budget)

    def surface(self):
        """The deformed boundary: positions (#V, 3) [m] and faces (#F, 3) as slots."""
        ids, vertices = self.multires.boundary()
        slots = self.multires.vertex_slots(vertices.reshape(-1)).reshape(-1, 3)
        return np.array(self.state.positions), slots

    def reference_displacements(self, radius: float = 0.03) -> dict[int, np.ndarray]:
        """Displacements [m] of the reference vertices within radius [m] (rest) of the contact point, by id."""
        ids = np.array(self.model.vertex_ids)
        rest = np.array(self.model.rest_positions)
        x = np.array(self.state.positions)
        near = (ids < self.reference_vertices) & (np.linalg.norm(rest - self.contact_point, axis=1) < radius)
        return {int(i): x[k] - rest[k] for k, i in zip(np.flatnonzero(near), ids[near])}


def _concat(parts: list[dict]) -> dict:
    return {key: np.concatenate([p[key] for p in parts]) for key in parts[0]} if parts else {}


def force_samples(record: dict, rate: float = 1000.0) -> np.ndarray:
    """The force on the tool averaged over windows of 1 / rate [s] (a haptic device's period):
    rows (t, fx, fy, fz) [s, N], t the window's centre."""
    t, dt, f = record["time"], record["dt"], record["force"]
    if len(t) == 0:
        return np.zeros((0, 4))
    bins = np.floor(t * rate).astype(np.int64)
    out = []
    for b in np.unique(bins):
        k = bins == b
        w = dt[k] / dt[k].sum()
        out.append([(b + 0.5) / rate, *(w @ f[k])])
    return np.array(out)


def inverted_tets(model, state) -> int:
    """How many of the model's tets have a signed volume <= 0 at the state's positions (folded: a
    spring network does not resist inversion, and tissue under a tool can fold through itself)."""
    x = np.asarray(state.positions)
    p = x[np.asarray(model.tets)]
    e = p[:, 1:] - p[:, :1]
    return int(np.count_nonzero(np.einsum("ti,ti->t", e[:, 0], np.cross(e[:, 1], e[:, 2])) <= 0.0))


def _phase_ms(values_us: np.ndarray) -> dict:
    ms = values_us / 1000.0
    return {"median": float(np.median(ms)), "p99": float(np.percentile(ms, 99))}


def run(kind: str, options: ScenarioOptions, out: str | Path | None = None, *, progress: bool = True,
        shared: Plan | None = None) -> dict:
    """Runs one model of the scenario; writes DIR/summary.json, DIR/phases.png, the frames (PNG and
    .vtu) and DIR/record.npz under `out` (a folder per model: out/kind) when given. Returns the summary
    with the record, the 1 kHz force samples and the frames' reference displacements (keys starting
    with an underscore, not in the JSON)."""
    from tqdm import tqdm

    start = time.perf_counter()
    organ = Organ(kind, options, shared)
    setup_seconds = time.perf_counter() - start
    folder = Path(out) / kind if out is not None else None
    if folder is not None:
        folder.mkdir(parents=True, exist_ok=True)
    frames = sorted((fraction * options.seconds, name) for name, fraction in options.frames.items())
    chunks = np.linspace(0.0, options.seconds, 201)[1:]
    stops = sorted(set([t for t, _ in frames] + list(chunks)))
    parts, displacements, images, inverted = [], {}, {}, []
    bar = tqdm(total=options.seconds, desc=f"organ {kind}", unit="s", file=sys.stderr, disable=not progress,
               bar_format="{l_bar}{bar}| {n:.3g}/{total:.3g} s [{elapsed}<{remaining}]")
    wall = 0.0
    for stop in stops:
        t0 = time.perf_counter()
        parts.append(organ.run_until(stop))
        wall += time.perf_counter() - t0
        bar.update(stop - bar.n)
        inverted.append((stop, inverted_tets(organ.model, organ.state)))
        for t, name in frames:
            if t == stop:
                displacements[name] = organ.reference_displacements()
                if folder is not None:
                    images[name] = _frame(organ, folder, name, t)
    bar.close()
    record = _concat(parts)
    record["inverted_time"] = np.array([t for t, _ in inverted])
    record["inverted_tets"] = np.array([count for _, count in inverted], dtype=np.int64)
    iteration_us = record["collision_us"] + record["refinement_us"] + record["relaxation_us"]
    summary = {
        "model": kind,
        "iterations": int(len(record["time"])),
        "sim_seconds": float(options.seconds),
        "wall_seconds": wall,
        "setup_seconds": setup_seconds,
        "iteration_rate_hz": float(len(record["time"]) / iteration_us.sum() * 1e6),
        "realtime_ratio": float(options.seconds / wall),
        "phase_ms": {name: _phase_ms(record[f"{name}_us"]) for name in ("collision", "refinement", "relaxation")},
        # of the refinement, its longest single hold of the model's or the state's lock per iteration:
        # how long a thread stepping the model beside it would have waited at once
        "locked_ms": {**_phase_ms(record["locked_us"]), "max": float(record["locked_us"].max() / 1000.0)},
        "vertices": {"min": int(record["vertices"].min()), "max": int(record["vertices"].max())},
        "tets": {"min": int(record["tets"].min()), "max": int(record["tets"].max())},
        "dt": {"min": float(record["dt"].min()), "max": float(record["dt"].max())},
        "inverted_tets_max": int(record["inverted_tets"].max()),
        "options": asdict(options),
        "static_sag_m": None if shared is None else shared.sag,
    }
    samples = force_samples(record)
    summary["force_N"] = samples.round(9).tolist()
    if folder is not None:
        write_text(folder / "summary.json", json.dumps(summary, indent=1) + "\n")
        np.savez_compressed(folder / "record.npz", **record)
        _plot_phases(record, folder / "phases.png", kind)
        summary["_files"] = {"summary": str(folder / "summary.json"), "phases": str(folder / "phases.png"), **images}
    summary["_record"], summary["_forces"], summary["_displacements"] = record, samples, displacements
    return summary


# --- comparison -----------------------------------------------------------------------------------

def _contact_mask(t: np.ndarray, seconds: float) -> np.ndarray:
    return (t >= _CONTACT[0] * seconds) & (t <= _CONTACT[1] * seconds)


def _displacement_error(model: dict, high: dict) -> float:
    common = sorted(set(model) & set(high))
    if not common:
        return float("nan")
    a = np.array([model[i] for i in common])
    b = np.array([high[i] for i in common])
    return float(np.linalg.norm(a - b) / np.linalg.norm(b))


def compare(results: dict[str, dict], seconds: float) -> dict:
    """compare.json's content from the three runs' summaries (see :func:`run`)."""
    high = results["high"]
    hf = high["_forces"]
    in_contact = _contact_mask(hf[:, 0], seconds)
    rms_high = float(np.sqrt(np.mean(np.sum(hf[in_contact, 1:] ** 2, axis=1))))

    def rate(summary):
        r = summary["_record"]
        us = r["collision_us"] + r["refinement_us"] + r["relaxation_us"]
        return float(1e6 / np.median(us[_contact_mask(r["time"], seconds)]))

    out = {"high": {"iteration_rate_hz": rate(high), "realtime_ratio": high["realtime_ratio"]}}
    for kind in ("low", "multires"):
        s = results[kind]
        f = s["_forces"]
        n = min(len(f), len(hf))
        diff = f[:n, 1:] - hf[:n, 1:]
        mask = in_contact[:n]
        out[kind] = {
            "iteration_rate_hz": rate(s),
            "iteration_rate_ratio": rate(s) / rate(high),
            "realtime_ratio": s["realtime_ratio"],
            "force_rms_error_rel": float(np.sqrt(np.mean(np.sum(diff[mask] ** 2, axis=1))) / rms_high),
            "displacement_error_rel": _displacement_error(s["_displacements"].get("deepest", {}),
                                                          high["_displacements"].get("deepest", {})),
            "collision_refinement_share": _share(s, seconds),
            "inverted_tets_max": s["inverted_tets_max"],
        }
    out["high"]["collision_refinement_share"] = _share(high, seconds)
    out["high"]["inverted_tets_max"] = high["inverted_tets_max"]
    return out


def _write_comparison(results: dict[str, dict], seconds: float, out: Path) -> dict:
    """compare.json and forces.png in `out`; returns the comparison."""
    comparison = compare(results, seconds)
    out.mkdir(parents=True, exist_ok=True)
    write_text(out / "compare.json", json.dumps(comparison, indent=1) + "\n")
    _plot_forces(results, out / "forces.png")
    return comparison


def tradeoff(options: ScenarioOptions, h_mins, out: str | Path, *, progress: bool = True,
             shared: Plan | None = None) -> dict:
    """The trade-off over the finest edge length: the comparison (:func:`compare`) at each h_min [m]
    of `h_mins`. The low model does not depend on h_min and runs once (out/low); high and multires run
    per value in out/h_min_<mm>mm/, each with its compare.json and forces.png. Writes out/tradeoff.json
    (returned: a row per h_min, its compare.json's content with the models' vertex ranges) and out/tradeoff.png (force error and collision + refinement share against the
    iteration-rate ratio)."""
    out = Path(out)
    # (planned at the finest: its size is checked there; the plan does not depend on h_min otherwise)
    shared = shared if shared is not None else plan(replace(options, h_min=float(min(h_mins))))
    low = run("low", options, out, progress=progress, shared=shared)
    rows = []
    for h in sorted(h_mins, reverse=True):
        at = replace(options, h_min=float(h))
        folder = out / f"h_min_{1000 * h:g}mm"
        results = {"low": low, **{kind: run(kind, at, folder, progress=progress, shared=shared)
                                  for kind in ("high", "multires")}}
        rows.append({"h_min": float(h), "folder": str(folder),
                     "vertices": {kind: results[kind]["vertices"] for kind in ("high", "multires")},
                     **_write_comparison(results, options.seconds, folder)})
    curve = {"seconds": options.seconds, "h_coarse": options.h_coarse, "slope": options.slope,
             "stiffness": options.stiffness, "poisson": options.poisson, "damping": options.damping,
             "mass_damping": options.mass_damping, "integrator": options.integrator, "mesh": options.mesh, "runs": rows}
    write_text(out / "tradeoff.json", json.dumps(curve, indent=1) + "\n")
    _plot_tradeoff(curve, out / "tradeoff.png")
    return curve


def _share(summary: dict, seconds: float) -> float:
    """(collision + refinement) / iteration time over the contact phase."""
    r = summary["_record"]
    m = _contact_mask(r["time"], seconds)
    cr = (r["collision_us"][m] + r["refinement_us"][m]).sum()
    return float(cr / (cr + r["relaxation_us"][m].sum()))


# --- figures --------------------------------------------------------------------------------------

def _plot_phases(record: dict, path: Path, kind: str) -> None:
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    t = record["time"]
    bins = np.linspace(t.min(), t.max() + 1e-12, 201)
    which = np.digitize(t, bins) - 1
    centres = (bins[:-1] + bins[1:]) / 2
    fig, ax = plt.subplots(figsize=(8, 4.2))
    stacks = []
    for name in ("collision", "refinement", "relaxation"):
        v = record[f"{name}_us"] / 1000.0
        stacks.append([np.median(v[which == b]) if np.any(which == b) else np.nan for b in range(len(centres))])
    ax.stackplot(centres, *stacks, labels=["collision detection", "refinement", "relaxation"],
                 colors=["tab:orange", "tab:green", "tab:blue"], alpha=0.85)
    ax.set_xlabel("simulated time [s]")
    ax.set_ylabel("time per iteration [ms] (median per bin)")
    ax.set_title(f"organ scenario, {kind} model: time per iteration by phase")
    twin = ax.twinx()
    twin.plot(t, record["vertices"], color="k", lw=0.8, label="vertices")
    twin.set_ylabel("vertices")
    ax.legend(loc="upper left", fontsize=8)
    fig.tight_layout()
    fig.savefig(path, dpi=110)
    plt.close(fig)


def _frame(organ: Organ, folder: Path, name: str, t: float) -> str:
    """A rendered frame (PNG) and the tet mesh (.vtu, ParaView) at this moment."""
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt
    from mpl_toolkits.mplot3d.art3d import Poly3DCollection

    from viscera.io import write_mesh

    x, faces = organ.surface()
    rest = np.array(organ.model.rest_positions)
    u = np.linalg.norm(x - rest, axis=1)
    # the rest mesh with the displacement (ParaView: Warp By Vector shows the deformed body)
    write_mesh(folder / f"frame_{name}.vtu", (rest, np.array(organ.model.tets)),
               point_data={"displacement": x - rest, "vertex_id": np.array(organ.model.vertex_ids).astype(float)})
    fig = plt.figure(figsize=(6.4, 5.2))
    ax = fig.add_subplot(projection="3d")
    tri = x[faces]
    colour = plt.cm.viridis(np.clip(u[faces].mean(axis=1) / max(organ.options.indentation, 1e-12), 0, 1))
    ax.add_collection3d(Poly3DCollection(tri, facecolors=colour, edgecolors=(0, 0, 0, 0.25), linewidths=0.2))
    tool = organ.interaction.tool
    for b in range(len(tool.boxes)):
        box = tool.world_box(b)
        corners = np.array([box.corner(k) for k in range(8)])
        for k in range(8):
            for a in range(3):
                if not k & (1 << a):
                    p, q = corners[k], corners[k | (1 << a)]
                    ax.plot(*zip(p, q), color="crimson", lw=1.2)
    lo, hi = x.min(axis=0), x.max(axis=0)
    centre, half = (lo + hi) / 2, (hi - lo).max() / 2
    ax.set_xlim(centre[0] - half, centre[0] + half)
    ax.set_ylim(centre[1] - half, centre[1] + half)
    ax.set_zlim(centre[2] - half, centre[2] + half)
    ax.view_init(elev=28, azim=-60)
    ax.set_title(f"{organ.kind}: {name}, t = {t:.3g} s, {organ.model.n_vertices} vertices", fontsize=9)
    ax.set_xlabel("x [m]"), ax.set_ylabel("y [m]"), ax.set_zlabel("z [m]")
    path = folder / f"frame_{name}.png"
    fig.savefig(path, dpi=100)
    plt.close(fig)
    return str(path)


def _plot_forces(results: dict[str, dict], path: Path) -> None:
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    fig, ax = plt.subplots(figsize=(8, 4))
    for kind, colour in (("low", "tab:red"), ("multires", "tab:blue"), ("high", "k")):
        f = results[kind]["_forces"]
        ax.plot(f[:, 0], np.linalg.norm(f[:, 1:], axis=1), color=colour, lw=1.0, label=kind)
    ax.set_xlabel("simulated time [s]")
    ax.set_ylabel("|force on the tool| [N] (1 ms means)")
    ax.set_title("organ scenario: the haptic force of the three models")
    ax.legend()
    fig.tight_layout()
    fig.savefig(path, dpi=110)
    plt.close(fig)


def _plot_tradeoff(curve: dict, path: Path) -> None:
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    rows = curve["runs"]
    rate = [r["multires"]["iteration_rate_ratio"] for r in rows]
    fig, ax = plt.subplots(figsize=(7, 4.2))
    ax.plot(rate, [100 * r["multires"]["force_rms_error_rel"] for r in rows], "o-", color="tab:blue",
            label="multires force error")
    ax.plot(rate, [100 * r["multires"]["displacement_error_rel"] for r in rows], "s--", color="tab:green",
            label="multires displacement error")
    ax.plot(rate, [100 * r["multires"]["collision_refinement_share"] for r in rows], "^:", color="tab:orange",
            label="collision + refinement share")
    ax.plot([r["low"]["iteration_rate_ratio"] for r in rows], [100 * r["low"]["force_rms_error_rel"] for r in rows],
            "x", color="tab:red", label="low force error")
    for r, x in zip(rows, rate):
        ax.annotate(f"{1000 * r['h_min']:g} mm", (x, 100 * r["multires"]["force_rms_error_rel"]),
                    textcoords="offset points", xytext=(4, 4), fontsize=8)
    ax.axhline(5, color="grey", lw=0.6, ls=":")
    ax.set_xscale("log")
    ax.set_xlabel("iteration rate / high's at the same h_min (contact phase, medians)")
    ax.set_ylabel("% (against high)")
    ax.set_title(f"organ scenario: the trade-off over the finest edge length ({curve['stiffness']}, "
                 f"slope {curve['slope']:g})")
    ax.legend(fontsize=8)
    fig.tight_layout()
    fig.savefig(path, dpi=110)
    plt.close(fig)


# --- the command ----------------------------------------------------------------------------------

def add_arguments(parser: argparse.ArgumentParser) -> None:
    from viscera.bench_refine import step_rule
    from viscera.cli import integer, number, output_file, output_folder
    from viscera.study.consistency import DAMPING_RULES

    def lengths(text: str) -> tuple[float, ...]:
        parse = number(1e-6, 10, " m")
        values = tuple(parse(item) for item in text.split(","))
        if len(set(values)) != len(values):
            raise argparse.ArgumentTypeError(f"{text!r}: a value is repeated")
        return values

    parser.add_argument("--model", choices=MODELS, help="the model to run (or --compare for all three)")
    parser.add_argument("--compare", action="store_true", help="run low, high and multires; write compare.json")
    parser.add_argument("--mesh", type=str, help="a closed surface (.obj .stl .off .ply) instead of the generated organ")
    parser.add_argument("--scale", type=number(1e-9, 1e9), help="scale of --mesh's coordinates (default 1)")
    parser.add_argument("--allow-self-intersections", action="store_true",
                        help="mesh a --mesh whose faces cross (as viscera mesh surface does)")
    parser.add_argument("--seconds", type=number(1e-6, 1e5, "s"), default=20.0, help="simulated time [s] (default 20)")
    parser.add_argument("--h-coarse", type=number(1e-6, 10, "m"), default=0.025, help="coarse edge length [m]")
    parser.add_argument("--h-min", type=lengths, default=(0.006,),
                        help="finest edge length [m] (default 0.006); with --compare, a comma-separated list "
                             "makes the trade-off curve over it (tradeoff.json, tradeoff.png)")
    parser.add_argument("--slope", type=number(0.0, 10.0), default=ScenarioOptions.slope,
                        help=f"multires' sizing field: the edge length grows by this many metres per metre away "
                             f"from the contact (default {ScenarioOptions.slope:g}; smaller keeps more of the body "
                             f"fine: closer to high, and slower)")
    parser.add_argument("--ring-sweeps", type=integer(0, 1000), default=ScenarioOptions.ring_sweeps,
                        help="multires: Gauss-Seidel sweeps relaxing each removal's ring at the tool (default 0; "
                             "relaxed with the contact ignored, rings move towards the smoothed accelerations "
                             "of the region the tool deforms)")
    parser.add_argument("--stiffness", type=step_rule, default=(ScenarioOptions.stiffness, 0.25),
                        help="stiffness rule, optionally :POISSON (default isotropic_fit, which matches linear "
                             "elasticity on every mesh; van_gelder: the paper's eq. 2)")
    parser.add_argument("--rounding", type=number(0.0, 0.05, " m", low_included=True), default=0.0,
                        help="radius [m] of the probe's rounded edges in the contact, at most half the tip's width "
                             "and half its 20 mm length (default 0: sharp)")
    parser.add_argument("--tip-width", type=number(1e-4, 0.1, " m"), default=ScenarioOptions.tip_width,
                        help=f"side [m] of the probe's square tip (default {ScenarioOptions.tip_width:g})")
    parser.add_argument("--damping", choices=DAMPING_RULES, default="paloc", help="damping rule (default paloc)")
    parser.add_argument("--mass-damping", type=number(0.0, 1e6, " 1/s", low_included=True), default=0.0, metavar="ALPHA",
                        help="alpha [1/s] of a mass-proportional damping beside --damping (default 0); "
                             "isotropic_fibres with --damping none --mass-damping 17 steps at the undamped "
                             "stable step (17 /s: damping ratio 0.1 at the default block's 13.7 Hz)")
    parser.add_argument("--integrator", choices=("symplectic_euler", "implicit_damping", "implicit_euler"),
                        default="symplectic_euler",
                        help="the step (default symplectic_euler; implicit_damping for kelvin_voigt damping, "
                             "whose damped explicit step is short)")
    parser.add_argument("--out", type=output_folder, required=True, help="folder for the results")
    parser.add_argument("--json", type=output_file, help="also write the summary (or comparison) here")
    parser.add_argument("--quiet", action="store_true", help="no progress bar")


# ScenarioOptions' names -> the flags of `viscera scenario organ` (in its messages)
_FLAGS = {"h_min": "--h-min", "h_coarse": "--h-coarse", "rounding": "--rounding", "tip_width": "--tip-width",
          "mass_damping": "--mass-damping", "seconds": "--seconds", "slope": "--slope"}


def outputs(args: argparse.Namespace) -> list[Path]:
    """What the command writes into --out: a folder per model run (and per h_min of a trade-off) and
    the comparison's files (a --json among them would be overwritten)."""
    out = Path(args.out)
    folders = [out / kind for kind in (MODELS if args.compare else (args.model,)) if kind is not None]
    if len(args.h_min) > 1:
        folders += [out / f"h_min_{1000 * h:g}mm" for h in args.h_min]
    return folders + [out / name for name in ("compare.json", "forces.png", "tradeoff.json", "tradeoff.png")]


def main_run(args: argparse.Namespace) -> int:
    from viscera.cli import UserError, _first_line

    if args.compare == (args.model is not None):
        raise UserError("give either --model {low,high,multires} or --compare")
    if len(args.h_min) > 1 and not args.compare:
        raise UserError("several --h-min values (a trade-off curve) need --compare")
    if args.mesh is not None and not Path(args.mesh).is_file():
        raise UserError(f"--mesh {args.mesh}: no such file")
    for flag, given in (("--scale", args.scale is not None), ("--allow-self-intersections", args.allow_self_intersections)):
        if given and args.mesh is None:  # (the generated organ is in metres and does not cross itself: ignored, then recorded)
            raise UserError(f"{flag} applies to a --mesh, and none is given")
    options = ScenarioOptions(seconds=args.seconds, h_coarse=args.h_coarse, h_min=args.h_min[0], mesh=args.mesh,
                              scale=1.0 if args.scale is None else args.scale,
                              allow_self_intersections=args.allow_self_intersections,
                              stiffness=args.stiffness[0], poisson=args.stiffness[1], damping=args.damping,
                              mass_damping=args.mass_damping, integrator=args.integrator, slope=args.slope,
                              rounding=args.rounding, tip_width=args.tip_width, ring_sweeps=args.ring_sweeps)
    try:
        for h in args.h_min:
            _check(replace(options, h_min=h))
        # (its size checked at the finest value: a later absurd one ran on, its memory growing)
        shared = plan(replace(options, h_min=min(args.h_min)))
    except ValueError as error:  # the options' names as the command's flags
        raise UserError(re.sub(r"\b(" + "|".join(_FLAGS) + r")\b", lambda m: _FLAGS[m.group(1)], _first_line(error))) from None
    out = Path(args.out)
    if len(args.h_min) > 1:
        curve = tradeoff(options, args.h_min, out, progress=not args.quiet, shared=shared)
        for row in curve["runs"]:
            print(f"h_min {1000 * row['h_min']:5.2f} mm: high {row['vertices']['high']['max']} vertices; multires "
                  f"x{row['multires']['iteration_rate_ratio']:.3g}, force error "
                  f"{100 * row['multires']['force_rms_error_rel']:.1f} % (low {100 * row['low']['force_rms_error_rel']:.1f} %), "
                  f"share {100 * row['multires']['collision_refinement_share']:.1f} %")
        print(f"trade-off: {out / 'tradeoff.json'}, {out / 'tradeoff.png'}")
        if args.json is not None:
            write_text(args.json, json.dumps(curve, indent=1) + "\n")
        return 0
    kinds = MODELS if args.compare else (args.model,)
    results = {kind: run(kind, options, out, progress=not args.quiet, shared=shared) for kind in kinds}
    for kind, s in results.items():
        print(f"{kind:9s} {s['iterations']:8d} iterations, {s['iteration_rate_hz']:9.1f} it/s, "
              f"realtime x{s['realtime_ratio']:.3g}, vertices {s['vertices']['min']}-{s['vertices']['max']}: "
              f"{out / kind}")
    written = {kind: {k: v for k, v in s.items() if not k.startswith("_")} for kind, s in results.items()}
    if args.compare:
        comparison = _write_comparison(results, options.seconds, out)
        for kind in ("low", "multires"):
            c = comparison[kind]
            print(f"{kind:9s} vs high: iteration rate x{c['iteration_rate_ratio']:.3g}, force error "
                  f"{100 * c['force_rms_error_rel']:.1f} %, displacement error {100 * c['displacement_error_rel']:.1f} %")
        print(f"comparison: {out / 'compare.json'}, {out / 'forces.png'}")
        written = comparison
    if args.json is not None:
        write_text(args.json, json.dumps(written if args.compare else written[args.model], indent=1) + "\n")
    return 0
