# SPDX-License-Identifier: GPL-3.0-or-later
"""The surface tree from Python: built over a live mesh's boundary, following its change records,
queries equal to a fresh tree's, and bad input refused."""

import numpy as np
import pytest

import viscera as vs


def live_block(n=4):
    model = vs.make_model(vs.box(n), fixed=lambda x: x[:, 2] < 1e-9)
    state = vs.State(model)
    return model, state, vs.Multiresolution(model, [state])


def rotated_to_least(rows):
    """Each triangle (vertex ids) rotated to start at its least id: the same oriented face."""
    rows = np.asarray(rows)
    k = np.argmin(rows, axis=1)
    return [tuple(int(r[(k0 + j) % 3]) for j in range(3)) for r, k0 in zip(rows, k)]


def boxes():
    rng = np.random.default_rng(5)
    for _ in range(30):
        q, _ = np.linalg.qr(rng.normal(size=(3, 3)))
        if np.linalg.det(q) < 0:
            q[:, 0] *= -1
        yield vs.Obb(rng.uniform(-0.01, 0.11, 3), q, rng.uniform(0.002, 0.03, 3))


def same_as_fresh(tree, model, state, mr):
    """The tree holds the live mesh's boundary faces (ids, oriented vertices) and answers every query as
    a tree built anew over them does."""
    tree.refit(state)
    tree.validate(state)
    face_ids, faces = mr.boundary()
    ids, slots = tree.faces()
    assert sorted(ids.tolist()) == sorted(face_ids.tolist())
    vertex_ids = np.asarray(model.vertex_ids)
    expected = dict(zip(face_ids.tolist(), rotated_to_least(faces)))
    assert all(expected[i] == f for i, f in zip(ids.tolist(), rotated_to_least(vertex_ids[slots])))
    fresh = vs.SurfaceTree(model, state, face_ids, faces)
    fresh_ids = fresh.faces()[0]
    hits = 0
    for box in boxes():
        found = sorted(ids[tree.query(box)].tolist())
        assert found == sorted(fresh_ids[fresh.query(box)].tolist())
        hits += len(found)
    assert hits > 0


