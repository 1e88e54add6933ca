# SPDX-License-Identifier: GPL-3.0-or-later
"""Instruments and the split step of a tissue and a tool.

A tool is rigid: oriented boxes (:class:`Obb`) in its own frame, placed in the world by a
:class:`Pose` (position [m], unit quaternion (w, x, y, z)) and moving with a :class:`Twist`
([m/s], [rad/s]). :class:`Trajectory` interpolates keyframed poses. An :class:`Interaction` steps
the tissue against the tool in two halves, as a device loop needs::

    import viscera as vs
    model = vs.make_model(vs.box(4), fixed=lambda x: x[:, 2] < 1e-9)
    state = vs.State(model)
    tool = vs.make_probe()
    contact = vs.Interaction(model, state, tool)
    path = vs.Trajectory([0.0, 0.1], [vs.Pose([0.06, 0.06, 0.101]), vs.Pose([0.06, 0.06, 0.092])])
    opts = vs.StepOptions(dt="auto")
    for _ in range(300):
        contact.set_pose(path.at(state.time), path.velocity(state.time))
        found = contact.collide()      # faces the tool touches, and the intersection points
        contact.relax(opts)            # one step, then the contact response
        force = contact.force          # [N] on the tool: the haptic force

With a :class:`viscera.Multiresolution`, pass ``multires=`` so that the surface tree follows every
change of the mesh (refinement at the contact inserts points at ``found["points"]``). The mesh may
change in another thread (the Multiresolution's calls, ``ToolRefinement.update``): a ``collide`` or
``relax`` that finds a change the interaction has not followed yet waits for it (up to 0.1 s, then
raises ValueError: a change that nothing passes on).
"""

from __future__ import annotations

import math

from ._args import flag, integer, real
from ._viscera import ContactOptions, Twist, _Interaction, _run_contact_loop, _ToolRefinement
from .multires import _budget

__all__ = ["Interaction", "ToolRefinement", "run_contact_loop"]


