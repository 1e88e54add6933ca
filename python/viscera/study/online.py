# SPDX-License-Identifier: GPL-3.0-or-later
"""The ``online`` mesh of the consistency study: the block refined and coarsened while it oscillates.

``onlineN|2N`` starts as the Delaunay tetrahedralisation of the grid points of ``boxN`` (a live mesh,
:class:`viscera.Multiresolution`). At ``REFINE_AT`` the grid points that ``combinedN|2N`` adds in its
half x > side/2 are inserted into the running model, one at a time, through the live mesh (so the
mesh becomes the Delaunay tetrahedralisation of the combined grid points: ``combinedN|2N`` of the
study, which is built the same way); at ``COARSEN_AT`` they are removed again, back to the start.

Both are plain Delaunay tetrahedralisations of their lattice, where CGAL's symbolic perturbation
splits every cospherical group of points the same way; ``boxN`` instead is mirrored in x and y so
that no diagonal is preferred (``viscera.box``). So ``onlineN|2N`` before the refinement is not
``boxN``: it has the same vertices and a different choice of tets.

At each change the jumps of energy and momentum are recorded (``online_changes`` of
consistency.json): ``energy_jump_rel`` = |change of kinetic + elastic + gravitational energy| /
(kinetic + elastic energy just before), ``momentum_jump_rel`` = |change of linear momentum| /
(total mass x RMS vertex speed just before).
"""

from __future__ import annotations

import re

import numpy as np

# when the changes happen, as fractions of the run's duration (1 s by default: at 0.03 s, during the
# first downswing, and at 0.5 s)
REFINE_AT = 0.03
COARSEN_AT = 0.5


def parse_online_name(name: str) -> int | None:
    """n for "onlineN|2N", None for another name."""
    match = re.fullmatch(r"online(\d+)\|(\d+)", name)
    if not match:
        return None
    n = int(match.group(1))
    if int(match.group(2)) != 2 * n or n < 2 or n % 2:
        from viscera.cli import UserError

        raise UserError(f"mesh {name!r}: expected onlineN|2N with N even and >= 2 (for instance online4|8)")
    return n


def fine_points(n: int, side: float) -> np.ndarray:
    """(#P, 3) [m]: the grid points of combined n|2n that box n does not have (its fine half)."""
    import viscera as vs

    unit = side / (4 * n)
    key = lambda x: set(map(tuple, np.round(np.asarray(x) / unit).astype(np.int64)))  # noqa: E731
    extra = sorted(key(vs.combined(n, side=side).vertices) - key(vs.box(n, side=side).vertices))
    return np.array(extra, dtype=np.float64) * unit


def delaunay_combined(n: int, side: float):
    """combined n|2n built as the online mesh is: box n made live (the Delaunay tetrahedralisation of
    its grid points), then the fine half's grid points inserted. A vs.TetMesh.

    At the block's size the lattice coordinates are rounded (side / 4n is not a binary fraction), and
    from n = 8 on some points of the diagonal planes come out nearly coplanar: the live mesh refuses
    their insertion as flat (11 of combined8|16's at side 0.1). Then the lattice is triangulated at
    integer coordinates (exact, cospherical ties broken by CGAL's symbolic perturbation) and scaled,
    which no longer is what the online mesh makes at that size (onlineN|2N runs n = 2 and 4 only)."""
    import viscera as vs

    model = vs.make_model(vs.box(n, side=side))
    points = fine_points(n, side)
    stats = vs.Multiresolution(model).insert(points)
    if stats["inserted"] == len(points):
        return model.rest_mesh()
    lattice = vs.make_model(vs.box(n, side=4.0 * n))
    stats = vs.Multiresolution(lattice).insert(fine_points(n, 4.0 * n))
    if stats["inserted"] != len(points):
        from viscera.study.consistency import StudyError

        raise StudyError(f"combined{n}|{2 * n}: {stats['refused']} of its grid points were refused by the live mesh "
                         f"even at integer coordinates ({stats['refused_by_reason']})")
    mesh = lattice.rest_mesh()
    return vs.TetMesh(np.asarray(mesh.vertices) * (side / (4.0 * n)), np.asarray(mesh.tets))


def _momentum(model, state) -> np.ndarray:
    return np.asarray(model.masses) @ np.asarray(state.velocities)


def _static_energy(model) -> float:
    """[J] The potential (elastic + gravitational) energy of the model's static equilibrium."""
    import viscera as vs
    from viscera.study.consistency import static_state

    return vs.energy(model, static_state(model)).total


def _held_energy(model, state, multires, new_ids) -> float:
    """[J] The least energy a transfer that keeps the old vertices' positions and velocities can give
    the state after an insertion: the new vertices at rest, at their static equilibrium with every
    other vertex held (the minimum of the potential energy over their positions that the relaxation
    reaches). The state is left as it was."""
    import viscera as vs

    x, v = np.array(state.positions), np.array(state.velocities)
    slots = np.asarray(multires.vertex_slots(new_ids), dtype=np.int64)
    state.velocities = np.zeros_like(v)  # (no damping force in the equilibrium)
    vs.relax_vertices(model, [state], [int(i) for i in new_ids], np.zeros((len(new_ids), 3)), 1000)
    u = v.copy()
    u[slots] = 0.0
    state.velocities = u
    energy = vs.energy(model, state).total
    state.positions, state.velocities = x, v
    return energy


