# SPDX-License-Identifier: GPL-3.0-or-later
"""viscera: real-time soft-tissue deformation with a volumetric mass-spring model.

SI units everywhere: metres, kilograms, seconds, newtons, pascals.

Typical use::

    import viscera as vs
    mesh = vs.box(8, side=0.1)
    model = vs.make_model(mesh, material=vs.Material(density=1000.0, young=3e4),
                          fixed=lambda x: x[:, 2] < 1e-9)
    state = vs.State(model)
    vs.step(model, state, vs.StepOptions(dt="auto"), n=1000)

Arrays of a model and a state (``model.masses``, ``state.positions``, ...) are views of the engine's
memory, without copies: writing ``state.positions`` moves the body. They behave like numpy arrays
(indexing, arithmetic, numpy functions, the buffer protocol) and convert with ``np.asarray``. After a
topology change (``change_mesh``) the earlier views are stale: every use of one raises
:class:`StaleViewError`, and their memory is never the live state's again.

Calls on one model and its states are safe from any thread: the engine serialises them (see the
README's "Threads" section). Bad input raises ``ValueError``; a step whose values blow up raises
:class:`DivergenceError`; Ctrl-C stops a long call with ``KeyboardInterrupt``.
"""

from __future__ import annotations

import warnings

import numpy as np
from numpy.lib.mixins import NDArrayOperatorsMixin

from ._viscera import (
    ContactOptions,
    DelaunayReproduction,
    DivergenceError,
    Energy,
    Material,
    Model,
    ModelOptions,
    Scales,
    StaleViewError,
    State,
    StaticInfo,
    StaticOptions,
    StepInfo,
    StepOptions,
    TetMesh,
    TetQuality,
    Obb,
    Pose,
    Tool,
    Trajectory,
    Twist,
    _ArrayView,
    box,
    _change_mesh,
    check_mesh,
    check_surface,
    combined,
    copy_state,
    delaunay_reproduction,
    distance,
    enclosed_volume,
    intersection_points,
    make_grasper,
    make_probe,
    mesh_surface,
    overlaps,
    tool_distance,
    mesh_warnings,
    energy,
    radius_edge_ratio,
    dihedral_angles_deg,
    circumcentre,
    reference_scales,
    relax_vertices,
    renumber,
    reset,
    simulate,
    solve_static,
    stable_dt,
    step,
    tet_quality,
)
from ._viscera import make_model as _make_model

__all__ = [
    "DivergenceError", "Energy", "Material", "MeshWarning", "Model", "ModelOptions", "Scales", "StaleViewError",
    "State", "StaticInfo", "StaticOptions", "StepInfo", "StepOptions", "TetMesh", "View", "box", "change_mesh",
    "check_mesh", "combined", "copy_state", "enclosed_volume", "energy", "make_model", "mesh_warnings",
    "reference_scales", "relax_vertices", "renumber", "reset", "simulate", "solve_static", "stable_dt", "step", "Multiresolution",
    "apply_change", "NO_ID",
    # surface meshing and tet quality
    "DelaunayReproduction", "TetQuality", "check_surface", "delaunay_reproduction", "mesh_surface",
    "radius_edge_ratio", "tet_quality", "dihedral_angles_deg", "circumcentre",
    # instruments and the split step of a tissue and a tool
    "ContactOptions", "Interaction", "Obb", "distance", "Pose", "Tool", "Trajectory", "Twist", "intersection_points",
    "make_grasper", "make_probe", "overlaps", "tool_distance", "ToolRefinement", "run_contact_loop", "SurfaceTree",
    "default_scales",
]

__version__ = "0.1.0"


class MeshWarning(UserWarning):
    """A mesh that is valid but probably not what was meant (a crack, a piece that nothing holds)."""