def test_a_surface_tree_follows_a_live_mesh_from_its_change_records():
    model, state, mr = live_block()
    tree = vs.SurfaceTree(model, state, *mr.boundary())
    assert tree.n_faces == len(mr.boundary()[0]) and tree.depth > 0
    lo, hi = tree.bounds()
    assert np.allclose(lo, 0.0) and np.allclose(hi, 0.1)
    mr.recording = True
    refined = mr.refine_region([0.05, 0.05, 0.1], 0.02, 0.01)
    assert refined["split"] > 0  # (the boundary changed)
    tree.update(model, state, mr.take_changes())  # the refinement's records at once
    same_as_fresh(tree, model, state, mr)
    vs.step(model, state, vs.StepOptions(dt=2e-6), n=50)
    # the first half of the added vertices removed: later ones take their slots (moved vertex slots)
    added = np.sort(mr.non_reference_vertices())
    assert mr.remove(added[: len(added) // 2])["removed"] == len(added) // 2
    changes = mr.take_changes()
    assert sum(len(c["vertex_slots"]["moved"]) for c in changes) > 0
    tree.update(model, state, changes)
    same_as_fresh(tree, model, state, mr)
    coarsened = mr.adapt(0.05, points=[[0.0, 0.0, 0.0]])  # (coarsens what is left of the refinement)
    assert coarsened["removed"] > 0
    tree.update(model, state, mr.take_changes())
    same_as_fresh(tree, model, state, mr)


def test_a_record_left_out_is_refused_and_the_tree_kept():
    model, state, mr = live_block(3)
    tree = vs.SurfaceTree(model, state, *mr.boundary())
    mr.recording = True
    mr.refine_region([0.05, 0.05, 0.1], 0.02, 0.01)
    changes = mr.take_changes()
    assert len(changes) > 2
    n = tree.n_faces
    with pytest.raises(ValueError, match="SurfaceTree::update"):
        tree.update(model, state, changes[1:])
    assert tree.n_faces == n
    tree.update(model, state, changes)
    same_as_fresh(tree, model, state, mr)
    # a record whose slot maps leave a kept face on a slot past the model's vertices (its move left
    # out), or put a vertex onto one that keeps its faces: refused (a refit read past the positions)
    mr.insert([[0.051, 0.047, 0.052]])  # an interior vertex, then one on the top face (with faces)
    mr.insert([[0.052, 0.049, 0.1]])
    tree.update(model, state, mr.take_changes())
    first = int(np.sort(mr.non_reference_vertices())[0])
    mr.remove([first])  # the last vertex, on the top face, takes its slot
    (change,) = mr.take_changes()
    ((before, after),) = change["vertex_slots"]["moved"]
    none = np.zeros((0, 2), dtype=np.int32)
    for slots, message in (({"removed": [after], "moved": none, "added": []}, f"vertex slot {before} keeps its faces"),
                           ({"removed": [after], "moved": [[before, 0]], "added": []}, f"slot {before} moves onto slot 0")):
        with pytest.raises(ValueError, match=message):
            tree.update(model, state, dict(change, vertex_slots=slots))
    tree.update(model, state, change)
    same_as_fresh(tree, model, state, mr)


def test_bad_surface_tree_input_is_refused_naming_it():
    model, state, mr = live_block(2)
    face_ids, faces = mr.boundary()
    with pytest.raises(ValueError, match="give both face_ids and faces"):
        vs.SurfaceTree(model, state, face_ids)
    with pytest.raises(ValueError, match="give both face_ids and faces"):  # (the binding: faces without ids read none)
        vs._viscera._SurfaceTree(model, state, None, faces)
    with pytest.raises(ValueError, match="repeat|twice"):
        vs.SurfaceTree(model, state, np.zeros(len(face_ids), dtype=np.uint64), faces)
    unknown = faces.copy()
    unknown[0, 0] = 10**9
    with pytest.raises(ValueError, match="1000000000"):
        vs.SurfaceTree(model, state, face_ids, unknown)
    with pytest.raises(ValueError, match="face ids are >= 0"):
        vs.SurfaceTree(model, state, -np.ones(len(face_ids), dtype=np.int64), faces)
    with pytest.raises(ValueError, match="shape"):
        vs.SurfaceTree(model, state, face_ids, faces[:, :2])
    other = vs.make_model(vs.box(3))
    with pytest.raises(ValueError, match="not sized for the model"):
        vs.SurfaceTree(other, state)
    tree = vs.SurfaceTree(model, state)  # the rest mesh's boundary, ids 0..F-1
    assert sorted(tree.faces()[0].tolist()) == list(range(tree.n_faces))
    for bad, fault in ((vs.Obb([np.nan, 0, 0], np.eye(3), [1, 1, 1]), "not finite"),
                       (vs.Obb([0, 0, 0], np.eye(3), [1, -1, 1]), "half extent <= 0"),
                       (vs.Obb([0, 0, 0], 2 * np.eye(3), [1, 1, 1]), "orthonormal")):
        with pytest.raises(ValueError, match=f"the box has .*{fault}"):  # (a NaN box found nothing, in silence)
            tree.query(bad)
    with pytest.raises(ValueError, match="lacks removed_faces"):
        tree.update(model, state, [{}])
    with pytest.raises(ValueError, match="lo and hi"):
        tree.query_box([[0, 0, 0], [1, 1, 1]], [1, 1, 1])
    assert len(tree.query_box([-1, -1, -1], [1, 1, 1])) == tree.n_faces


def test_a_surface_tree_refitted_in_one_thread_while_another_steps_and_queries():
    import threading

    model, state, mr = live_block(3)
    tree = vs.SurfaceTree(model, state, *mr.boundary())
    stop, errors, found = threading.Event(), [], []
    box = vs.Obb([0.05, 0.05, 0.1], np.eye(3), [0.02, 0.02, 0.01])

    def refitter():
        try:
            while not stop.is_set():
                tree.refit(state)  # (the state's lock: a step is not half-written)
                found.append(len(tree.query(box)))
        except Exception as e:  # noqa: BLE001
            errors.append(e)

    thread = threading.Thread(target=refitter)
    thread.start()
    try:
        for _ in range(50):
            vs.step(model, state, vs.StepOptions(dt=2e-6), n=5)
            found.append(len(tree.query_box([0.03, 0.03, 0.09], [0.07, 0.07, 0.11])))
    finally:
        stop.set()
        thread.join()
    assert not errors and min(found) > 0
    tree.refit(state)
    tree.validate(state)


def test_a_tree_not_updated_after_a_change_is_refused_until_it_is():
    model, state, mr = live_block(3)
    tree = vs.SurfaceTree(model, state, *mr.boundary())
    mr.recording = True
    maps = mr.renumber()  # every slot may move, the count stays (the tree compared counts only)
    assert len(maps["vertex_slots"]["moved"]) > 0
    box = vs.Obb([0.05, 0.05, 0.1], np.eye(3), [0.01, 0.01, 0.002])
    stale = "changed since the tree was built or last updated"
    for call in (lambda: tree.refit(state), lambda: tree.validate(state), lambda: tree.query(box),
                 lambda: tree.query_box([0, 0, 0], [1, 1, 1]), tree.faces, tree.bounds):
        with pytest.raises(ValueError, match=stale):
            call()
    tree.update(model, state, mr.take_changes())
    same_as_fresh(tree, model, state, mr)
    # a state of another model with as many vertices, and one not reset since a change
    twin = vs.make_model(vs.box(3))
    vs.Multiresolution(twin)
    with pytest.raises(ValueError, match="not at the tree's model and topology"):
        tree.refit(vs.State(twin))
    behind = vs.State(model)
    mr.insert([[0.051, 0.047, 0.052]])
    tree.update(model, state, mr.take_changes())
    with pytest.raises(ValueError, match="not at the tree's model and topology"):
        tree.validate(behind)
    with pytest.raises(ValueError, match="over another model"):
        tree.update(twin, vs.State(twin), [])
