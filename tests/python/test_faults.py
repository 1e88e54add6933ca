# SPDX-License-Identifier: GPL-3.0-or-later
"""Numerical faults are reported, not carried on (item 4), and long calls stop on Ctrl-C (item 5)."""

import json
import signal
import subprocess
import sys
import time

import numpy as np
import pytest

import viscera as vs
from helpers import run_python


def block(n=2, **fields):
    return vs.make_model(vs.box(n), fixed=lambda x: x[:, 2] < 1e-9, **fields)


def free_vertex(model):
    return int(np.flatnonzero(model.fixed == 0)[3])


@pytest.mark.parametrize("integrator", ["symplectic_euler", "implicit_euler", "implicit_damping"])
@pytest.mark.parametrize("what, value", [("positions", np.nan), ("velocities", np.inf), ("velocities", -np.inf)])
def test_a_non_finite_value_raises_divergence_error_naming_the_vertex(integrator, what, value):
    model = block()
    state = vs.State(model)
    vs.step(model, state, vs.StepOptions(integrator=integrator), n=3)
    v = free_vertex(model)
    getattr(state, what)[v, 1] = value
    t = state.time
    with pytest.raises(vs.DivergenceError) as caught:
        vs.step(model, state, vs.StepOptions(integrator=integrator), n=50)
    error = caught.value
    assert isinstance(error, RuntimeError)
    # found on the first step: the vertex itself, or a neighbour its forces reached
    assert error.vertex == v or any({error.vertex, v} == set(s) for s in model.springs.tolist())
    assert "not finite" in str(error)
    assert error.time == pytest.approx(t + vs.stable_dt(model, integrator))
    assert f"vertex {error.vertex}" in str(error) and "\n" not in str(error)


@pytest.mark.parametrize("integrator", ["symplectic_euler", "implicit_damping"])
def test_a_time_step_far_above_the_stable_one_is_caught_before_the_values_overflow(integrator):
    model = block(4)
    state = vs.State(model)
    dt = 20 * vs.stable_dt(model, integrator)
    with pytest.raises(vs.DivergenceError, match="stable step") as caught:
        vs.step(model, state, vs.StepOptions(integrator=integrator, dt=dt), n=100_000)
    # caught when a spring passes 10 times its rest length, long before the values overflow
    assert np.nanmax(np.abs(np.asarray(state.positions))) < 1e30
    assert caught.value.time <= 100_000 * dt


@pytest.mark.parametrize("dt, n", [(1.0, 3), (1.0, 16), (1e30, 3)])
def test_a_few_explicit_steps_far_beyond_the_stable_one_raise(dt, n):
    # every step beyond 1.5 times the stable one is checked: 3 steps of 1e30 s handed back a state at
    # 1e191 m, 16 of 1 s one at 1e83 m, without an error (one step in 16 was checked)
    model = block(4)
    state = vs.State(model)
    with pytest.raises(vs.DivergenceError, match="stable step"):
        vs.step(model, state, vs.StepOptions(dt=dt), n=n)
    assert state.time == pytest.approx(2 * dt)  # at the second step (the check reads the positions before it)


@pytest.mark.parametrize("integrator", ["symplectic_euler", "implicit_euler"])
def test_a_step_that_would_not_advance_the_time_is_refused(integrator):
    # at 1e12 s a step of 1e-5 s left the time where it was while the body moved (and the automatic one
    # advanced it by 0.1099 s in 100 steps of 1.086 ms)
    model = block()
    state = vs.State(model)
    state.time = 1e12
    before = np.asarray(state.positions).copy()
    for dt in (1e-5, None):
        with pytest.raises(ValueError, match="too large to advance"):
            vs.step(model, state, vs.StepOptions(dt=dt or "auto", integrator=integrator), n=5)
    assert np.array_equal(np.asarray(state.positions), before) and state.time == 1e12
    state.time = 1e3  # far enough from the round-off: steps
    vs.step(model, state, vs.StepOptions(integrator=integrator), n=2)


