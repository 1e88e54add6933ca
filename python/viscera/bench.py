# SPDX-License-Identifier: GPL-3.0-or-later
"""Benchmarks that print JSON: ``viscera bench step`` and ``viscera bench integrators``.

Figures are medians of several runs with their min and max, measured side by side in one process.
Nothing here asserts on time.
"""

from __future__ import annotations

import argparse
import json
import math
import platform
import statistics
import sys
import time
from pathlib import Path

import numpy as np

import viscera as vs
from viscera.cli import UserError, integer, number, output_file
from viscera.io import write_text
from viscera.study import consistency


def _summary(values: list[float]) -> dict:
    return {"median": statistics.median(values), "min": min(values), "max": max(values), "runs": len(values)}


def _block(n: int, damping: str | None = None, stiffness: str = "van_gelder", poisson: float = 0.25) -> vs.Model:
    """The study's default block (base fixed; van_gelder stiffness unless given; damping _damping_of the
    rule unless given: consistency.default_damping) on the n^3 bcc box."""
    block = consistency.Block()
    return consistency.make_model(vs.box(n, side=block.side), stiffness, damping or consistency.default_damping(stiffness), block,
                                  poisson)


ORDERS = ("generated", "shuffled", "renumbered")


def _ordered_block(n: int, stiffness: str, poisson: float, order: str) -> vs.Model:
    """The block with its vertices in the generator's order, shuffled (seed 0: as after many online
    changes), or shuffled and then renumbered (viscera.renumber)."""
    if order == "generated":
        return _block(n, stiffness=stiffness, poisson=poisson)
    mesh = vs.box(n, side=consistency.Block().side)
    permutation = np.random.default_rng(0).permutation(len(mesh.vertices))
    vertices = np.empty_like(mesh.vertices)
    vertices[permutation] = mesh.vertices
    shuffled = vs.TetMesh(vertices, permutation[mesh.tets])
    model = consistency.make_model(shuffled, stiffness, consistency.default_damping(stiffness), consistency.Block(),
                                   poisson)
    if order == "renumbered":
        vs.renumber(model, [])
    return model


def bench_step(sizes: list[int], repeats: int, seconds: float,
               rules: tuple[tuple[str, float], ...] = (("van_gelder", 0.25),), orders: tuple[str, ...] = ("generated",)) -> dict:
    """Springs per second of one symplectic Euler step on bcc boxes of n^3 cubes, per stiffness rule
    and Poisson ratio and per vertex order (ORDERS). The variants' runs alternate on each mesh; with
    several, each row has ``step_cost_ratio``, its median step time over the first variant's."""
    rows = []
    options = vs.StepOptions(integrator="symplectic_euler", dt="auto")
    variants = [(stiffness, poisson, order) for stiffness, poisson in rules for order in orders]
    for n in sizes:
        runs = []
        for stiffness, poisson, order in variants:
            model = _ordered_block(n, stiffness, poisson, order)
            state = vs.State(model)
            # size the batch so that one run takes about `seconds`
            t0 = time.perf_counter()
            vs.step(model, state, options, n=3)
            per_step = (time.perf_counter() - t0) / 3
            # (at least MIN_STEPS: a run of one step timed the clock's resolution)
            runs.append((model, state, max(MIN_STEPS, int(seconds / max(per_step, 1e-9))), []))
        for _ in range(repeats):
            for model, state, batch, rates in runs:
                t0 = time.perf_counter()
                vs.step(model, state, options, n=batch)
                rates.append(model.n_springs * batch / (time.perf_counter() - t0))
        for (stiffness, poisson, order), (model, _, batch, rates) in zip(variants, runs):
            row = {
                "mesh": f"box{n}", "stiffness": stiffness, "poisson_ratio": poisson, "order": order,
                "n_vertices": model.n_vertices, "n_tets": model.n_tets, "n_springs": model.n_springs,
                "steps_per_run": batch, "springs_per_second": _summary(rates),
                "step_us": _summary([model.n_springs / r * 1e6 for r in rates]),
            }
            rows.append(row)
        if len(variants) > 1:
            first = rows[-len(variants)]
            for row in rows[-len(variants):]:
                row["step_cost_ratio"] = row["step_us"]["median"] / first["step_us"]["median"]
        for row in rows[-len(variants):]:
            print(f"box{n} {row['stiffness']} nu={row['poisson_ratio']:g} {row['order']}: {row['n_springs']} springs, "
                  f"{row['springs_per_second']['median']:.3g} springs/s, {row['step_us']['median']:.1f} us a step"
                  + (f" ({row['step_cost_ratio']:.2f}x the first's)" if len(variants) > 1 else ""), file=sys.stderr)
    return {"benchmark": "step", "integrator": "symplectic_euler", "results": rows}