class View(_ArrayView, NDArrayOperatorsMixin):
    """A model's or a state's array in the engine's memory, checked on every use.

    Indexing, assignment, arithmetic (numpy ufuncs), numpy functions, ``np.asarray``, the buffer
    protocol (``memoryview``), iteration and the methods of numpy arrays (``.sum()``, ``.copy()``,
    ``.shape``, ...) work as on a numpy array, after a check that raises :class:`StaleViewError` once
    the owner's topology changed. Basic slices are views again; other results are plain arrays.
    ``np.asarray(view)`` is a plain numpy array over the same memory: it is not checked, but after a
    mesh change it keeps the old memory, never the live state's. ``view.copy()`` (and ``copy.copy``,
    ``tolist``, pickling) takes its copy under the owner's lock: a consistent picture even while
    another thread steps the state, which ``np.array(view)`` is not.
    """

    __slots__ = ()

    def _array(self) -> np.ndarray:
        return np.asarray(memoryview(self))  # the buffer export checks the view

    def __array__(self, dtype=None, copy=None):
        array = self._array()
        if dtype is not None and np.dtype(dtype) != array.dtype:
            return array.astype(dtype)
        return array.copy() if copy else array

    def __array_ufunc__(self, ufunc, method, *inputs, out=None, **kwargs):
        inputs = tuple(x._array() if isinstance(x, View) else x for x in inputs)
        if out is not None:
            kwargs["out"] = tuple(x._array() if isinstance(x, View) else x for x in out)
        result = getattr(ufunc, method)(*inputs, **kwargs)
        # in-place arithmetic (a += b) hands back the view itself
        if out is not None and len(out) == 1 and isinstance(out[0], View):
            return out[0]
        return result

    def __getitem__(self, key):
        array = self._array()
        result = array[key]
        # basic slices share the memory: views again; fancy indexing copies: plain arrays
        if isinstance(result, np.ndarray) and result.size and np.may_share_memory(result, array):
            offset = result.__array_interface__["data"][0] - self._address
            return View(self, offset, list(result.shape), list(result.strides))
        return result

    def __setitem__(self, key, value):
        self._array()[key] = value

    def __getattr__(self, name):
        # numpy's attributes and methods (shape, dtype, sum, fill, tobytes, ...), after the check;
        # special names are not forwarded (numpy looks some up and must find them missing)
        if name.startswith("__") and name.endswith("__"):
            raise AttributeError(name)
        return getattr(self._array(), name)

    def __dir__(self):
        return sorted(set(super().__dir__()) | set(dir(np.ndarray)))

    def __len__(self):
        return len(self._array())

    def __iter__(self):
        return iter(self._array())

    def __contains__(self, value):
        return value in self._array()

    def __bool__(self):
        return bool(self._array())

    def copy(self, order="C"):
        return self._copy() if order in ("C", "K", "A") else self._copy().copy(order=order)

    def tolist(self):
        return self._copy().tolist()

    def __copy__(self):
        return self._copy()

    def __deepcopy__(self, memo):
        return self._copy()

    def __reduce__(self):
        return (np.array, (self._copy(),))

    def __repr__(self):
        if self.stale:
            return f"<stale view of {self._what}>"
        return repr(self._array())

    def __str__(self):
        return str(self._array())


def _view_property(what: str, doc: str, writable: bool) -> property:
    def get(self):
        return View(self, what)

    def set(self, value):
        # assignment copies into the engine's memory (a += b assigns the view to itself: nothing to do)
        if isinstance(value, View) and value._address == View(self, what)._address and not value.stale:
            return
        shape = (self.n_vertices, 3)
        array = np.ascontiguousarray(value, dtype=np.float64)
        if array.shape != shape:
            raise ValueError(f"{what} has shape {shape}, got an array of shape {array.shape}")
        self._assign(what, array)

    return property(get, set if writable else None, doc=doc)