def _jumps(model, state, multires):
    """The energy and momentum of the state before a change, and a function of the state after it
    that returns the relative jumps, and what the two meshes' static equilibria imply for them:
    ``static_energy_change_rel`` = (E_static after - E_static before) / scale, the energy a transfer
    that leaves the oscillation about the equilibrium as it was must add, and ``energy_jump_floor_rel``
    = max(0, E_static after - E before) / scale, below which no transfer can take the jump (no state of
    the new mesh has less energy than its static equilibrium); scale = kinetic + elastic energy before.
    After an insertion also ``held_energy_jump_floor_rel`` = max(0, E_held - E before) / scale, below
    which no transfer that keeps the old vertices' positions and velocities (as this one and plain
    interpolation do) can take it: E_held the least energy such a transfer can reach
    (:func:`_held_energy`); null after a removal."""
    import viscera as vs

    static_before = _static_energy(model)
    before = vs.energy(model, state)
    momentum = _momentum(model, state)
    speed = float(np.sqrt(np.mean(np.sum(np.asarray(state.velocities) ** 2, axis=1))))
    mass = float(np.sum(model.masses))

    kept = set(int(i) for i in multires.non_reference_vertices())  # (the ids before the change)

    def after():
        e = vs.energy(model, state)
        scale = before.kinetic + before.elastic
        new_ids = [int(i) for i in multires.non_reference_vertices() if int(i) not in kept]
        held = _held_energy(model, state, multires, new_ids) if new_ids and scale > 0 else None
        energy = abs(e.total - before.total) / scale if scale > 0 else None
        p = float(np.linalg.norm(_momentum(model, state) - momentum))
        static_after = _static_energy(model)
        return {"energy_jump_rel": energy, "momentum_jump_rel": p / (mass * speed) if speed > 0 else None,
                "energy_before_j": before.total, "energy_after_j": e.total,
                "static_energy_change_rel": (static_after - static_before) / scale if scale > 0 else None,
                "energy_jump_floor_rel": max(0.0, static_after - before.total) / scale if scale > 0 else None,
                "held_energy_jump_floor_rel": max(0.0, held - before.total) / scale if held is not None else None}

    return after


def run_online(n: int, stiffness: str, damping: str, block, transfer: str, sample_interval: float,
               choose_integrator, make_model, probe_of, cg_tolerance: float):
    """One online run: returns (times, top positions (#K, 3), record fields, changes).

    ``choose_integrator(model)``, ``make_model(mesh, stiffness, damping, block)`` and
    ``probe_of(vertices)`` are the study's own, so that the run is set up as every other."""
    import viscera as vs

    model = make_model(vs.box(n, side=block.side), stiffness, damping, block)
    state = vs.State(model)
    multires = vs.Multiresolution(model, [state], transfer=transfer)
    probe_id = int(np.asarray(model.vertex_ids)[probe_of(np.asarray(model.rest_positions))])
    points = fine_points(n, block.side)
    times, tops, changes, steps, integrators = [], [], [], 0, set()

    def advance(until):
        nonlocal steps
        integrator = choose_integrator(model)
        integrators.add(integrator)
        dt = float(vs.stable_dt(model, integrator))
        duration = until - state.time
        if duration <= 0:
            return
        options = vs.StepOptions(integrator=integrator, dt=dt, cg_tolerance=cg_tolerance)
        probe = int(multires.vertex_slots([probe_id])[0])
        t, x = vs.simulate(model, state, options, duration, probes=[probe], sample_interval=max(sample_interval, dt))
        t, x = np.asarray(t), np.asarray(x)[:, 0, :]
        if times:  # the first sample repeats the last one of the segment before
            t, x = t[1:], x[1:]
        times.append(t)
        tops.append(x)
        steps += int(round(duration / dt))

    def change(do, what):
        measure = _jumps(model, state, multires)
        stats = do()
        entry = {"time": float(state.time), "kind": what, "inserted": stats["inserted"] + stats["split"],
                 "removed": stats["removed"], "refused": stats["refused"]}
        entry.update(measure())
        changes.append(entry)

    advance(REFINE_AT * block.duration)
    change(lambda: multires.insert(points), "refine")
    refined = model.rest_mesh()
    advance(COARSEN_AT * block.duration)
    change(lambda: multires.remove(multires.non_reference_vertices()), "coarsen")
    advance(block.duration)
    multires.validate()
    record = {"integrator": "+".join(sorted(integrators)), "n_steps": steps, "transfer": transfer,
              "n_vertices": int(len(refined.vertices)), "n_springs": int(len(refined.edges())),
              "dt_s": float(vs.stable_dt(model, choose_integrator(model)))}
    return np.concatenate(times), np.concatenate(tops), record, changes, refined