class Interaction:
    """The split step of a tissue (model and state) and a tool.

    Parameters
    ----------
    model, state : viscera.Model, viscera.State
        The tissue; its surface is the boundary of the rest mesh (or of the live mesh of `multires`).
    tool : viscera.Tool
        The instrument (copied: move it with :meth:`set_pose`).
    multires : viscera.Multiresolution, optional
        The live mesh of `model`: every change it makes is followed (the surface tree is patched).
    faces : bool
        Resolve the tool's corners and edges against the tissue's faces, not only its vertices
        against the tool (default True: a thin tool cannot slip between coarse vertices).
    iterations : int
        Passes over the tool's boxes in each contact response.
    rounding : float
        Radius [m] by which the tool's box edges and corners are rounded in the contact (default 0:
        sharp boxes). A sharp edge holds a tissue vertex that sits on it and drags it along a slide;
        tissue slides round a rounded one.
    max_face_depth : float
        A box that reaches under a face deeper than this fraction of the face's longest edge did not
        come through it: the face is not pushed, its vertices are (dimensionless; default 0.5).
    refit_fraction : float
        The surface tree is refitted once the vertices may have moved more than this fraction of the
        tool's smallest half extent since its last refit (dimensionless; default 0.25).

    The options are those of :class:`viscera.ContactOptions` (:attr:`options`, :meth:`set_options`).

    The surface tree follows the engine's own moves (steps, contact responses) and every call that
    sets the positions (``state.positions = x``, :func:`viscera.reset`, :func:`viscera.copy_state`,
    :func:`viscera.solve_static`). Positions written in place through the array view
    (``state.positions[...] = ...``) are not seen: call :meth:`refit` after such writes.
    """

    def __init__(self, model, state, tool, *, multires=None, faces=True, iterations=2, rounding=0.0,
                 max_face_depth=0.5, refit_fraction=0.25):
        options = ContactOptions(faces=flag(faces, "faces"), iterations=integer(iterations, "iterations"),
                                 rounding=real(rounding, "rounding"), max_face_depth=real(max_face_depth, "max_face_depth"),
                                 refit_fraction=real(refit_fraction, "refit_fraction"))
        if multires is None:
            self._impl = _Interaction(model, state, tool, options)
        else:
            if multires.model is not model:
                raise ValueError("multires is the live mesh of another model")
            # (followed from its start, and kept alive by multires as long as it follows)
            self._impl = multires._impl._interaction(model, state, tool, options)
        self._model, self._state, self._multires = model, state, multires

    def set_pose(self, pose, velocity=None):
        """Moves the tool: a :class:`Pose` and, for the contact response, its :class:`Twist`."""
        self._impl.set_pose(pose, velocity if velocity is not None else Twist())

    @property
    def tool(self):
        """The tool at its current pose (a copy)."""
        return self._impl.tool

    @property
    def options(self):
        """The contact options (a :class:`viscera.ContactOptions`, a copy: change them with
        :meth:`set_options`)."""
        return self._impl.options

    def set_options(self, options):
        """Sets the contact options (a :class:`viscera.ContactOptions`): ValueError naming one out of
        range (the rounding: at most each box's smallest half extent [m]); between two calls of another
        thread."""
        self._impl.set_options(options)

    def refit(self):
        """Refits the surface tree to the state's positions now: after writing them in place through
        the array view (``state.positions[...] = ...``), which the interaction cannot see. The next
        contact response then pushes faces however deep they are pierced."""
        self._impl.refit()

    def collide(self):
        """First half: finds what the tool touches, from the surface tree, refitted first where the
        vertices may have moved more than ``refit_fraction`` of the tool's smallest half extent since
        its last refit, or the positions were set (see the class; after in-place writes call
        :meth:`refit`).

        Returns a dict: ``faces`` (indices into the surface tree), ``face_ids`` (the persistent
        boundary face id of each, as :meth:`Multiresolution.boundary` names them; the tree's
        face_id() in C++), ``face_vertices`` (#F x 3: the vertex slots of each, rows of the model's
        and state's arrays now; the tree's face_vertices()), ``face_box`` (the tool box of each),
        ``points`` (#P x 3 [m], where the tool's surface crosses the tissue's) and ``point_entry``
        (#P: the entry of ``faces`` each point lies on)."""
        return self._impl.collide()

    def relax(self, options):
        """Second half: one step of the tissue with `options` (a :class:`viscera.StepOptions`), then
        the contact response at the tool's pose. Returns the step's :class:`viscera.StepInfo`. Raises
        :class:`viscera.DivergenceError` as the step does, and where a vertex moved farther in the step,
        against the body's mean velocity, than the tissue's rest extent [m] (a run gone unstable whose
        values are still finite)."""
        return self._impl.relax(options)

    @property
    def force(self):
        """Force [N] the tissue exerted on the tool over the last :meth:`relax` (the haptic force)."""
        return self._impl.force

    @property
    def torque(self):
        """Torque [N m] on the tool about its pose's position, over the last :meth:`relax`."""
        return self._impl.torque

    @property
    def contact(self):
        """What the last contact response did: force [N], torque [N m], impulse [N s], vertices and
        faces (projections and pushes done), skipped (faces pierced deeper than ``max_face_depth``
        of their longest edge, left to their vertices), beyond_reach (faces pierced deeper than the tool and the tissue
        moved since the last response, twice, plus twice what that response left: not pushed, left to
        their vertices), max_depth [m]."""
        return self._impl.contact

    @property
    def n_faces(self):
        """Faces of the tissue's surface the tree holds."""
        return self._impl.n_faces


