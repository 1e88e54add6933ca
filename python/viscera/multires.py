# SPDX-License-Identifier: GPL-3.0-or-later
"""Online multiresolution: a model whose rest mesh is refined and coarsened while it runs.

    mr = vs.Multiresolution(model, states=[state])
    mr.refine_region(centre=[0.05, 0.05, 0.1], radius=0.02, h=0.005)   # refine around a point
    mr.adapt(h_min=0.005, points=[tool_tip], max_microseconds=500)     # a sizing field, on a budget
    mr.remove(mr.non_reference_vertices())                             # back to the initial mesh

The rest mesh is a Delaunay tetrahedralisation kept alive by CGAL; every operation changes it
locally and carries the model (masses, springs, stiffness, damping, stable steps) and every attached
state (positions and velocities of new vertices interpolated from their rest tet, and by default
relaxed to local equilibrium) along. The domain is kept exactly: a point that would destroy a boundary
face splits that face instead, and a removal that would change the domain is rolled back. The
vertices of the initial mesh are reference vertices and are never removed. Distances and sizes are
in metres, in the rest configuration; the budgets and the statistics' times are in microseconds
[us] (``max_microseconds``, ``*_microseconds``: the haptic loop's scale), the one exception to SI
seconds, named in every such key.

Every operation changes the model's topology: array views taken before are stale afterwards.
Each call returns its statistics as a dict: ``inserted``, ``split``, ``removed``, ``refused`` (and
``refused_by_reason``), ``microseconds``, of which ``mesh_microseconds`` in the live mesh's operations
and ``model_microseconds`` in the model's updates; ``locked_microseconds``, how long a thread stepping
the model beside the call could not step (the model's lock held exclusively by each change, the new
tets' rest data being computed before under the lock shared; the states' locks held before it for the
relaxation's targets, and after it for its relaxation; and those held by the call's final relaxation
of its new vertices and rings; both in holds of about 100 us), and ``longest_lock_microseconds``, the
longest single such hold (the longest a stepping thread waits at once: it gets in between two); ``complete`` (False
when the budget ran out with work left).
"""

from __future__ import annotations

import math
import re

import numpy as np

from ._args import LONG_MAX, flag, integer, real
from ._viscera import _Multiresolution, _apply_change

__all__ = ["Multiresolution", "TRANSFERS", "NO_ID", "apply_change"]

TRANSFERS = ("relax", "interpolate")
NO_ID = 2**64 - 1  # an unused source of an added vertex (C++ kNoId)


def _rows(values, width, what, layout):
    """(n, width) float64 rows from an (n, width) or (width,) array, or an empty one; ValueError
    naming `what` for another shape (a (1, 6) array was taken as two points, a (3, 4) one as two
    boxes) or a value that is not finite."""
    try:
        array = np.asarray(values)
        if array.dtype.kind == "c":  # (cast to float64 with only a ComplexWarning, the imaginary part lost)
            raise ValueError("complex values")
        array = array.astype(np.float64)
    except (TypeError, ValueError) as e:
        raise ValueError(f"{what} must be an array of shape (n, {width}) [m]{layout}: {e}") from None
    if not (array.shape == (width,) or (array.ndim == 2 and array.shape[1] == width) or array.size == 0):
        raise ValueError(f"{what} must be an array of shape (n, {width}) or ({width},) [m]{layout}, got shape {array.shape}")
    array = np.ascontiguousarray(array).reshape(-1, width)
    if not np.all(np.isfinite(array)):
        raise ValueError(f"{what} must be finite")
    return array


def _points(points, what="points"):
    return _rows(points, 3, what, "")


def _id(vertex_id):
    if isinstance(vertex_id, bool) or not isinstance(vertex_id, (int, np.integer)) or not 0 <= vertex_id < 2**64:
        raise ValueError(f"a vertex id is an integer >= 0, got {vertex_id!r}")
    return int(vertex_id)