# the damping rules each stiffness rule is compared with by --integrators
INTEGRATOR_DAMPINGS = {"isotropic_fit": consistency.FIT_DAMPING_RULES, "isotropic_fibres": consistency.FIBRE_DAMPING_RULES}
INTEGRATORS = ("symplectic_euler", "implicit_damping", "implicit_euler")
INTEGRATOR_DURATION = 0.2  # [s] simulated by each run of --integrators
# the steps a run of --integrators may take: fewer measure nothing (a step longer than the duration
# takes none, and reads as an exact, stable run), more take hours or never end
MIN_STEPS, MAX_STEPS = 10, 10**7
MAX_STEPS_TEXT = "1e7"


def _integrator_cases(sizes: list[int], rules: tuple[tuple[str, float], ...]) -> list[tuple[int, str, float, str]]:
    """(n, stiffness, poisson, damping) of each case of bench_integrators, in its order."""
    return [(n, stiffness, poisson, damping) for n in sizes for stiffness, poisson in rules
            for damping in INTEGRATOR_DAMPINGS.get(stiffness, ("paloc", "critical", "paloc_literal"))]


def _round(x: float, up: bool) -> float:
    """x to 2 significant digits, rounded up or down (a bound a message suggests stays on its side)."""
    if not (math.isfinite(x) and x > 0):
        return x
    unit = 10.0 ** (math.floor(math.log10(x)) - 1)
    return (math.ceil if up else math.floor)(x / unit) * unit


def check_integrator_steps(sizes: list[int], rules: tuple[tuple[str, float], ...], duration: float,
                           dt_scale: float) -> None:
    """Raises UserError, before any run, where a run of bench_integrators would take fewer than
    MIN_STEPS or more than MAX_STEPS steps of `duration` seconds: an integrator's at `dt_scale` times
    its automatic step (--dt-scale), or the reference's, a quarter of symplectic Euler's (--sizes)."""
    lowest, highest = 0.0, math.inf  # the --dt-scale range every case allows
    few = many = None  # the first case out of range: (steps, where, dt)
    for n, stiffness, poisson, damping in _integrator_cases(sizes, rules):
        model = _block(n, damping, stiffness, poisson)
        where = f"box{n} {stiffness}:{poisson:g} {damping}"
        reference = duration / (vs.stable_dt(model, "symplectic_euler") / 4)
        if reference > MAX_STEPS:
            raise UserError(f"--sizes {n}: the reference run on {where} (symplectic Euler at a quarter of its step) would "
                            f"take {reference:.2g} steps in the {duration:g} s simulated, more than {MAX_STEPS_TEXT}; "
                            f"give smaller sizes")
        for integrator in INTEGRATORS:
            auto = vs.stable_dt(model, integrator)
            dt = dt_scale * auto
            steps = duration / dt if dt > 0 else math.inf
            lowest, highest = max(lowest, duration / (MAX_STEPS * auto)), min(highest, duration / (MIN_STEPS * auto))
            if steps < MIN_STEPS and few is None:
                few = (steps, f"{where} {integrator}", dt)
            if steps > MAX_STEPS and many is None:
                many = (steps, f"{where} {integrator}", dt)
    hint = (f"give --dt-scale between {_round(lowest, True):g} and {_round(highest, False):g} for these sizes and rules"
            if lowest <= highest else "give fewer sizes or rules at a time")
    if few is not None:
        steps, where, dt = few
        raise UserError(f"--dt-scale {dt_scale:g}: {where} would take {round(steps)} step{'' if round(steps) == 1 else 's'} of {dt:.3g} s in the "
                        f"{duration:g} s simulated, fewer than {MIN_STEPS} (nothing would be measured); {hint}")
    if many is not None:
        steps, where, dt = many
        raise UserError(f"--dt-scale {dt_scale:g}: {where} would take {steps:.2g} steps of {dt:.3g} s in the "
                        f"{duration:g} s simulated, more than {MAX_STEPS_TEXT}; {hint}")