def test_simulate_refuses_sample_times_the_run_cannot_resolve_and_does_not_hang():
    # the sum of sample intervals stopped growing once the time passed 2**20 s, and the loop that passed
    # the sample times ran for ever, deaf to Ctrl-C
    result = run_python("""
        import viscera as vs
        model = vs.make_model(vs.box(2), fixed=lambda x: x[:, 2] < 1e-9)
        state = vs.State(model)
        state.time = 2**20 - 0.0005
        try:
            vs.simulate(model, state, vs.StepOptions(dt=1e-3), duration=0.002, probes=[0], sample_interval=1e-10)
        except ValueError as error:
            assert "does not advance" in str(error), error
            print("refused")
        state.time = 0.0
        times, _ = vs.simulate(model, state, vs.StepOptions(dt=1e-4), duration=0.01, probes=[0], sample_interval=1e-3)
        assert len(times) == 11, times
    """, timeout=60)
    assert result.returncode == 0 and "refused" in result.stdout, result.stderr[-2000:]


@pytest.mark.parametrize("field", ["tolerance", "cg_tolerance"])
def test_solve_static_refuses_an_infinite_tolerance(field):
    # tolerance=inf claimed convergence after 0 iterations with a residual of 0.82 N
    model = block()
    options = vs.StaticOptions()
    setattr(options, field, float("inf"))
    with pytest.raises(ValueError, match="finite"):
        vs.solve_static(model, vs.State(model), options)


def test_simulate_raises_divergence_error_too():
    model = block()
    state = vs.State(model)
    state.velocities[free_vertex(model)] = np.nan
    with pytest.raises(vs.DivergenceError):
        vs.simulate(model, state, vs.StepOptions(), 0.01, [0], 1e-3)


def test_solve_static_on_a_non_finite_state_raises_and_does_not_claim_convergence():
    # item 4: an all-NaN state used to report converged=True with residual 0
    model = block()
    state = vs.State(model)
    state.positions[:] = np.nan
    with pytest.raises(vs.DivergenceError, match="non-finite"):
        vs.solve_static(model, state)
    state = vs.State(model)
    state.positions[free_vertex(model), 0] = np.inf
    with pytest.raises(vs.DivergenceError, match=f"vertex {free_vertex(model)}"):
        vs.solve_static(model, state)


def test_step_info_reports_convergence_of_the_implicit_solvers():
    model = block(4)
    state = vs.State(model)
    assert vs.step(model, state, vs.StepOptions(integrator="implicit_euler")).converged
    starved = vs.StepOptions(integrator="implicit_euler", max_newton_iterations=1, max_cg_iterations=1)
    state.velocities[:] = 0.5 * (model.fixed == 0)[:, None]
    assert not vs.step(model, state, starved).converged
    assert vs.step(model, state, vs.StepOptions()).converged  # explicit: nothing to converge


def test_bench_flags_divergence_with_the_same_check(tmp_path):
    # item 4: --dt-scale 4 reported "diverged": false with errors of 1e32 m
    out = tmp_path / "bench.json"
    result = subprocess.run([sys.executable, "-m", "viscera", "bench", "step", "--integrators", "--sizes", "2",
                             "--repeats", "1", "--dt-scale", "4", "--json", str(out)],
                            capture_output=True, text=True, timeout=600)
    assert result.returncode == 0, result.stderr[-2000:]
    rows = json.loads(out.read_text())["results"]
    for row in rows:
        if row["diverged"]:
            assert row["max_error_m"] is None
        else:
            assert row["max_error_m"] < 1.0, row  # not diverged means a bounded error
    explicit = [r for r in rows if r["integrator"] == "symplectic_euler"]
    assert all(r["diverged"] for r in explicit)


