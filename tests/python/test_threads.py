# SPDX-License-Identifier: GPL-3.0-or-later
"""The thread-safety contract: calls on one model and its states from several threads are serialised
by the engine, never a crash, a lost step or a torn mesh change (hardening issue, items 1 and 6).

The crash cases run in a subprocess, so that the test suite survives them.
"""

import threading

import numpy as np
import pytest

import viscera as vs
from helpers import insert_centroid, run_python


def block(n=2):
    return vs.make_model(vs.box(n), fixed=lambda x: x[:, 2] < 1e-9)


def test_thread_change_mesh_while_another_thread_steps_does_not_crash():
    # item 1: this segfaulted (change_mesh freed the arrays the stepping thread was using)
    result = run_python("""
        import threading, time
        import numpy as np
        import viscera as vs
        from helpers import insert_centroid

        for attempt in range(5):
            model = vs.make_model(vs.box(4), fixed=lambda x: x[:, 2] < 1e-9)
            state = vs.State(model)
            worker = threading.Thread(target=vs.step, args=(model, state, vs.StepOptions(integrator="implicit_euler"), 300))
            worker.start()
            time.sleep(0.02)
            for t in range(3):
                insert_centroid(model, state, t)  # while the worker is inside step
            worker.join()
            model.validate()
            assert np.isfinite(state.positions).all()
            assert state.n_vertices == model.n_vertices
        print("ok")
    """)
    assert result.returncode == 0 and "ok" in result.stdout, result.stderr[-3000:]


def test_concurrent_steps_on_one_state_lose_no_step():
    # item 6: two threads stepping one state used to lose steps; now each step runs whole, one after
    # the other, so the result is that of one thread taking all the steps
    model = block(4)
    options = vs.StepOptions(dt=1e-4)
    reference = vs.State(model)
    vs.step(model, reference, options, n=4000)

    state = vs.State(model)
    threads = [threading.Thread(target=vs.step, args=(model, state, options, 2000)) for _ in range(2)]
    for thread in threads:
        thread.start()
    for thread in threads:
        thread.join()
    assert state.time == reference.time
    assert np.array_equal(state.positions, reference.positions)
    assert np.array_equal(state.velocities, reference.velocities)


def test_concurrent_steps_of_two_states_of_one_model():
    # states of one model step in parallel (they share the model read-only)
    model = block(4)
    options = vs.StepOptions(dt=1e-4)
    reference = vs.State(model)
    vs.step(model, reference, options, n=1000)
    states = [vs.State(model) for _ in range(2)]
    threads = [threading.Thread(target=vs.step, args=(model, s, options, 1000)) for s in states]
    for thread in threads:
        thread.start()
    for thread in threads:
        thread.join()
    for s in states:
        assert np.array_equal(s.positions, reference.positions)


def test_a_state_left_behind_by_a_mesh_change_is_refused_not_corrupted():
    model = block()
    state, other = vs.State(model), vs.State(model)
    insert_centroid(model, state, 0)  # carries `state` over; `other` is sized for the old topology
    with pytest.raises(ValueError, match="another model or topology"):
        vs.step(model, other, vs.StepOptions())
    vs.reset(model, other)  # sizes it for the new topology
    vs.step(model, other, vs.StepOptions())


def test_stress_threads_step_change_and_read():
    # the stress test: 2 threads stepping, 1 changing the mesh, 1 reading views, 10^4
    # operations in all, with the invariants checked as they go and at the end (in a subprocess:
    # before the thread-safety work this crashed the interpreter)
    result = run_python("import test_threads; test_threads.stress(10_000); print('ok')", timeout=900)
    assert result.returncode == 0 and "ok" in result.stdout, result.stderr[-3000:] + result.stdout[-2000:]


def stress(total):
    """Runs `total` operations: two threads step one state, one changes its mesh, one reads views."""
    model = block(2)
    state = vs.State(model)
    options = vs.StepOptions(dt=1e-4)
    errors, counts = [], {"step": 0, "change": 0, "read": 0}
    done = threading.Event()
    lock = threading.Lock()

    def count(kind):
        with lock:
            counts[kind] += 1
            if sum(counts.values()) >= total:
                done.set()

    def stepper():
        while not done.is_set():
            vs.step(model, state, options, n=2)
            count("step")

    def changer():
        k = 0
        while not done.is_set():
            if k % 2 == 0:
                insert_centroid(model, state, k % model.n_tets)
            else:
                remove_last_vertex(model, state)
            k += 1
            count("change")

    def reader():
        while not done.is_set():
            try:
                # view.copy() is the consistent read (under the state's lock); np.array(view) while
                # another thread steps would race with the step (ThreadSanitizer says so)
                positions, tets = state.positions, model.tets
                x = positions.copy()
                if not np.isfinite(x).all():
                    errors.append("non-finite positions")
                if x.shape[1] != 3:
                    errors.append(f"positions shape {x.shape}")
                if tets.copy().max() >= len(x) + 1:
                    errors.append("a tet index beyond the vertices")
            except vs.StaleViewError:
                pass  # the mesh changed between taking the view and reading it: that is the contract
            count("read")

    def guard(target):
        def run():
            try:
                target()
            except Exception as error:  # noqa: BLE001 - any failure in a thread fails the test
                errors.append(repr(error))
                done.set()
        return run

    threads = [threading.Thread(target=guard(f)) for f in (stepper, stepper, changer, reader)]
    for thread in threads:
        thread.start()
    for thread in threads:
        thread.join(timeout=600)
    assert not errors, errors[:5]
    print(counts)
    assert sum(counts.values()) >= total and all(counts.values()), counts
    model.validate()
    assert state.n_vertices == model.n_vertices
    vs.step(model, state, options, n=10)
    assert np.isfinite(state.positions).all()