def bench_integrators(sizes: list[int], repeats: int, duration: float, dt_scale: float = 1.0,
                      rules: tuple[tuple[str, float], ...] = (("van_gelder", 0.25),)) -> dict:
    """Wall time to simulate `duration` seconds of the default block with each integrator at `dt_scale`
    times its automatic step, and how far its top-centre trajectory is from a symplectic Euler run at a
    quarter of the automatic step; for each stiffness rule of `rules` (with its Poisson ratio) and each
    of its damping rules (paloc, critical and paloc_literal; isotropic_fit: paloc and kelvin_voigt;
    isotropic_fibres: kelvin_voigt). A run diverged when the engine's own check raised DivergenceError
    (a value not finite, or a spring stretched beyond StepOptions.max_stretch): then its error and wall time are
    null. Raises UserError before any run where one would take fewer than MIN_STEPS or more than MAX_STEPS
    steps (check_integrator_steps)."""
    check_integrator_steps(sizes, rules, duration, dt_scale)
    rows = []
    for n, stiffness, poisson, damping in _integrator_cases(sizes, rules):
        model = _block(n, damping, stiffness, poisson)
        top = consistency.top_centre_index(model.rest_positions, consistency.Block(), f"box{n}")
        reference_dt = vs.stable_dt(model, "symplectic_euler") / 4
        ref_t, ref = vs.simulate(model, vs.State(model), vs.StepOptions(dt=reference_dt), duration, [top], 1e-3)
        for integrator in INTEGRATORS:
            options = vs.StepOptions(integrator=integrator, dt=dt_scale * vs.stable_dt(model, integrator))
            walls, times, traj, diverged = [], None, None, None
            for _ in range(repeats):
                state = vs.State(model)
                t0 = time.perf_counter()
                try:
                    times, traj = vs.simulate(model, state, options, duration, [top], 1e-3)
                except vs.DivergenceError as error:
                    diverged = error
                    break
                walls.append(time.perf_counter() - t0)
            error = None
            if diverged is None:
                # against the reference at the same times (samples fall on each run's own steps)
                inside = times <= ref_t[-1]
                error = float(np.max(np.abs(traj[inside, 0, 2] - np.interp(times[inside], ref_t, ref[:, 0, 2]))))
            rows.append({
                "mesh": f"box{n}", "stiffness": stiffness, "poisson_ratio": poisson, "damping": damping,
                "integrator": integrator,
                "dt_s": options.dt, "steps": round(duration / options.dt), "wall_s": None if diverged else _summary(walls),
                "max_error_m": error, "diverged": diverged is not None,
                "diverged_at_s": None if diverged is None else diverged.time,
                "sag_scale_m": float(0.1 - ref[-1, 0, 2]),
            })
            outcome = f"diverged at t = {diverged.time:.3g} s" if diverged else \
                f"{statistics.median(walls):.3f} s, error {error:.2e} m"
            print(f"box{n} {stiffness}:{poisson:g} {damping:13s} {integrator:16s} dt {rows[-1]['dt_s']:.2e} s, {outcome}", file=sys.stderr)
    return {"benchmark": "integrators", "duration_s": duration, "dt_scale": dt_scale, "results": rows}


def sizes(text: str) -> list[int]:
    """An argparse type: comma-separated box resolutions n, each in [1, 128]."""
    parse = integer(1, 128)
    try:
        values = [parse(item) for item in text.split(",")]
    except argparse.ArgumentTypeError as error:
        raise argparse.ArgumentTypeError(f"{text!r}: each size {error}") from None
    _once(values, text, "size")
    return values


def _once(values, text: str, what: str) -> None:
    """(an argparse type's) each value once: a repeat timed the same case twice."""
    repeated = next((v for k, v in enumerate(values) if v in values[:k]), None)
    if repeated is not None:
        raise argparse.ArgumentTypeError(f"{text!r}: the {what} {repeated} is given twice")


