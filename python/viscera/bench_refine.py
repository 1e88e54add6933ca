# SPDX-License-Identifier: GPL-3.0-or-later
"""``viscera bench refine``: the latency of one online insertion and one removal with all bookkeeping
(live Delaunay mesh, change record, model parameters, stable step, every attached state), beside the
bare CGAL operations on the same points in the same run (``insert(p, hint)`` with the containing cell
as hint, and ``remove(v)``).

The points follow a random walk inside the block (as a tool's would), each removed right after it
was inserted, so that every sample sees the same mesh. The walk starts at the block's centre (a vertex
of the bcc box), and a point the live mesh refuses (closer to a vertex than its minimum edge length,
1e-3 of the block's diagonal, or a new tet too flat) is no sample, but the walk goes on from it: a run
collects at most ``--samples`` samples (``samples_requested``), ``samples_by_run`` the number each run
collected and ``samples_per_run`` the fewest of them. Figures are medians and 99th percentiles over
the samples of each run, then medians over runs; ``ratio`` = median / bare median. Each operation is
also split in two (the call's ``mesh_microseconds`` and ``model_microseconds``): ``mesh_median_us``,
the live mesh's part (CGAL's operation with the domain's checks, boundary faces and ids; ``mesh_ratio``
= it / bare median), and ``model_median_us`` / ``model_p99_us``, the model's update (apply_change:
masses, springs, stiffness and damping of the 2-ring, stable step, every state). Of the model's
update, a stepping thread waits only for the locks it holds (the call's ``locked_microseconds``): the
model's lock held exclusively, and the states' locks held, with the model's shared, before it for the
relaxation's targets and after it for the relaxation (in holds of about 100 us); the new tets' rest
data, the rule's fits among them, are computed before under the model's lock shared, and a call of
one change has no batch relaxation. ``locked_median_us`` / ``locked_p99_us`` give their sum,
``longest_lock_median_us`` / ``longest_lock_p99_us`` the longest of these holds (what a stepping
thread waits at once).

``growth`` (``--growth N``): N single insertions that are kept, so that the mesh grows, on a fresh model
without and then with ``Multiresolution.reserve(2 #V, 2 #T)`` first (``reserve_ms``): the first
insertion's longest hold, the median and maximum over all, and how many were made (``insertions``;
fewer than N where the mesh refused the rest): a change that grows an array past its room copies it
under the model's exclusive lock.

``churn`` (``--churn PAIRS``): the step's cost after PAIRS insertions at random points of the block,
each removed right after (as a tool that refines where it goes and coarsens behind it): one symplectic
Euler step of one state [us] on that model and on a fresh one, medians of 7 batches of each, alternated
(the arrays' order: a change that scattered the elements it touched over the arrays would slow every
later step). Nothing here asserts on time.
"""

from __future__ import annotations

import argparse
import json
import platform
import statistics
import sys
import time

import numpy as np

import viscera as vs
from viscera.bench import step_rules
from viscera.cli import UserError, integer, number, output_file
from viscera.io import write_text
from viscera.study import consistency


def step_rule(text: str) -> tuple[str, float]:
    """An argparse type: one STIFFNESS[:POISSON] (see viscera.bench.step_rules)."""
    rules = step_rules(text)
    if len(rules) != 1:
        raise argparse.ArgumentTypeError(f"{text!r}: one rule")
    return rules[0]


def growth(make, insertions: int, states: int, seed: int = 1) -> dict:
    """The longest lock holds of `insertions` single insertions that are kept (the mesh grows), on a
    fresh model from make() without and with Multiresolution.reserve(2 #V, 2 #T) first: a change that
    grows an array past its room copies it under the model's exclusive lock."""
    out = {"insertions": insertions}  # asked
    for reserved in (False, True):
        model = make()
        mr = vs.Multiresolution(model, [vs.State(model) for _ in range(states)])
        figures = {}
        if reserved:
            start = time.perf_counter()
            mr.reserve(2 * model.n_vertices, 2 * model.n_tets)
            figures["reserve_ms"] = 1e3 * (time.perf_counter() - start)
        rng = np.random.default_rng(seed)
        holds = []
        for _ in range(20 * insertions):  # (points the mesh refuses, too close to a vertex, are tried again)
            s = mr.insert(rng.uniform(0.003, 0.097, size=(1, 3)))
            if s["inserted"] + s["split"] > 0:
                holds.append(s["longest_lock_microseconds"])
                if len(holds) == insertions:
                    break
        if not holds:
            raise RuntimeError(f"growth: none of {20 * insertions} points was inserted (the mesh is as fine as it may be)")
        figures["insertions"] = len(holds)  # (fewer than asked where the mesh refused the rest)
        figures.update({"first_longest_lock_us": holds[0], "longest_lock_median_us": float(np.median(holds)),
                        "longest_lock_max_us": float(np.max(holds))})
        out["reserved" if reserved else "no_reserve"] = figures
        print(f"growth, {'reserved' if reserved else 'no reserve'}: first {holds[0]:.0f} us, median "
              f"{np.median(holds):.0f} us, max {np.max(holds):.0f} us", file=sys.stderr)
    return out


