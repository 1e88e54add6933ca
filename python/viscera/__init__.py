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

Arrays of a model and a state (``model.masses``, ``state.positions``, ...) are numpy views of the
engine's memory, without copies: writing ``state.positions`` moves the body. After a topology change
(``change_mesh``) the earlier views are stale: using one raises :class:`StaleViewError` (their memory
stays valid, so nothing reads freed memory even through a plain ``np.asarray`` of them).
"""

from __future__ import annotations

import numpy as np

from ._viscera import (
    Energy,
    Material,
    Model,
    ModelOptions,
    Scales,
    State,
    StaticInfo,
    StaticOptions,
    StepInfo,
    StepOptions,
    TetMesh,
    box,
    change_mesh,
    combined,
    enclosed_volume,
    energy,
    reference_scales,
    reset,
    simulate,
    solve_static,
    stable_dt,
    step,
)
from ._viscera import make_model as _make_model

__all__ = [
    "Energy", "Material", "Model", "ModelOptions", "Scales", "StaleViewError", "State", "StaticInfo",
    "StaticOptions", "StepInfo", "StepOptions", "TetMesh", "View", "box", "change_mesh", "combined",
    "enclosed_volume", "energy", "make_model", "reference_scales", "reset", "simulate", "solve_static",
    "stable_dt", "step",
]

__version__ = "0.1.0"


class StaleViewError(RuntimeError):
    """An array view used after the topology of its model changed."""


class View(np.ndarray):
    """A numpy array over engine memory that raises :class:`StaleViewError` once its topology is gone.

    Indexing, assignment, arithmetic (ufuncs), numpy functions, printing, iteration and copies check
    the view first. Results of arithmetic are plain arrays; slices are views again.
    """

    def __array_finalize__(self, obj):
        self._owner = getattr(obj, "_owner", None)
        self._version = getattr(obj, "_version", None)
        self._what = getattr(obj, "_what", "array")

    def _check(self):
        owner = self._owner
        if owner is not None and owner.topology_version != self._version:
            raise StaleViewError(
                f"this view of {self._what} was taken before the mesh changed (topology version "
                f"{self._version}, now {owner.topology_version}): read the attribute again"
            )

    def _plain(self):
        self._check()
        return self.view(np.ndarray)

    def __getitem__(self, key):
        self._check()
        result = super().__getitem__(key)
        # fancy and boolean indexing copy: such results are plain arrays, not views
        if isinstance(result, View) and not np.may_share_memory(result, self):
            return result.view(np.ndarray)
        return result

    def __setitem__(self, key, value):
        self._check()
        super().__setitem__(key, value)

    def __array_ufunc__(self, ufunc, method, *inputs, out=None, **kwargs):
        inputs = tuple(x._plain() if isinstance(x, View) else x for x in inputs)
        if out is not None:
            kwargs["out"] = tuple(x._plain() if isinstance(x, View) else x for x in out)
        result = getattr(ufunc, method)(*inputs, **kwargs)
        # in-place arithmetic (a += b) hands back the view itself
        if out is not None and len(out) == 1 and isinstance(out[0], View):
            return out[0]
        return result

    def __array_function__(self, func, types, args, kwargs):
        self._check()
        return super().__array_function__(func, types, args, kwargs)

    def __array__(self, dtype=None, copy=None):
        plain = self._plain()
        if dtype is not None and dtype != plain.dtype:
            return plain.astype(dtype)
        return plain.copy() if copy else plain

    def __repr__(self):
        return repr(self._plain())

    def __str__(self):
        return str(self._plain())

    def __iter__(self):
        self._check()
        return super().__iter__()

    def __len__(self):
        self._check()
        return super().__len__()

    def copy(self, order="C"):
        return self._plain().copy(order=order)

    def tolist(self):
        return self._plain().tolist()

    def astype(self, *args, **kwargs):
        return self._plain().astype(*args, **kwargs)


def _view(owner, what: str) -> View:
    array = owner._view(what).view(View)
    array._owner, array._version, array._what = owner, owner.topology_version, what
    return array


def _view_property(what: str, doc: str) -> property:
    return property(lambda self: _view(self, what), doc=doc)


# model arrays (read-only views)
for _name, _doc in {
    "rest_positions": "(#V, 3) rest positions [m]",
    "masses": "(#V,) vertex masses [kg], eq. 1: m_i = D sum_j V_j / 4",
    "inverse_masses": "(#V,) inverse masses [1/kg], 0 for fixed vertices",
    "fixed": "(#V,) uint8, 1 where the vertex is held at rest",
    "vertex_ids": "(#V,) uint64 persistent vertex ids (survive mesh changes)",
    "tets": "(#T, 4) vertex indices of the tets",
    "tet_volumes": "(#T,) tet volumes [m^3]",
    "springs": "(#S, 2) vertex indices of the springs (unique tet edges), i < j",
    "rest_lengths": "(#S,) spring rest lengths [m]",
    "stiffness": "(#S,) spring stiffness k [N/m]",
    "damping": "(#S,) spring damping c [N s/m]",
}.items():
    setattr(Model, _name, _view_property(_name, _doc))

# state arrays (writable views)
for _name, _doc in {
    "positions": "(#V, 3) positions [m] (writable)",
    "velocities": "(#V, 3) velocities [m/s] (writable)",
    "external_forces": "(#V, 3) external point forces [N], applied every step until changed (writable)",
}.items():
    setattr(State, _name, _view_property(_name, _doc))

_SCALED_RULES = {"constant", "inverse_length"}


def _fixed_indices(fixed, rest_positions: np.ndarray) -> list[int]:
    """Indices from None, an index list, a (#V,) bool mask, or a callable on (#V, 3) rest positions."""
    if fixed is None:
        return []
    if callable(fixed):
        fixed = fixed(np.array(rest_positions))
    arr = np.asarray(fixed)
    if arr.dtype == bool:
        if arr.shape != (len(rest_positions),):
            raise ValueError(f"fixed mask has shape {arr.shape}, expected ({len(rest_positions)},)")
        return np.flatnonzero(arr).tolist()
    if arr.size and not np.issubdtype(arr.dtype, np.integer):
        raise ValueError(f"fixed must be vertex indices, a bool mask or a callable, got dtype {arr.dtype}")
    if arr.shape == (len(rest_positions),) and len(arr) > 2 and set(np.unique(arr).tolist()) <= {0, 1}:
        raise ValueError("fixed looks like a 0/1 mask of integers: pass a bool mask (or vertex indices)")
    return arr.astype(np.int64).ravel().tolist()


def default_scales(mesh: TetMesh, options: ModelOptions) -> Scales:
    """Scales of the constant and inverse_length rules on the documented reference mesh: the n = 4
    box filling the mesh's bounding cube (side = its largest extent [m])."""
    vertices = np.asarray(mesh.vertices)
    side = float(np.max(vertices.max(axis=0) - vertices.min(axis=0)))
    if not np.isfinite(side) or side <= 0.0:
        raise ValueError(f"mesh has a degenerate bounding box (largest extent {side} m)")
    return reference_scales(box(4, side=side), options)


def make_model(mesh: TetMesh, options: ModelOptions | None = None, *, fixed=None, **fields) -> Model:
    """Builds the model of a mesh.

    ``options`` (a ModelOptions) or keyword fields of ModelOptions set the material, the rules by name
    (``stiffness="van_gelder"``, ``damping="paloc"``), their scales, ``gravity`` [m/s^2] and ``fixed``:
    vertex indices, a (#V,) bool mask, or a callable taking the (#V, 3) rest positions [m] and returning
    a mask. Scales that the constant and inverse_length rules need and that are not given default to
    :func:`default_scales`. Raises ValueError on bad input.
    """
    opts = ModelOptions() if options is None else ModelOptions(options)
    for key, value in fields.items():
        if key.startswith("_") or not hasattr(opts, key):
            raise ValueError(f"unknown model option '{key}'")
        if key == "gravity":
            value = np.asarray(value, dtype=float).reshape(3)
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
    return _make_model(mesh, opts)