def orders(text: str) -> tuple[str, ...]:
    """An argparse type: comma-separated vertex orders (ORDERS)."""
    items = tuple(text.split(","))
    for item in items:
        if item not in ORDERS:
            raise argparse.ArgumentTypeError(f"{item!r}: unknown order (one of {', '.join(ORDERS)})")
    _once(items, text, "order")
    return items


def step_rules(text: str) -> tuple[tuple[str, float], ...]:
    """An argparse type: comma-separated STIFFNESS[:POISSON] (Poisson ratio 0.25 unless given)."""
    rules = []
    for item in text.split(","):
        name, _, nu = item.partition(":")
        if name not in consistency.STIFFNESS_RULES:
            raise argparse.ArgumentTypeError(f"{item!r}: unknown stiffness rule (one of {', '.join(consistency.STIFFNESS_RULES)})")
        try:
            poisson = float(nu) if nu else 0.25
        except ValueError:
            poisson = math.nan
        if not 0.25 <= poisson <= 0.495:
            raise argparse.ArgumentTypeError(f"{item!r}: the Poisson ratio must be a number in [0.25, 0.495]")
        rules.append((name, poisson))
    return tuple(rules)


def add_arguments(parser: argparse.ArgumentParser) -> None:
    parser.add_argument("--json", type=output_file, help="write the figures to this file too")
    parser.add_argument("--repeats", type=integer(1, 1000), default=5, help="runs per figure (default 5)")
    parser.add_argument("--sizes", type=sizes, default=None,
                        help="comma-separated box resolutions n (default: 10,16,25,40 for step: 1.5e4 to 1e6 springs)")
    parser.add_argument("--integrators", action="store_true",
                        help="instead: compare symplectic Euler, implicit damping and implicit Euler on the block")
    parser.add_argument("--seconds", type=number(0.0, 600.0, " s"), default=None,
                        help=f"step: length of one timed run [s], at most 600, of at least {MIN_STEPS} steps (default 0.3; not with --integrators, "
                             f"whose runs simulate {INTEGRATOR_DURATION:g} s)")
    parser.add_argument("--rules", type=step_rules, default=(("van_gelder", 0.25),),
                        help="step (and --integrators): comma-separated stiffness rules, each optionally :POISSON (default van_gelder; "
                             "e.g. van_gelder,isotropic_fit,isotropic_fit:0.45), timed side by side")
    parser.add_argument("--orders", type=orders, default=None,
                        help=f"step: comma-separated vertex orders, of {', '.join(ORDERS)} (default generated; shuffled "
                             "is the state of a mesh after many online changes), timed side by side (not with --integrators)")
    parser.add_argument("--dt-scale", type=number(0.0, 1000.0), default=None,
                        help="with --integrators only: steps of this many times the automatic step (default 1); each "
                             f"run, of {INTEGRATOR_DURATION:g} s simulated, must take between {MIN_STEPS} and {MAX_STEPS_TEXT} "
                             "steps (else refused before any run)")


def run(args: argparse.Namespace) -> int:
    sizes = args.sizes
    # an option the chosen benchmark would ignore is refused (options left out are None)
    if args.integrators:
        for flag, value in (("--seconds", args.seconds), ("--orders", args.orders)):
            if value is not None:
                raise UserError(f"{flag} does not apply with --integrators (its runs simulate {INTEGRATOR_DURATION:g} s "
                                f"of the block in the generated vertex order)")
        dt_scale = 1.0 if args.dt_scale is None else args.dt_scale
        result = bench_integrators(sizes or [4, 8], args.repeats, duration=INTEGRATOR_DURATION, dt_scale=dt_scale,
                                   rules=args.rules)
    else:
        if args.dt_scale is not None:
            raise UserError("--dt-scale applies only with --integrators (bench step times one step at the automatic dt)")
        result = bench_step(sizes or [10, 16, 25, 40], args.repeats, 0.3 if args.seconds is None else args.seconds,
                            args.rules, args.orders or ("generated",))
    result["machine"] = {"python": platform.python_version(), "processor": platform.processor() or platform.machine()}
    text = json.dumps(result, indent=2)
    print(text)
    if args.json:
        write_text(args.json, text + "\n")
    return 0