# model arrays (read-only views)
for _name, _doc in {
    "rest_positions": "(#V, 3) rest positions [m]",
    "masses": "(#V,) vertex masses [kg], eq. 1: m_i = D sum_j V_j / 4",
    "inverse_masses": "(#V,) inverse masses [1/kg], 0 for fixed vertices",
    "fixed": "(#V,) uint8, 1 where the vertex is held at rest",
    "vertex_ids": "(#V,) uint64 persistent vertex ids (survive mesh changes)",
    "tets": "(#T, 4) vertex indices of the tets",
    "tet_ids": "(#T,) uint64 persistent tet ids (survive mesh changes, never reused)",
    "spring_ids": "(#S,) uint64 persistent spring ids (survive mesh changes, never reused)",
    "tet_volumes": "(#T,) tet volumes [m^3]",
    "springs": "(#S, 2) vertex indices of the springs (unique tet edges), i < j",
    "rest_lengths": "(#S,) spring rest lengths [m]",
    "stiffness": "(#S,) spring stiffness k [N/m]",
    "damping": "(#S,) spring damping c [N s/m]",
    "tet_edge_stiffness": "(#T, 6) each tet's share [N/m] of the springs on its edges (corners 01 02 03 12 13 23), "
                          "under isotropic_fit; (0, 6) otherwise",
    "feature_stiffness": "(#T, 7) stiffness [N/m] of each tet's feature springs: the heights of corners 0-3 over "
                         "their faces (q = 6 V / |a x b|), then the distances between the opposite edges 01|23, "
                         "02|13, 03|12, each along its material line (q = |F n| for the deformation gradient F and "
                         "the rest common perpendicular n of length q0) (isotropic_fit; (0, 7) otherwise)",
    "feature_lengths": "(#T, 7) rest lengths [m] of the feature springs (isotropic_fit; (0, 7) otherwise)",
    "fibre_stiffness": "(#T, 6) stiffness [J] of each tet's fibres, energy s (|F n| - 1)^2 / 2 for its deformation "
                       "gradient F along the 6 axes n of an icosahedron, 2.5 mu V each (isotropic_fibres; (0, 6) "
                       "otherwise)",
    "rest_frames": "(#T, 9) the inverse [1/m] of each tet's rest edge matrix [x1 - x0, x2 - x0, x3 - x0], "
                   "row-major, so that F = Ds G (isotropic_fit and isotropic_fibres; (0, 9) otherwise)",
    "fit_residuals": "(#T,) |C_T - C| / |C| of each tet's tensor against the isotropic one (isotropic_fit and "
                     "isotropic_fibres, ~1e-16 there; empty otherwise): 0 where the fit is exact",
}.items():
    setattr(Model, _name, _view_property(_name, _doc, writable=False))

# state arrays (writable views; assigning an array copies it in)
for _name, _doc in {
    "positions": "(#V, 3) positions [m] (writable)",
    "velocities": "(#V, 3) velocities [m/s] (writable)",
    "external_forces": "(#V, 3) external point forces [N], applied every step until changed (writable)",
}.items():
    setattr(State, _name, _view_property(_name, _doc, writable=True))


def _fixed_indices(fixed, rest_positions: np.ndarray) -> np.ndarray:
    """Indices from None, an index list, a (#V,) bool mask, or a callable on (#V, 3) rest positions.

    Integers are always vertex indices, each once: a 0/1 integer array is refused, whatever its
    length, rather than guessed at (it repeats 0 or 1)."""
    n = len(rest_positions)
    if fixed is None:
        return np.zeros(0, dtype=np.int64)
    if callable(fixed):
        fixed = fixed(np.array(rest_positions))
    arr = np.asarray(fixed)
    if arr.dtype == bool:
        if arr.shape != (n,):
            raise ValueError(f"fixed mask has shape {arr.shape}, expected ({n},)")
        return np.flatnonzero(arr)
    if arr.size and not np.issubdtype(arr.dtype, np.integer):
        raise ValueError(f"fixed must be integers (vertex indices), a bool mask or a callable, got {arr.dtype} values")
    arr = arr.ravel()
    if arr.size > 2 and len(np.unique(arr)) < arr.size and set(np.unique(arr).tolist()) <= {0, 1}:
        raise ValueError(f"fixed looks like a 0/1 mask of integers (length {arr.size}; the mesh has {n} vertices): "
                         "pass a bool mask of length #V, or vertex indices")
    return arr


def default_scales(mesh: TetMesh, options: ModelOptions) -> Scales:
    """Scales of the constant and inverse_length rules on the documented reference mesh: the n = 4
    box filling the mesh's bounding cube (side = its largest extent [m]): constant_stiffness [N/m],
    inverse_length_coefficient [N], constant_damping [N s/m]."""
    vertices = np.asarray(mesh.vertices)
    side = float(np.max(vertices.max(axis=0) - vertices.min(axis=0)))
    if not np.isfinite(side) or side <= 0.0:
        raise ValueError(f"mesh has a degenerate bounding box (largest extent {side} m)")
    return reference_scales(box(4, side=side), options)