def churn(make, pairs: int, seed: int = 2) -> dict:
    """One symplectic Euler step's time [us] after `pairs` insertions at uniform random points of the
    block, each removed right after, on a model from make(), beside the same step on a fresh model from
    make(): medians of 7 batches of each, alternated (this machine's speed drifts over seconds)."""
    models = [make(), make()]  # fresh, churned
    states = [vs.State(m) for m in models]
    options = vs.StepOptions(integrator="symplectic_euler", dt="auto")
    lo, hi = models[1].rest_positions.min(axis=0), models[1].rest_positions.max(axis=0)
    margin = 0.05 * (hi - lo)
    mr = vs.Multiresolution(models[1], [states[1]])
    rng = np.random.default_rng(seed)
    made = 0
    for _ in range(pairs):
        s = mr.insert(rng.uniform(lo + margin, hi - margin, size=(1, 3)))
        if len(s["added_vertices"]):
            mr.remove(s["added_vertices"])
            made += 1
    start = time.perf_counter()
    vs.step(models[0], states[0], options, n=3)
    batch = max(1, int(0.05 / max((time.perf_counter() - start) / 3, 1e-9)))  # about 0.05 s a batch
    times = [[], []]
    for _ in range(7):
        for model, state, t in zip(models, states, times):
            start = time.perf_counter()
            vs.step(model, state, options, n=batch)
            t.append(1e6 * (time.perf_counter() - start) / batch)
    fresh, churned = (float(np.median(t)) for t in times)
    print(f"churn: {made} insertions and removals, then a step {churned:.0f} us against {fresh:.0f} us on a fresh model",
          file=sys.stderr)
    return {"pairs": made, "step_us_fresh": fresh, "step_us_after": churned, "ratio": churned / fresh}


def _min_edge_length(vertices: np.ndarray) -> float:
    """The live mesh's minimum edge length [m] on these vertices by default (LiveMeshOptions: 1e-3 of
    the diagonal of their bounding box): no insertion closer than it to a vertex is made."""
    return 1e-3 * float(np.linalg.norm(vertices.max(axis=0) - vertices.min(axis=0)))


def check_walk(vertices: np.ndarray, samples: int, step: float) -> None:
    """Raises UserError where the random walk of time_refinement cannot leave its start's surroundings
    in `samples` steps of `step` [m] (normal, per axis): it starts at the centre of the vertices' bounding
    box, and where a vertex lies within the live mesh's minimum edge length of it, every insertion there is
    refused. The walk's root-mean-square reach after all its steps, step sqrt(3 samples), must be at least
    half that length (below it, none of the walks tried when this check was written collected a sample)."""
    shortest = _min_edge_length(vertices)
    centre = 0.5 * (vertices.min(axis=0) + vertices.max(axis=0))
    if float(np.min(np.linalg.norm(vertices - centre, axis=1))) >= shortest:
        return
    reach = step * np.sqrt(3.0 * samples)
    if reach < 0.5 * shortest:
        least = 0.5 * shortest / np.sqrt(3.0 * samples)
        unit = 10.0 ** (np.floor(np.log10(least)) - 1)
        least = float(np.ceil(least / unit) * unit)  # 2 digits, rounded up
        raise UserError(f"--step {step:g}: too small for --samples {samples}: the walk starts on a vertex, at the block's "
                        f"centre, and would stay within the live mesh's minimum edge length ({shortest:.3g} m) of it, "
                        f"where every insertion is refused; give --step at least {least:.2g} m, or more --samples")