@pytest.mark.parametrize("call", [
    "vs.step(model, state, vs.StepOptions(), n=10**9)",
    "vs.simulate(model, state, vs.StepOptions(), 1e6, [0], 1.0)",
    "vs.solve_static(model, state, options)",
])
def test_ctrl_c_stops_a_long_call_and_leaves_a_consistent_state(call):
    # item 5: Ctrl-C was ignored until the call ended
    code = f"""
        import sys, time
        import numpy as np
        import viscera as vs
        model = vs.make_model(vs.box(6), fixed=lambda x: x[:, 2] < 1e-9)
        state = vs.State(model)
        options = vs.StaticOptions()
        # an endless solve: Newton to a zero residual (the preconditioned CG solves box6 exactly in a few
        # iterations: with the CG's limits alone the solve converged in 0.45 s, and raced the signal)
        options.max_cg_iterations, options.cg_tolerance = 10**8, 1e-300
        options.max_iterations, options.tolerance = 10**8, 0.0
        print("started", flush=True)
        try:
            {call}
        except KeyboardInterrupt:
            stopped = time.monotonic()
            vs.step(model, state, vs.StepOptions(), n=5)  # the state is usable
            assert np.isfinite(state.positions).all()
            print("interrupted", stopped, flush=True)
            sys.exit(0)
        print("not interrupted", flush=True)
    """
    words, latency = interrupt(code)
    assert words[0] == "interrupted", words
    assert latency < 1.0  # measured about 0.05 s: the engine looks for signals every 50 ms


def interrupt(code, delay=0.5):
    """Runs code in a fresh interpreter, sends it SIGINT `delay` s after it prints "started", and
    returns the words it printed after that and the seconds from the signal to the time it printed
    second (a time.monotonic() of its own)."""
    child = subprocess.Popen([sys.executable, "-c", __import__("textwrap").dedent(code)], stdout=subprocess.PIPE,
                             stderr=subprocess.PIPE, text=True)
    assert child.stdout.readline().strip() == "started"
    time.sleep(delay)  # inside the call
    sent = time.monotonic()
    child.send_signal(signal.SIGINT)
    try:
        out, err = child.communicate(timeout=60)
    except subprocess.TimeoutExpired:
        child.kill()
        pytest.fail("the call did not stop on SIGINT")
    assert child.returncode == 0, err[-2000:]
    words = out.split()
    return words, (float(words[1]) - sent if len(words) > 1 else None)


@pytest.mark.parametrize("call", [
    "mr.refine_region(centre, 1.0, 0.002)",
    "mr.adapt(0.002, slope=0.0, points=[centre])",
    "mr.insert(np.random.default_rng(1).uniform(0.0, 0.1, (200000, 3)))",
])
def test_ctrl_c_stops_a_long_refinement_between_two_operations(call):
    # a refinement call ignored Ctrl-C (refine_region to 2 mm on this 0.1 m box takes about 10 s)
    words, latency = interrupt(f"""
        import sys, time
        import numpy as np
        import viscera as vs
        model = vs.make_model(vs.box(6), fixed=lambda x: x[:, 2] < 1e-9)
        state = vs.State(model)
        mr = vs.Multiresolution(model, states=[state])
        before, centre = mr.n_vertices, model.rest_positions.mean(axis=0)
        print("started", flush=True)
        try:
            {call}
        except KeyboardInterrupt:
            stopped = time.monotonic()
            mr.validate()  # the mesh, the model and the state agree
            vs.step(model, state, vs.StepOptions(), n=5)
            assert np.isfinite(state.positions).all() and mr.n_vertices > before
            print("interrupted", stopped, mr.n_vertices - before, flush=True)
            sys.exit(0)
        print("not interrupted", flush=True)
    """)
    assert words[0] == "interrupted", words
    assert latency < 1.0  # the budget looks for signals every 50 ms


def test_ctrl_c_stops_mesh_surface_inside_the_mesher():
    # mesh_surface ignored Ctrl-C until Mesh_3 was done: 46 s after the signal on the liver at 1.5 mm
    words, latency = interrupt("""
        import sys, time
        import viscera as vs
        from viscera import shapes
        vertices, faces = shapes.icosphere(0.05, 4)
        print("started", flush=True)
        try:
            vs.mesh_surface(vertices, faces, 0.0012)  # about 20 s here
        except KeyboardInterrupt:
            print("interrupted", time.monotonic(), flush=True)
            sys.exit(0)
        print("not interrupted", flush=True)
    """)
    assert words[0] == "interrupted", words
    assert latency < 1.0  # measured 0.06-0.15 s: a thread of the call polls every 20 ms