def _ids(ids, what="vertex ids"):
    if isinstance(ids, (list, tuple)) and all(isinstance(i, (int, np.integer)) and not isinstance(i, bool) for i in ids):
        # (numpy makes a list of Python ints and uint64 ids a float64 array)
        if any(i < 0 for i in ids):
            raise ValueError(f"{what} are >= 0")
        if any(i >= 2**64 for i in ids):
            raise ValueError(f"{what} are below 2^64")
        return np.array([int(i) for i in ids], dtype=np.uint64)
    array = np.asarray(ids)
    if array.ndim > 1:  # ([[1, 2]] was taken as two ids)
        raise ValueError(f"{what} must be a 1-d array of ids, got shape {array.shape}")
    if array.size and not np.issubdtype(array.dtype, np.integer):
        raise ValueError(f"{what} must be integers")
    if array.size and array.min() < 0:
        raise ValueError(f"{what} are >= 0")
    return np.ascontiguousarray(array.astype(np.uint64).reshape(-1))


def _id_rows(rows, width, what):
    """(n, width) uint64 ids from an (n, width) or (width,) array, rows of a list, or an empty one."""
    if isinstance(rows, (list, tuple)):  # (rows of Python ints: numpy would make uint64 ids floats)
        if any(np.ndim(row) != 1 or len(row) != width for row in rows):
            raise ValueError(f"{what} must have shape (n, {width})")
        return _ids([i for row in rows for i in row], what).reshape(-1, width)
    array = np.asarray(rows)
    if array.size and array.shape != (width,) and (array.ndim != 2 or array.shape[1] != width):
        raise ValueError(f"{what} must have shape (n, {width})")
    return _ids(array.reshape(-1), what).reshape(-1, width)


# the keys of a change record that apply_change reads, and those of a recorded change it does not need
_CHANGE_KEYS = ("added_vertices", "added_rest_positions", "added_sources", "added_weights", "removed_vertices",
                "removed_tets", "added_tet_ids", "added_tets")
_RECORD_KEYS = ("removed_faces", "added_face_ids", "added_faces", "vertex_slots", "tet_slots", "spring_slots",
                "accelerations", "ring", "ring_accelerations")


def _check_mesh_after(model, added, positions, removed_vertices, removed_tets, tet_ids, tets):
    """Raises ValueError where the mesh after the change would not pass check_mesh (a tet given twice, a
    face of three tets, a fold, overlapping tets): apply_change checks ids, weights and each new tet's
    orientation, not how the new tets lie among the others. Ids the model lacks are left to apply_change,
    which names them."""
    from . import TetMesh, check_mesh

    vertex_ids, model_tet_ids = np.asarray(model.vertex_ids), np.asarray(model.tet_ids)
    if not (np.all(np.isin(removed_vertices, vertex_ids)) and np.all(np.isin(removed_tets, model_tet_ids))):
        return
    kept = ~np.isin(vertex_ids, removed_vertices)
    ids = np.concatenate([vertex_ids[kept], added])  # the vertices after the change, in their order
    order = np.argsort(ids)
    ordered = ids[order]
    if len(ids) == 0 or np.any(ordered[1:] == ordered[:-1]):
        return  # (an added id that is not new)
    corners = np.concatenate([vertex_ids[np.asarray(model.tets)[~np.isin(model_tet_ids, removed_tets)]].reshape(-1),
                              tets.reshape(-1)])
    at = np.minimum(np.searchsorted(ordered, corners), len(ids) - 1)
    if not np.all(ordered[at] == corners):
        return  # (a corner neither kept nor added)
    vertices = np.concatenate([np.asarray(model.rest_positions)[kept], positions])
    try:
        check_mesh(TetMesh(vertices, order[at].reshape(-1, 4)))
    except ValueError as e:
        # (the checks apply_change makes itself, naming ids: a vertex in no tet, a tet that is not positive)
        if re.search(r"overlap|given twice|not manifold|folded", str(e)):
            raise ValueError(f"apply_change: the mesh after the change would not be valid: {e} (its tets: the "
                             f"model's kept ones in slot order, then the change's; its vertices likewise)") from None


