# SPDX-License-Identifier: GPL-3.0-or-later
"""The bounding-volume hierarchy over the tissue's boundary triangles (C++ ``SurfaceTree``,
include/viscera/surface_tree.hpp), for collision queries of one's own: built at a state's positions,
refitted to later ones (the hierarchy kept), patched from the change records of a live mesh.

    tree = vs.SurfaceTree(model, state, *mr.boundary())   # the live mesh's faces, by persistent id
    mr.recording = True
    ...                                                   # steps, and changes of the live mesh
    tree.update(model, state, mr.take_changes())          # every change since the last update
    tree.refit(state)
    touched = tree.query(vs.Obb(centre, axes, half_extents))  # face indices, exact overlap

Every length in metres. Face indices (0..n_faces-1) may move at a change; ``faces()`` gives each
index's persistent id and vertex slots."""

from __future__ import annotations

import numpy as np

from ._viscera import _SurfaceTree
from .multires import _id_rows, _ids, _points

__all__ = ["SurfaceTree"]


def _slot_rows(rows, width, what):
    array = np.asarray(rows)
    if array.size == 0:
        return np.zeros((0, width), dtype=np.int32)
    shape = (width,) if width > 1 else ()
    if not np.issubdtype(array.dtype, np.integer) or array.shape[1:] != shape:
        raise ValueError(f"{what} must be integer slots of shape (n,{' ' + str(width) if width > 1 else ''})")
    if array.min() < 0 or array.max() >= 2**31:
        raise ValueError(f"{what} must be slots in [0, 2^31)")
    return np.ascontiguousarray(array.astype(np.int32).reshape(-1, width))


def _net_change(changes):
    """The changes' net effect on the boundary faces and the vertex slots, as one record: faces removed
    that were there before the first (added and removed again: neither), faces added that are there
    after the last, and the vertex slot maps from before the first to after the last."""
    removed_faces, added = [], {}  # added: face id -> its vertex ids, in the order they came
    current = {}   # element key -> its slot now (None: removed); keys ('old', slot before) or ('new', k)
    at = {}        # slot now -> the key of the element there (those tracked)
    fresh = 0
    for change in changes:
        for face in np.asarray(change["removed_faces"]).tolist():
            if face in added:
                del added[face]
            else:
                removed_faces.append(face)
        for face, vertices in zip(np.asarray(change["added_face_ids"]).tolist(), np.asarray(change["added_faces"]).tolist()):
            added[face] = vertices
        slots = change["vertex_slots"]
        removed = np.asarray(slots["removed"]).tolist()
        moved = [tuple(m) for m in np.asarray(slots["moved"]).reshape(-1, 2).tolist()]
        key_of = {slot: at.get(slot, ("old", slot)) for slot in removed + [b for b, _ in moved]}
        for slot in removed:
            at.pop(slot, None)
            current[key_of[slot]] = None
        for before, _ in moved:
            at.pop(before, None)
        for before, after in moved:
            current[key_of[before]] = after
            at[after] = key_of[before]
        for slot in np.asarray(slots["added"]).tolist():
            current[("new", fresh)] = slot
            at[slot] = ("new", fresh)
            fresh += 1
    net_removed = sorted(k[1] for k, slot in current.items() if k[0] == "old" and slot is None)
    net_moved = sorted((k[1], slot) for k, slot in current.items() if k[0] == "old" and slot is not None and slot != k[1])
    net_added = sorted(slot for k, slot in current.items() if k[0] == "new" and slot is not None)
    return removed_faces, list(added), list(added.values()), net_removed, net_moved, net_added


class SurfaceTree:
    """Axis-aligned boxes over boundary triangles in the deformed configuration.

    ``SurfaceTree(model, state)``: over the boundary of the model's rest mesh, face ids 0..F-1;
    ``SurfaceTree(model, state, face_ids, faces)``: over the given faces ((F,) persistent ids and
    (F, 3) vertex ids, outward: ``Multiresolution.boundary()``), which ``update`` then follows.
    ValueError for a face naming a vertex the model lacks, a repeated face id, or a state not sized
    for the model's topology. After a change of the model's mesh (a renumber's too) ``refit``, ``query``,
    ``query_box``, ``faces``, ``bounds`` and ``validate`` raise ValueError until ``update`` has
    followed it, as they do for a state of another model or topology. The tree keeps the model alive and takes the model's and the state's locks while it
    reads them; one call at a time (it serialises its own)."""

    def __init__(self, model, state, face_ids=None, faces=None):
        if (face_ids is None) != (faces is None):
            raise ValueError("give both face_ids and faces, or neither (the rest mesh's boundary)")
        if faces is not None:
            face_ids, faces = _ids(face_ids, "face ids"), _id_rows(faces, 3, "faces")
        self._impl = _SurfaceTree(model, state, face_ids, faces)

    def refit(self, state):
        """Recomputes every box at the state's positions, keeping the hierarchy (O(F), no allocation)."""
        self._impl.refit(state)

    def update(self, model, state, changes):
        """Follows the changes of the model's mesh since the tree was built or last updated, after they
        were applied (the model and the state as the last left them): ``changes`` the records of
        ``Multiresolution.take_changes()`` in order (a list, or one record), their boundary faces and
        vertex slot maps taken together. Local: the removed faces' leaves removed, moved vertex slots
        renamed, the added faces inserted at the state's positions. ValueError, and nothing changed,
        for records that do not fit the tree and the model (one left out, say)."""
        if hasattr(changes, "keys"):
            changes = [changes]
        for change in changes:
            lacking = [k for k in ("removed_faces", "added_face_ids", "added_faces", "vertex_slots") if k not in change]
            if lacking:
                raise ValueError(f"a change record lacks {', '.join(lacking)} (give the records of Multiresolution.take_changes())")
        removed_faces, added_ids, added_faces, removed, moved, added = _net_change(changes)
        self._impl.update(model, state, _ids(removed_faces, "removed face ids"), _ids(added_ids, "added face ids"),
                          _id_rows(added_faces, 3, "added_faces"), _slot_rows(removed, 1, "removed vertex slots"),
                          _slot_rows(moved, 2, "moved vertex slots"), _slot_rows(added, 1, "added vertex slots"))

    def query(self, box):
        """Indices of the faces whose triangle overlaps the oriented box (``Obb``) exactly, at the
        positions of the last refit, build or update; each once. ValueError for a box that
        ``Obb.validate`` refuses."""
        return self._impl.query(box)

    def query_box(self, lo, hi):
        """Indices of the faces whose bounding box overlaps the axis-aligned box [lo, hi] [m] (a
        superset of the exact answer)."""
        lo, hi = _points(lo, "lo"), _points(hi, "hi")
        if len(lo) != 1 or len(hi) != 1:
            raise ValueError("lo and hi are one point each [m]")
        return self._impl.query_box(lo[0], hi[0])

    @property
    def n_faces(self):
        return self._impl.n_faces

    def faces(self):
        """Each face index's persistent id (F,) and vertex slots (F, 3)."""
        return self._impl.faces()

    def bounds(self):
        """(lo, hi) [m] of every face's box (lo > hi without faces)."""
        return self._impl.bounds()

    @property
    def depth(self):
        """Of the deepest leaf (0: a single leaf, or no face)."""
        return self._impl.depth

    def validate(self, state):
        """Raises RuntimeError unless every node's box contains its children's, every face's box is its
        triangle's at the state's positions, and ids and slots are consistent."""
        self._impl.validate(state)

    def __repr__(self):
        return f"SurfaceTree({self.n_faces} faces, depth {self.depth})"
