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
change of the mesh (refinement at the contact inserts points at ``found["points"]``).
"""

from __future__ import annotations

from ._viscera import ContactOptions, Twist, _Interaction

__all__ = ["Interaction"]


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
    """

    def __init__(self, model, state, tool, *, multires=None, faces=True, iterations=2):
        options = ContactOptions()
        options.faces = bool(faces)
        options.iterations = int(iterations)
        if multires is None:
            self._impl = _Interaction(model, state, tool, options)
        else:
            if multires.model is not model:
                raise ValueError("multires is the live mesh of another model")
            ids, vertices = multires.boundary()
            self._impl = _Interaction(model, state, tool, options, ids, vertices)
            multires._follow(self)
        self._model, self._state, self._multires = model, state, multires

    def set_pose(self, pose, velocity=None):
        """Moves the tool: a :class:`Pose` and, for the contact response, its :class:`Twist`."""
        self._impl.set_pose(pose, velocity if velocity is not None else Twist())

    @property
    def tool(self):
        """The tool at its current pose (a copy)."""
        return self._impl.tool

    def collide(self):
        """First half: refits the surface tree to the state and finds what the tool touches.

        Returns a dict: ``faces`` (indices into the surface tree), ``face_box`` (the tool box of
        each) and ``points`` (#P x 3 [m], where the tool's surface crosses the tissue's)."""
        return self._impl.collide()

    def relax(self, options):
        """Second half: one step of the tissue with `options` (a :class:`viscera.StepOptions`), then
        the contact response at the tool's pose. Returns the step's :class:`viscera.StepInfo`."""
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
        """What the last contact response did: force, torque, impulse, vertices, faces, max_depth."""
        return self._impl.contact

    @property
    def n_faces(self):
        """Faces of the tissue's surface the tree holds."""
        return self._impl.n_faces