class ToolRefinement:
    """Refinement of a live mesh where a tool touches the tissue (the paper's section 2.3).

    Each :meth:`update` (after :meth:`Interaction.collide`) inserts the intersection points of the
    tool's surface and the tissue's (mapped to the rest configuration through their face, merged
    within ``merge_fraction * h_min`` [m], at most ``max_points``; none is inserted closer than that
    to any vertex, so their edges do not shorten the stable step), removes those the tool has left by
    more than ``release_distance`` [m] (default ``2 h_min``: the band is the hysteresis), and every
    ``adapt_interval`` calls grades the mesh with the sizing field ``h = min(h_max, h_min + slope d)``
    around the contact (``d`` the rest distance [m] to balls of ``contact_radius`` [m], default
    ``3 h_min``, around it), coarsening where the tool has gone. ``ring_sweeps``: the relaxation of
    each removal's ring in those passes (see :class:`Multiresolution`); 0 by default, since a ring
    relaxed with the contact ignored moves towards the smoothed accelerations of the region the tool
    deforms, and on the organ scenario 2 sweeps changed the force error by at most 0.5 % in six runs
    (``viscera scenario organ --compare --seconds S --h-min H --ring-sweeps 2``, S = 0.5, 1 s,
    H = 9, 12, 15 mm, and without it; see the README).

    ``adapt_interval``: calls between two of those passes (0: never). ``h_min``, ``h_max``: the
    sizing field's edge lengths [m] at the contact and its cap; ``slope``
    and ``merge_fraction`` are dimensionless; ``hysteresis`` (dimensionless): a tet is refined when
    its longest edge exceeds ``(1 + hysteresis) h``, a vertex removed when its longest edge is below
    ``h / (1 + hysteresis)`` (:meth:`Multiresolution.adapt`); ``min_edge_fraction`` (dimensionless,
    in [0, 1]), ``refine`` and ``coarsen``: those of the sizing field's passes, as in
    :meth:`Multiresolution.adapt` (C++ ``ToolRefinementOptions::adapt``).
    """

    def __init__(self, multires, h_min, *, h_max=math.inf, slope=0.5, merge_fraction=0.5, max_points=8,
                 release_distance=0.0, adapt_interval=16, hysteresis=0.5, contact_radius=0.0, ring_sweeps=0,
                 min_edge_fraction=0.4, refine=True, coarsen=True):
        self._multires = multires
        self._impl = _ToolRefinement(multires._impl, real(h_min, "h_min"), real(h_max, "h_max"), real(slope, "slope"),
                                     real(merge_fraction, "merge_fraction"), integer(max_points, "max_points"),
                                     real(release_distance, "release_distance"),
                                     integer(adapt_interval, "adapt_interval"), real(hysteresis, "hysteresis"),
                                     real(contact_radius, "contact_radius"), integer(ring_sweeps, "ring_sweeps"),
                                     real(min_edge_fraction, "min_edge_fraction"), flag(refine, "refine"),
                                     flag(coarsen, "coarsen"))

    def update(self, interaction, *, max_operations=None, max_microseconds=None):
        """One pass at the interaction's contact, within the budget (``max_operations``,
        ``max_microseconds`` [us]); returns what it did (points, released, adapted: counts and
        microseconds each; merged)."""
        return self._impl.update(interaction._impl, *_budget(max_operations, max_microseconds))

    @property
    def inserted(self):
        """Ids of the points inserted at the contact and not yet released."""
        return self._impl.inserted

    @property
    def release_distance(self):
        """[m]"""
        return self._impl.release_distance


def run_contact_loop(interaction, path, until, *, refinement=None, integrator="symplectic_euler",
                     max_operations=None, max_microseconds=None):
    """Runs the paper's iteration until the state's time reaches `until` [s]: the tool at
    ``path.at(t)``, collision detection, refinement (a :class:`ToolRefinement`, optional, within the
    budget per iteration: ``max_operations``, ``max_microseconds`` [us]), and one step of the stable size the current mesh allows. Returns a dict of
    per-iteration arrays: time, dt [s]; collision_us, refinement_us, relaxation_us [us]; locked_us
    [us], of refinement_us the longest single hold of the model's lock (exclusive) or the state's: the
    longest a thread stepping the model beside the refinement (a haptic loop) would have waited at
    once; vertices, tets; force (#I, 3) [N] on the tool; contact_faces."""
    return _run_contact_loop(interaction._impl, path, None if refinement is None else refinement._impl, real(until, "until"),
                             integrator, *_budget(max_operations, max_microseconds))