def apply_change(model, states, change, *, transfer="relax", relax_sweeps=8, ring_sweeps=2, check=True):
    """Applies a change record to the model and carries the given states through it (C++
    ``apply_change``; what ``Multiresolution`` does for each of its operations): the tets it removes and
    adds, the vertices it adds (with the barycentric sources their state is interpolated from) and
    removes, all by persistent id. ``change`` is a dict with the keys of a recorded change
    (``Multiresolution.take_changes()``; the boundary faces and slot maps a record also holds are not
    needed): ``added_vertices`` (n,) new ids, ``added_rest_positions`` (n, 3) [m], ``added_sources``
    (n, 4) vertex ids (``NO_ID`` where unused) with ``added_weights`` (n, 4) summing to 1,
    ``removed_vertices``, ``removed_tets``, ``added_tet_ids`` (m,) new ids and ``added_tets`` (m, 4)
    vertex ids, positively oriented at rest; a key left out is empty. Only the elements around the
    change are updated (mass, stiffness, damping by the model's rules, the stable steps). The whole
    change is checked first (ids exist or are new, weights, orientation, every vertex left in a tet):
    on an error ValueError names it and nothing changes. ``transfer``: 'relax' (the new vertices, and
    a removal's ring, relaxed to local equilibrium, ``relax_sweeps`` and ``ring_sweeps`` Newton sweeps)
    or 'interpolate'. Returns the slot maps (``vertex_slots``, ``tet_slots``, ``spring_slots``: removed,
    moved (before, after), added) and the relaxation's targets [m/s^2]. The model and the given states
    get a new topology (other states must be reset; views go stale); a Multiresolution of the model
    refuses its next call (its live mesh no longer matches). With ``check`` (the default) the rest
    mesh after the change is checked first as ``check_mesh`` checks a mesh (no tet given twice, no
    face of three tets, no fold, no overlapping tets: O(n log n) in the model's size); without it,
    the change must keep the mesh conforming, as a live mesh's changes do (a change that adds a tet
    over others is applied as given, and only ``model.validate()`` finds it)."""
    if transfer not in TRANSFERS:
        raise ValueError(f"transfer must be one of {', '.join(TRANSFERS)}, got {transfer!r}")
    if not hasattr(change, "keys"):
        raise TypeError(f"change must be a dict (a change record), got {type(change).__name__}")
    unknown = sorted(str(k) for k in change.keys() if k not in _CHANGE_KEYS and k not in _RECORD_KEYS)
    if unknown:
        raise ValueError(f"change has keys no change record has: {', '.join(unknown)} (expected {', '.join(_CHANGE_KEYS)})")
    for name, value in (("relax_sweeps", relax_sweeps), ("ring_sweeps", ring_sweeps)):
        if isinstance(value, bool) or not isinstance(value, (int, np.integer)):
            raise ValueError(f"{name} must be an integer in [0, 1000]")
    added = _ids(change.get("added_vertices", ()), "added vertex ids")
    positions = _rows(change.get("added_rest_positions", ()), 3, "added_rest_positions", "")
    sources = _id_rows(change.get("added_sources", ()), 4, "added_sources")
    weights = _rows(change.get("added_weights", ()), 4, "added_weights", "")
    for name, rows in (("added_rest_positions", positions), ("added_sources", sources), ("added_weights", weights)):
        if len(rows) != len(added):
            raise ValueError(f"{name} must have a row per added vertex ({len(added)}), got {len(rows)}")
    tet_ids = _ids(change.get("added_tet_ids", ()), "added tet ids")
    tets = _id_rows(change.get("added_tets", ()), 4, "added_tets")
    if len(tets) != len(tet_ids):
        raise ValueError(f"added_tets must have a row per added tet id ({len(tet_ids)}), got {len(tets)}")
    removed_vertices = _ids(change.get("removed_vertices", ()), "removed vertex ids")
    removed_tets = _ids(change.get("removed_tets", ()), "removed tet ids")
    if check:
        _check_mesh_after(model, added, positions, removed_vertices, removed_tets, tet_ids, tets)
    return _apply_change(model, list(states), added, positions, sources, weights, removed_vertices, removed_tets,
                         tet_ids, tets, transfer, integer(relax_sweeps, "relax_sweeps"),
                         integer(ring_sweeps, "ring_sweeps"))