def test_ctrl_c_stops_the_mesh_surface_command_and_writes_nothing(tmp_path):
    import meshio
    from viscera import shapes
    vertices, faces = shapes.icosphere(0.05, 4)
    surface, out = tmp_path / "sphere.obj", tmp_path / "sphere.vtu"
    meshio.write(surface, meshio.Mesh(vertices, [("triangle", faces)]))
    child = subprocess.Popen([sys.executable, "-m", "viscera", "mesh", "surface", str(surface), "--edge-length", "0.0012",
                              "--out", str(out)], stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True)
    time.sleep(2.0)  # (the interpreter's start and the surface's reading included)
    sent = time.monotonic()
    child.send_signal(signal.SIGINT)
    try:
        _, err = child.communicate(timeout=60)
    except subprocess.TimeoutExpired:
        child.kill()
        pytest.fail("viscera mesh surface did not stop on SIGINT")
    # it exits well before the mesher would have ended (about 20 s after the signal)
    assert time.monotonic() - sent < 8.0
    assert child.returncode == 130, err[-2000:]
    assert err.strip().splitlines()[-1] == "viscera: interrupted"
    assert not out.exists()


def test_ctrl_c_reaches_a_handler_set_after_import_and_not_an_ignored_signal():
    # the engine's SIGINT handler sits in front of Python's, which signal.signal() replaces: each call
    # puts it back in front of the new one; under SIG_IGN nothing is interrupted
    code = """
        import signal, sys, time
        import viscera as vs
        model = vs.make_model(vs.box(4), fixed=lambda x: x[:, 2] < 1e-9)
        state = vs.State(model)
        class Stop(Exception):
            pass
        def stop(*_):
            raise Stop()
        signal.signal(signal.SIGINT, {handler})
        print("started", flush=True)
        try:
            vs.simulate(model, state, vs.StepOptions(), {seconds}, [0], 1.0)
        except Stop:
            print("stopped", time.monotonic(), flush=True)
            sys.exit(0)
        print("ran", time.monotonic(), state.time, flush=True)
    """
    words, latency = interrupt(code.format(handler="stop", seconds=1e6))
    assert words[0] == "stopped" and latency < 1.0, words
    # a handler that raises nothing: the call ends all the same, with KeyboardInterrupt (step(n) went on)
    swallow = code.replace("vs.simulate(model, state, vs.StepOptions(), {seconds}, [0], 1.0)",
                           "vs.step(model, state, vs.StepOptions(integrator='implicit_euler'), n=10**7)")
    swallow = swallow.replace("except Stop:", "except KeyboardInterrupt:")
    words, latency = interrupt(swallow.format(handler="lambda *_: None"))
    assert words[0] == "stopped" and latency < 1.0, words
    words, after = interrupt(code.format(handler="signal.SIG_IGN", seconds=60.0))  # about 2 s
    assert words[0] == "ran" and float(words[2]) > 59.99, words
    assert after > 0  # (the signal came while the call ran)


def test_ctrl_c_reaches_a_call_beside_a_handler_that_chains_to_the_engines():
    # faulthandler.register(SIGINT, chain=True) after an engine call chains to the engine's handler,
    # which then chained back to it: the two recursed until the signal stack overflowed (SIGSEGV)
    words, latency = interrupt("""
        import faulthandler, os, signal, sys, time
        import viscera as vs
        model = vs.make_model(vs.box(4), fixed=lambda x: x[:, 2] < 1e-9)
        state = vs.State(model)
        vs.simulate(model, state, vs.StepOptions(), 0.001, [0], 1.0)  # (the engine's handler in front)
        faulthandler.register(signal.SIGINT, file=open(os.devnull, "w"), chain=True)
        print("started", flush=True)
        try:
            vs.simulate(model, state, vs.StepOptions(), 1e6, [0], 1.0)
        except KeyboardInterrupt:
            print("interrupted", time.monotonic(), flush=True)
            sys.exit(0)
    """)
    assert words[0] == "interrupted" and latency < 1.0, words