def bench_refine(n: int, samples: int, states: int, repeats: int, step: float,
                 stiffness: str = "van_gelder", poisson: float = 0.25, insertions: int = 500, pairs: int = 0) -> dict:
    """Runs the measurement `repeats` times on the n^3 bcc box (0.1 m, base fixed, the damping of
    consistency.default_damping; the stiffness rule and Poisson ratio given), and `insertions`
    growing insertions without and with reserve (growth(); none for 0), and the step's cost after `pairs`
    insertions and removals (churn(); none for 0). Raises UserError where the walk cannot leave its
    start (check_walk, before any run) or where a run collected no sample (every point refused)."""
    mesh = vs.box(n)
    check_walk(mesh.vertices, samples, step)

    def make():
        return vs.make_model(mesh, material=vs.Material(poisson=poisson), stiffness=stiffness,
                             damping=consistency.default_damping(stiffness), fixed=lambda x: x[:, 2] < 1e-9)

    model = make()
    runs = []
    for r in range(repeats):
        t = vs._viscera._time_refinement(model, samples, states, step, r + 1)
        if len(t["insert_us"]) == 0:  # (nothing printed yet: the error is the one line)
            raise UserError(f"--step {step:g}: run {r + 1} collected no sample: the live mesh refused all {samples} points "
                            f"(closer than its minimum edge length, {_min_edge_length(mesh.vertices):.3g} m, to a vertex, "
                            f"or making a flat tet; the walk starts on a vertex); give a larger --step or more --samples")
        runs.append(t)
    counts = [len(t["insert_us"]) for t in runs]
    for r, t in enumerate(runs):
        refused = f" ({samples - counts[r]} points refused by the live mesh)" if counts[r] < samples else ""
        print(f"run {r + 1}/{repeats}: {counts[r]} of {samples} samples{refused}, insert {np.median(t['insert_us']):.1f} us "
              f"(bare {np.median(t['bare_insert_us']):.1f}), remove {np.median(t['remove_us']):.1f} us "
              f"(bare {np.median(t['bare_remove_us']):.1f})", file=sys.stderr)

    def median_of(key: str) -> float:
        return statistics.median(float(np.median(t[key])) for t in runs)

    def figures(op: str) -> dict:
        median, bare_median = median_of(f"{op}_us"), median_of(f"bare_{op}_us")
        p99 = statistics.median(float(np.percentile(t[f"{op}_us"], 99)) for t in runs)
        bare_p99 = statistics.median(float(np.percentile(t[f"bare_{op}_us"], 99)) for t in runs)
        mesh, model = median_of(f"{op}_mesh_us"), median_of(f"{op}_model_us")
        return {"median_us": median, "p99_us": p99, "bare_median_us": bare_median, "bare_p99_us": bare_p99,
                "ratio": median / bare_median, "mesh_median_us": mesh, "mesh_ratio": mesh / bare_median,
                "model_median_us": model,
                "model_p99_us": statistics.median(float(np.percentile(t[f"{op}_model_us"], 99)) for t in runs),
                "locked_median_us": median_of(f"{op}_locked_us"),
                "locked_p99_us": statistics.median(float(np.percentile(t[f"{op}_locked_us"], 99)) for t in runs),
                "longest_lock_median_us": median_of(f"{op}_longest_lock_us"),
                "longest_lock_p99_us": statistics.median(float(np.percentile(t[f"{op}_longest_lock_us"], 99)) for t in runs)}

    return {
        "benchmark": "refine", "mesh": f"box{n} (bcc, 0.1 m)", "stiffness": stiffness, "poisson_ratio": poisson, "tets": runs[0]["tets"], "vertices": runs[0]["vertices"],
        "states": states, "samples_per_run": min(counts), "samples_by_run": counts, "samples_requested": samples,
        "runs": repeats, "walk_step_m": step,
        "insert": figures("insert"), "remove": figures("remove"),
        **({"growth": growth(make, insertions, states)} if insertions > 0 else {}),
        **({"churn": churn(make, pairs)} if pairs > 0 else {}),
    }


def add_arguments(parser: argparse.ArgumentParser) -> None:
    parser.add_argument("--json", type=output_file, help="write the figures to this file too")
    parser.add_argument("--n", type=integer(2, 64), default=20,
                        help="box resolution: the mesh has about 13 n^3 tets (default 20: 1.04e5 tets)")
    parser.add_argument("--samples", type=integer(10, 10**6), default=2000,
                        help="insertions tried per run (default 2000; those the live mesh refuses are no sample)")
    parser.add_argument("--states", type=integer(0, 16), default=2, help="states carried along (default 2)")
    parser.add_argument("--repeats", type=integer(1, 100), default=3, help="runs (default 3)")
    parser.add_argument("--stiffness", type=step_rule, default=("van_gelder", 0.25), metavar="RULE[:POISSON]",
                        help="the model's stiffness rule and Poisson ratio (default van_gelder; e.g. isotropic_fit:0.45)")
    parser.add_argument("--step", type=number(0.0, 0.1, " m"), default=0.002,
                        help="random-walk step of the inserted points [m] (default 0.002); the walk starts on a vertex, "
                             "and one that cannot leave the live mesh's minimum edge length around it, 1.7e-4 m "
                             "(step sqrt(3 samples) below half that), is refused")
    parser.add_argument("--growth", type=integer(0, 10**5), default=500, metavar="N",
                        help="then N single insertions that are kept, on a fresh model without and with "
                             "reserve(2 #V, 2 #T): their longest lock holds (default 500; 0: none)")
    parser.add_argument("--churn", type=integer(0, 10**7), default=0, metavar="PAIRS",
                        help="then a step's time before and after PAIRS insertions at random points, each "
                             "removed right after (default 0: none)")


def run(args: argparse.Namespace) -> int:
    result = bench_refine(args.n, args.samples, args.states, args.repeats, args.step, *args.stiffness, args.growth, args.churn)
    result["machine"] = {"python": platform.python_version(), "processor": platform.processor() or platform.machine()}
    text = json.dumps(result, indent=2)
    print(text)
    if args.json:
        write_text(args.json, text + "\n")
    return 0