def make_model(mesh: TetMesh, options: ModelOptions | None = None, *, fixed=None, **fields) -> Model:
    """Builds the model of a mesh.

    ``options`` (a ModelOptions) or keyword fields of ModelOptions set the material, the rules by name
    (``stiffness="van_gelder"``, ``damping="paloc"``), their scales, ``mass_damping`` (alpha [1/s] of a
    mass-proportional damping beside the springs' rule, 0 by default), ``gravity`` [m/s^2] and ``fixed``:
    vertex indices, a (#V,) bool mask, or a callable taking the (#V, 3) rest positions [m] and returning
    a mask. Scales that the constant and inverse_length rules need and that are not given default to
    :func:`default_scales`. Raises ValueError on bad input (see :func:`check_mesh`); issues a
    :class:`MeshWarning` for a mesh that is valid but suspicious (coincident vertices, pieces that no
    fixed vertex holds).
    """
    opts = ModelOptions() if options is None else ModelOptions(options)
    for key, value in fields.items():
        if key.startswith("_") or not hasattr(opts, key):
            raise ValueError(f"unknown model option '{key}'")
        setattr(opts, key, value)
    if fixed is not None:
        opts.fixed = _fixed_indices(fixed, mesh.vertices)
    needs = (
        (opts.stiffness == "constant" and opts.constant_stiffness == 0.0)
        or (opts.stiffness == "inverse_length" and opts.inverse_length_coefficient == 0.0)
        or (opts.damping == "constant" and opts.constant_damping == 0.0)
    )
    if needs:
        scales = default_scales(mesh, opts)
        if opts.constant_stiffness == 0.0:
            opts.constant_stiffness = scales.constant_stiffness
        if opts.inverse_length_coefficient == 0.0:
            opts.inverse_length_coefficient = scales.inverse_length_coefficient
        if opts.constant_damping == 0.0:
            opts.constant_damping = scales.constant_damping
    model = _make_model(mesh, opts)  # raises on the errors of check_mesh
    for message in mesh_warnings(mesh, opts.fixed):
        warnings.warn(message, MeshWarning, stacklevel=2)
    return model

def change_mesh(model: Model, state: State, mesh: TetMesh, sources, weights) -> None:
    """Replaces the model's mesh; new vertex v takes sum_a weights[v, a] * old[sources[v, a]] (sources
    < 0 unused). Every earlier array view of the model and state becomes stale. Raises ValueError on
    bad input (see :func:`check_mesh`); issues a :class:`MeshWarning`, as :func:`make_model` does, for a
    new mesh that is valid but suspicious (coincident vertices, pieces that no fixed vertex holds)."""
    _change_mesh(model, state, mesh, sources, weights)
    fixed = np.flatnonzero(np.asarray(model.fixed)).astype(np.int32)
    for message in mesh_warnings(mesh, fixed):  # (make_model warned of such a mesh, change_mesh did not)
        warnings.warn(message, MeshWarning, stacklevel=2)


from .multires import NO_ID, Multiresolution, apply_change  # noqa: E402  (uses the names above)
from .interaction import Interaction, ToolRefinement, run_contact_loop  # noqa: E402
from .surface_tree import SurfaceTree  # noqa: E402

# submodules imported on first use (``vs.io.read_mesh`` after ``import viscera as vs``), as scipy's are:
# viscera.io imports meshio, the study and the scenario matplotlib, which the core does not need
_SUBMODULES = ("io", "study", "scenario", "shapes", "plots")


def __getattr__(name):
    if name in _SUBMODULES:
        import importlib

        return importlib.import_module(f"{__name__}.{name}")
    raise AttributeError(f"module {__name__!r} has no attribute {name!r}")


def __dir__():
    # the API and the submodules, not the imports behind them (np, warnings, ...)
    return sorted(set(__all__) | set(_SUBMODULES) | {"__version__"})