def test_ctrl_c_while_an_interaction_waits_for_a_refining_thread_leaves_no_freed_follower():
    # the Interaction was made and followed under the Multiresolution's mutex, but the
    # KeyboardInterrupt of a Ctrl-C during the wait for it came before Python kept it: freed, it was
    # still followed, and the next change wrote to it (double free or corruption, 3 runs in 3)
    words, _ = interrupt("""
        import gc, sys, threading, time
        import numpy as np
        import viscera as vs
        model = vs.make_model(vs.box(6), fixed=lambda x: x[:, 2] < 1e-9)
        state = vs.State(model)
        mr = vs.Multiresolution(model, states=[state])
        centre = model.rest_positions.mean(axis=0)
        worker = threading.Thread(target=lambda: mr.refine_region(centre, 1.0, 0.004, max_microseconds=2e6))
        worker.start()
        time.sleep(0.2)  # the worker holds the mutex for about 2 s
        print("started", flush=True)
        try:
            vs.Interaction(model, state, vs.make_probe(), multires=mr)  # waits for the mutex: SIGINT meanwhile
            print("made", flush=True)
        except KeyboardInterrupt:
            pass
        worker.join()
        gc.collect()
        junk = [np.ones(1000) for _ in range(2000)]  # (the freed memory reused)
        for k in range(20):
            mr.refine_region(centre + [0.01 * (k % 3), 0, 0], 0.03, 0.003, max_operations=50)
        mr.validate()
        print("survived", time.monotonic(), flush=True)
    """, delay=0.3)
    assert words[-2] == "survived", words


def test_ctrl_c_reaches_the_child_of_a_fork_from_a_thread():
    # the main thread's id was taken once, at import: in the child of a fork from a thread (which
    # runs the signal handlers there) no call saw Ctrl-C
    result = run_python("""
        import os, signal, threading, time
        import viscera as vs
        model = vs.make_model(vs.box(4), fixed=lambda x: x[:, 2] < 1e-9)
        state = vs.State(model)
        read, write = os.pipe()
        def fork():
            child = os.fork()
            if child == 0:
                try:
                    os.write(write, b"s")
                    vs.simulate(model, state, vs.StepOptions(), 1e6, [0], 1.0)
                    os._exit(3)
                except KeyboardInterrupt:
                    os._exit(0)
            forked.append(child)
        forked = []
        thread = threading.Thread(target=fork)
        thread.start()
        thread.join()
        os.read(read, 1)
        time.sleep(0.5)
        os.kill(forked[0], signal.SIGINT)
        deadline = time.monotonic() + 30
        while time.monotonic() < deadline:
            done, status = os.waitpid(forked[0], os.WNOHANG)
            if done:
                print("child", os.waitstatus_to_exitcode(status))
                break
            time.sleep(0.05)
        else:
            os.kill(forked[0], signal.SIGKILL)
            print("child did not stop")
    """, timeout=60)
    assert result.returncode == 0 and "child 0" in result.stdout, (result.stdout, result.stderr[-2000:])


def test_a_signal_handler_that_calls_the_engine_cannot_deadlock_a_long_call():
    # the interrupt poll runs under the engine's locks: it must run no Python code (a handler reading
    # state.time there would wait for the state's lock for ever)
    result = run_python("""
        import signal
        import viscera as vs
        model = vs.make_model(vs.box(4), fixed=lambda x: x[:, 2] < 1e-9)
        state = vs.State(model)
        seen = []
        signal.signal(signal.SIGALRM, lambda *_: seen.append((state.time, model.n_vertices)))
        signal.setitimer(signal.ITIMER_REAL, 0.01, 0.01)
        vs.simulate(model, state, vs.StepOptions(), 1.0, [0], 1e-2)
        vs.solve_static(model, state)
        vs.step(model, state, vs.StepOptions(), n=5000)
        signal.setitimer(signal.ITIMER_REAL, 0)
        print("ok", len(seen))
    """, timeout=120)
    assert result.returncode == 0 and "ok" in result.stdout, result.stderr[-2000:]


def test_a_force_on_a_fixed_vertex_acts_on_nothing_in_the_statics_too():
    # step ignored it, solve_static refused a NaN one; and a large one loosened the solve's tolerance
    model = block()
    reference = vs.State(model)
    assert vs.solve_static(model, reference).converged
    fixed = int(np.flatnonzero(np.asarray(model.fixed))[0])
    for value in (np.nan, 1e12):
        state = vs.State(model)
        state.external_forces[fixed, 2] = value
        assert vs.solve_static(model, state).converged
        assert np.allclose(np.asarray(state.positions), np.asarray(reference.positions), rtol=0, atol=1e-12)