def remove_last_vertex(model, state):
    """Undoes the last centroid insertion (its vertex is the last one and has 4 tets around it)."""
    mesh = model.rest_mesh()
    n = len(mesh.vertices) - 1
    star = [t for t, row in enumerate(mesh.tets) if n in row]
    if len(star) != 4:
        return
    corners = sorted(set(mesh.tets[star].ravel()) - {n})
    row = mesh.tets[star[0]].copy()
    row[list(row).index(n)] = [c for c in corners if c not in row][0]
    tets = np.vstack([np.delete(mesh.tets, star, axis=0), row[None]])
    if vs.TetMesh(mesh.vertices[:n], tets).tet_volumes()[-1] < 0:
        tets[-1, [0, 1]] = tets[-1, [1, 0]]
    sources = np.full((n, 4), -1, dtype=np.int32)
    weights = np.zeros((n, 4))
    sources[:, 0], weights[:, 0] = np.arange(n), 1.0
    vs.change_mesh(model, state, vs.TetMesh(mesh.vertices[:n], tets), sources, weights)


def test_reading_an_interaction_beside_its_loop():
    # the contacts and the contact result were copied after the interaction's mutex was let go, and
    # .tool handed out the interaction's own tool (written beside collide: a use-after-free)
    model = block(3)
    state = vs.State(model)
    contact = vs.Interaction(model, state, vs.make_probe())
    top = np.array([0.0612, 0.0587, 0.1])
    done = threading.Event()
    errors = []

    def loop():
        try:
            for k in range(300):
                contact.set_pose(vs.Pose(top - [0.0, 0.0, 0.004 * (k % 3)]))
                contact.collide()
                contact.relax(vs.StepOptions())
        except Exception as e:  # noqa: BLE001 (reported below)
            errors.append(e)
        finally:
            done.set()

    worker = threading.Thread(target=loop)
    worker.start()
    reads = 0
    while not done.is_set():
        assert len(contact.tool.boxes) == 2
        contact.contact, contact.force
        found = contact.collide()
        assert found["points"].shape[1] == 3
        reads += 1
    worker.join()
    assert not errors, errors
    assert reads > 0


def test_interactions_made_and_read_beside_a_refining_thread_follow_every_change():
    # an Interaction on a Multiresolution read the boundary, then asked to follow: a change that a
    # refining thread made in between was missed (its tree then out of date for good), and the
    # follower list grew while that thread's change walked it
    model = block(3)
    state = vs.State(model)
    mr = vs.Multiresolution(model, states=[state])
    tool = vs.make_probe()
    done = threading.Event()
    errors = []

    def refine():
        try:
            for k in range(150):
                centre = [0.02 + 0.06 * (k % 5) / 4, 0.05, 0.05]
                mr.refine_region(centre, 0.02, 0.008, max_operations=8)
                mr.adapt(0.008, points=[centre], hysteresis=0.2, max_operations=8)
        except Exception as e:  # noqa: BLE001 (reported below)
            errors.append(e)
        finally:
            done.set()

    worker = threading.Thread(target=refine)
    worker.start()
    made = []
    while not done.is_set():
        made.append(vs.Interaction(model, state, tool, multires=mr))
        assert made[-1].n_faces > 0 and mr.n_vertices > 0 and len(mr.boundary()[0]) > 0
    worker.join()
    assert not errors, errors
    assert len(made) > 1
    faces = len(mr.boundary()[0])
    for interaction in made:
        interaction.collide()  # (refused if it missed a change)
        assert interaction.n_faces == faces


def test_daemon_threads_in_engine_calls_at_exit_do_not_abort_the_process():
    # Python ends a thread that takes the GIL back during finalization with pthread_exit, whose
    # unwinding through the bindings aborted the process ("terminate called without an active
    # exception", status 134) every time a daemon thread was stepping at exit
    result = run_python("""
        import threading, time
        import viscera as vs
        model = vs.make_model(vs.box(4), fixed=lambda x: x[:, 2] < 1e-9)
        state, other = vs.State(model), vs.State(model)
        mr = vs.Multiresolution(model, [state, other])
        def stepping():
            while True:
                vs.step(model, state, vs.StepOptions(), n=50)
        def refining():
            while True:
                added = mr.insert([[0.051, 0.052, 0.049]])["added_vertices"]
                if len(added):
                    mr.remove(added)
        def simulating():
            while True:
                vs.simulate(model, other, vs.StepOptions(), 0.02, [0], 1e-3)
        for loop in (stepping, refining, simulating):
            threading.Thread(target=loop, daemon=True).start()
        time.sleep(0.5)
        print("exit", flush=True)
    """, timeout=60)
    assert result.returncode == 0 and "exit" in result.stdout, (result.returncode, result.stderr[-2000:])