def _budget(max_operations, max_microseconds):
    operations = -1 if max_operations is None else integer(max_operations, "max_operations", 0, LONG_MAX)
    microseconds = math.inf if max_microseconds is None else real(max_microseconds, "max_microseconds")
    if not microseconds >= 0:
        raise ValueError(f"max_microseconds must be a number >= 0 or None, got {max_microseconds!r}")
    return operations, microseconds


def _sweeps(ring_sweeps):
    if ring_sweeps is None:
        return None
    return integer(ring_sweeps, "ring_sweeps", 0, 1000)


class Multiresolution:
    """The live rest mesh of a model, refined and coarsened online, with the states it carries.

    Parameters
    ----------
    model : viscera.Model
        Its rest mesh must have a Delaunay boundary (the box meshes and those of ``viscera mesh
        surface`` have); interior tets that are not Delaunay are replaced by Delaunay ones at once.
    states : list of viscera.State
        States carried through every change (a reference run, a haptic predictor); more with
        :meth:`attach`. Other states of the model must be ``reset`` after a change, and making the
        Multiresolution is one when it replaces non-Delaunay tets: pass the states here.
    min_edge_length : float
        No insertion makes an edge shorter than this [m] (it bounds how small the stable step gets);
        0 means 1e-3 of the mesh's bounding-box diagonal.
    max_split_depth : int
        A boundary split that would itself destroy another boundary face splits that one instead,
        up to this depth (0-64); deeper, the insertion is refused (``boundary_conflict``).
    transfer : 'relax' or 'interpolate'
        'interpolate' places a new vertex by barycentric interpolation in its rest tet (the paper);
        'relax' (default) then relaxes it to its local dynamic equilibrium with the other vertices
        held (the forces on it give it the acceleration interpolated from its sources: at rest, its
        static equilibrium), so that the change adds no elastic energy from springs that start
        stretched; and relaxes a removal's ring (the kept vertices of the removed vertex's tets,
        whose masses and springs change: the coarser mesh cannot hold the finer one's field) towards
        the affine least-squares fit of the accelerations [m/s^2] around it before the change (the
        finer mesh's short modes left out). A vertex under an external force is not moved.
        'interpolate' moves no kept vertex.
    relax_sweeps, ring_sweeps, batch_sweeps : int
        Gauss-Seidel sweeps of that relaxation: over the new vertices of one insertion, over the
        ring of one removal (0: no ring relaxed; each sweep costs about what the removal's model
        update does under eq. 2, several times that under isotropic_fit), and over all the new
        vertices and rings of one call, together, at its end.

    Budgets: ``max_operations`` and ``max_microseconds`` [us] of a call are checked before each
    operation, so a call ends within one operation of them; under 'relax' the closing relaxation of
    its batch (``batch_sweeps``) comes after them, unbounded by them. Pass a smaller budget where a
    loop's deadline is hard. Ctrl-C stops a call of the main thread between two operations (within
    about 50 ms; without the closing relaxation of its batch) and raises KeyboardInterrupt; the mesh,
    the model and the states stay consistent.

    Threads: every call may come from any thread; the calls on one Multiresolution are serialised
    (its mutex), and an Interaction made with ``multires=`` follows every change from its start.
    """

    def __init__(self, model, states=(), *, min_edge_length=0.0, max_split_depth=4, transfer="relax",
                 relax_sweeps=8, ring_sweeps=2, batch_sweeps=32):
        if transfer not in TRANSFERS:
            raise ValueError(f"transfer must be one of {', '.join(TRANSFERS)}, got {transfer!r}")
        states = list(states)
        self._model = model
        self._states = list(states)
        self._impl = _Multiresolution(model, states, real(min_edge_length, "min_edge_length"),
                                      integer(max_split_depth, "max_split_depth"), transfer,
                                      integer(relax_sweeps, "relax_sweeps"), integer(ring_sweeps, "ring_sweeps"),
                                      integer(batch_sweeps, "batch_sweeps"))

    def __copy__(self):
        # (a copy would share the live mesh but not the Interactions it passes changes to)
        raise TypeError("a Multiresolution cannot be copied: it is the one live mesh of its model")

    # states
    def attach(self, state):
        """Carries state through every later change (it must be sized for the model's topology). It gets
        the room :meth:`reserve` made in the model's arrays, except in an array a view holds (that one is
        copied at its first growth)."""
        self._impl.attach(state)
        if all(s is not state for s in self._states):
            self._states.append(state)

    def detach(self, state):
        """Stops carrying state. Refused (ValueError) while an Interaction on that state follows this
        mesh: it could not follow the next change."""
        self._impl.detach(state)
        self._states = [s for s in self._states if s is not state]

    @property
    def states(self):
        """The states carried through every change (a copy of the list)."""
        return list(self._states)

    @property
    def model(self):
        return self._model

    @property
    def transfer(self):
        """How new vertices get their state: 'relax' or 'interpolate'."""
        return self._impl.transfer

    @transfer.setter
    def transfer(self, value):
        if value not in TRANSFERS:
            raise ValueError(f"transfer must be one of {', '.join(TRANSFERS)}, got {value!r}")
        self._impl.transfer = value

    # operations
    def insert(self, points, *, mode="point", min_edge=0.0, max_operations=None, max_microseconds=None):
        """Inserts points of the rest configuration (n, 3) [m]; refused outside the domain, on a
        vertex, or closer than min_edge_length, or this call's ``min_edge`` [m] if larger, to one (its
        nearest vertex included; a boundary split it causes keeps that floor); a point that would destroy a boundary face
        splits that face instead (counted as ``split``). A point on a flat side of the body is
        inserted there. mode='refinement' treats the points as Delaunay refinement does its
        circumcentres: one that encroaches upon a boundary face (lies in its diametral ball), or lies
        outside with a conflict zone that reaches the boundary, splits that face instead."""
        if mode not in ("point", "refinement"):
            raise ValueError(f"mode must be 'point' or 'refinement', got {mode!r}")
        return self._impl.insert(_points(points), mode, real(min_edge, "min_edge"), *_budget(max_operations, max_microseconds))

    def remove(self, vertex_ids, *, max_operations=None, max_microseconds=None, ring_sweeps=None):
        """Removes non-reference vertices by persistent id; the hole is re-triangulated (Delaunay).
        Reference vertices, unknown ids, removals that would change the domain and vertices under an
        external force are refused. A removal refused for its re-triangulated hole (across the
        boundary, or a flat tet) is tried again at the end of the call while that removes any, then
        together with the other such vertices among its neighbours (two boundary vertices near each
        other can each block the other's removal); only what is still refused is counted
        (``removal_conflict``, ``removal_flat``), each vertex once. ``ring_sweeps``: this call's relaxation of each removal's ring
        instead of the Multiresolution's (0: none)."""
        return self._impl.remove(_ids(vertex_ids), *_budget(max_operations, max_microseconds), _sweeps(ring_sweeps))

    def refine_region(self, centre, radius, h, *, max_operations=None, max_microseconds=None):
        """Refines the ball (centre [m], radius [m]) to edge length h [m], the size growing outside
        it with slope 0.5; no coarsening."""
        centre = _points(centre, "centre")
        if len(centre) != 1:
            raise ValueError("centre must be one point [m]")
        return self._impl.refine_region(centre[0], real(radius, "radius"), real(h, "h"), *_budget(max_operations, max_microseconds))

    def refine_quality(self, radius_edge_bound=2.0, *, bound_at=None, min_edge_fraction=0.4, max_operations=None,
                       max_microseconds=None):
        """Inserts the circumcentre of every tet whose circumradius-to-shortest-edge ratio exceeds the
        bound (dimensionless; >= 2 to be sure it ends), the worst first. A radius-edge bound does not remove slivers.

        ``bound_at``: a bound varying in space instead (e.g. with local strain), a callable given a
        tet's centroid in the rest configuration ((3,) array [m]) that returns its bound (a number
        >= 1; anything else raises ValueError or TypeError, and an exception it raises ends the call
        with that exception, the changes made so far kept). It is called for each tet the call looks
        at, with the GIL taken for it alone. ``min_edge_fraction`` (dimensionless, in [0, 1]): no
        insertion makes an edge shorter than this fraction of the longest edge of the tet it refines."""
        if bound_at is not None and not callable(bound_at):
            raise TypeError(f"bound_at must be a callable of a point [m], got {type(bound_at).__name__}")
        return self._impl.refine_quality(real(radius_edge_bound, "radius_edge_bound"), bound_at,
                                         real(min_edge_fraction, "min_edge_fraction"),
                                         *_budget(max_operations, max_microseconds))

    def adapt(self, h_min, *, h_max=math.inf, slope=0.5, points=(), boxes=(), balls=(), hysteresis=0.5,
              min_edge_fraction=0.4, refine=True, coarsen=True, max_operations=None, max_microseconds=None,
              ring_sweeps=None):
        """Refines and coarsens towards the sizing field h(x) = min(h_max, h_min + slope * d(x)) [m],
        d the rest distance to the nearest region of interest: points (n, 3), boxes (n, 6: lo, hi)
        and balls (n, 4: centre, radius) [m]. A tet is refined (circumcentre) when its longest edge
        exceeds (1 + hysteresis) h at its centroid; a non-reference vertex is removed when its longest
        edge is below h / (1 + hysteresis). ``slope`` and ``hysteresis`` are dimensionless, and so is
        ``min_edge_fraction`` (in [0, 1]): no insertion makes an edge shorter than that fraction of h
        at the tet it refines. Coarsening runs only when refinement finished. ``ring_sweeps``: as in
        :meth:`remove`."""
        boxes = _rows(boxes, 6, "boxes", " (lo, hi)")
        balls = _rows(balls, 4, "balls", " (centre, radius)")
        return self._impl.adapt(real(h_min, "h_min"), real(h_max, "h_max"), real(slope, "slope"), _points(points),
                                boxes, balls, real(hysteresis, "hysteresis"),
                                real(min_edge_fraction, "min_edge_fraction"), flag(refine, "refine"),
                                flag(coarsen, "coarsen"),
                                *_budget(max_operations, max_microseconds),
                                _sweeps(ring_sweeps))

    # queries
    @property
    def n_vertices(self):
        return self._impl.n_vertices

    @property
    def n_tets(self):
        return self._impl.n_tets

    @property
    def volume(self):
        """Volume of the domain [m^3]."""
        return self._impl.volume

    @property
    def min_edge_length(self):
        """[m]"""
        return self._impl.min_edge_length

    @property
    def counters(self):
        """What the live mesh did and refused since it was made, by kind (dict)."""
        return self._impl.counters

    def non_reference_vertices(self):
        """Ids (uint64) of the vertices added since the start (the removable ones)."""
        return self._impl.non_reference_vertices()

    def is_reference(self, vertex_id):
        """Whether the vertex is a reference vertex (of the initial mesh, never removed); False for an
        unknown id."""
        return self._impl.is_reference(_id(vertex_id))

    def has_vertex(self, vertex_id):
        """Whether the domain has a vertex with this persistent id."""
        return self._impl.has_vertex(_id(vertex_id))

    def vertices(self):
        """Ids (uint64) of the domain's vertices."""
        return self._impl.vertices()

    def neighbours(self, vertex_id):
        """Ids (uint64, ascending) of the other ends of the domain's edges at the vertex; IndexError for
        an unknown id."""
        return self._impl.neighbours(_id(vertex_id))

    def position(self, vertex_id):
        """The vertex's rest position [m] (3,); IndexError for an unknown id."""
        return self._impl.position(_id(vertex_id))

    def shortest_edge(self, vertex_id):
        """The shortest of the domain's edges at the vertex, at rest [m]; IndexError for an unknown id."""
        return self._impl.shortest_edge(_id(vertex_id))

    def longest_edge(self, vertex_id):
        """The longest of the domain's edges at the vertex, at rest [m] (what adapt compares with the
        sizing field); IndexError for an unknown id."""
        return self._impl.longest_edge(_id(vertex_id))

    def boundary(self):
        """The domain's boundary: face ids (#F,) and their vertex ids (#F, 3), outward."""
        return self._impl.boundary()

    def vertex_slots(self, vertex_ids):
        """Array slots (rows of the model's and states' arrays) of persistent vertex ids; -1 if gone."""
        return self._impl.vertex_slots(_ids(vertex_ids))

    def renumber(self):
        """Renumbers the model's slots in a spatially coherent order (see :func:`viscera.renumber`) and
        carries every attached state along: refinement appends vertices and removals swap-remove, so
        after many changes neighbours lie far apart in the arrays and a step costs more. Ids and values
        stay with their elements; views go stale. Returns the slot maps (as :func:`viscera.renumber`);
        a change recorded for :meth:`take_changes` has no ids, only the maps."""
        return self._impl.renumber()

    def reserve(self, vertices, tets):
        """Makes room in the model's and every attached state's arrays for a mesh of up to ``vertices``
        vertices and ``tets`` tets (springs: as many per tet as now, and a tenth more), so that no change
        up to that size grows an array. Without it, a change that grows arrays makes their new memory
        before it holds the model's lock exclusively, but copies the states' positions, velocities and
        forces under it, and a stepping thread waits for that: 1.3-1.4 ms at the first insertion into a
        1e5-tet mesh with 2 states on this project's machine, against 0.1-0.3 ms with it
        (``viscera bench refine``, its ``growth``). Call it before the simulation's loop, for the largest mesh it will reach; it never
        shrinks an array. The arrays may move, so views taken before go stale (a new topology, as after
        :meth:`renumber`; a recorded change has no ids and no maps). ValueError for a negative size,
        above 1e8 vertices or 1e9 tets, or room that would not fit in the machine's memory; MemoryError
        if memory runs out part of the way (nothing is lost)."""
        self._impl.reserve(vertices, tets)

    def validate(self):
        """Raises RuntimeError unless the live mesh is valid (CGAL's check, the domain, the boundary,
        the ids) and the model's mesh is the live mesh's."""
        self._impl.validate()

    # the change record
    @property
    def recording(self):
        """While True, every change is recorded for :meth:`take_changes`."""
        return self._impl.recording

    @recording.setter
    def recording(self, on):
        self._impl.recording = flag(on, "recording")

    def take_changes(self):
        """The changes recorded since the last call, oldest first: dicts of ids (added and removed
        vertices, tets, boundary faces, the new vertices' sources and weights), slot maps
        (``vertex_slots``, ``tet_slots``, ``spring_slots``: removed, moved (before, after), added)
        and, with ``transfer="relax"``, the relaxation's targets: ``accelerations`` (#states,
        #added vertices, 3) [m/s^2] the new vertices were relaxed towards, a removal's ``ring`` (ids)
        and ``ring_accelerations`` (#states, #ring, 3) [m/s^2] (what :func:`viscera.relax_vertices`
        takes)."""
        return self._impl.take_changes()

    def __repr__(self):
        return f"Multiresolution({self.n_vertices} vertices, {self.n_tets} tets, {len(self._states)} states)"
