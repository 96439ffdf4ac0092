"""Parameter sweeps: the cartesian product of settings grids over parts, each point a plan, on Dask.

Each point is a full :func:`core.cli.report.plan_report` run as one Dask task on a LocalCluster of
this machine or on an existing cluster. A task loads its part itself (sample name or path) and
is seeded by the sweep's seed alone, so a point's row does not depend on where, when or beside
what it ran. Grids are read through the settings registry, so a wrong key or value is an
:class:`InputError` before any cluster starts.

Examples
--------
>>> grid = parse_grid(["tc.standoff_mm=550,650", "loop.w=0.5,1"])
>>> [p.grid for p in sweep_points(["two_tone_plate"], grid)]  # doctest: +NORMALIZE_WHITESPACE
[{'tc.standoff_mm': 550.0, 'loop.w': 0.5}, {'tc.standoff_mm': 550.0, 'loop.w': 1.0},
 {'tc.standoff_mm': 650.0, 'loop.w': 0.5}, {'tc.standoff_mm': 650.0, 'loop.w': 1.0}]
"""

from __future__ import annotations

import contextlib
import csv
import dataclasses
import io
import itertools
import logging
import os
import time
import traceback
import typing
from pathlib import Path

from core import jsontext, settings
from core.errors import InputError
from core.settings import Settings

# the result columns of a row, after the point's part, grid values and seed
RESULT_COLUMNS = ("status", "viewpoints", "reachable_fraction", "iterations", "stop", "Q", "u",
                  "coverage", "measurable_coverage", "unreachable_share", "sigma_mm",
                  "rms_vs_truth_mm", "error_map_rms_mm", "cycle_time_s", "time_s", "error")
# what a sweep's Pareto front weighs against coverage: a plan's size or its cycle time
COSTS = {"viewpoints": "viewpoints |V|", "cycle_time_s": "cycle time (s)"}


@dataclasses.dataclass(frozen=True)
class SweepPoint:
    """One point of a sweep: a part and the settings of one plan.

    ``part`` is a sample name or an absolute mesh path (each task loads it itself); ``grid``
    holds the point's grid values and ``values`` every setting given (fixed and grid), both
    typed and by dotted name.
    """

    index: int
    part: str
    units: str | None
    grid: dict
    values: dict
    seed: int


def parse_grid(items: typing.Iterable[str]) -> dict[str, list]:
    """Read ``--grid key=v1,v2,...`` strings into typed value lists by dotted name.

    Values are read by the settings registry (:func:`core.settings.parse_assignments`); pairs
    are written AxB (``tc.fov_mm=300x240,400x320``), since the comma separates values.

    Raises
    ------
    InputError
        For a malformed item, an unknown key, a value of the wrong type, or a key or value
        given twice.
    """
    grid: dict[str, list] = {}
    for item in items:
        key, sep, text = item.partition("=")
        texts = [t.strip() for t in text.split(",")]
        if not sep or not key.strip() or not all(texts):
            raise InputError(f"--grid takes key=v1,v2,..., e.g. tc.standoff_mm=550,600,650 "
                             f"(got {item!r})")
        try:
            typed = [settings.parse_assignments([f"{key.strip()}={t}"]) for t in texts]
        except InputError as exc:
            raise InputError(f"--grid {item}: {exc}") from None
        name = next(iter(typed[0]))
        values = [v[name] for v in typed]
        if name in grid:
            raise InputError(f"--grid {name} is given twice; put all its values in one --grid")
        if len(set(values)) < len(values):
            raise InputError(f"--grid {item} repeats a value")
        grid[name] = values
    return grid


def sweep_points(parts: typing.Sequence[str], grid: dict[str, list], values: dict | None = None,
                 seed: int = 0, units: str | None = None) -> list[SweepPoint]:
    """The cartesian product of ``grid`` over ``parts``, every point checked before any work.

    Parameters
    ----------
    parts : sequence of str
        Sample part names or mesh file paths.
    grid : dict
        Typed values by dotted name (:func:`parse_grid`).
    values : dict, optional
        Settings shared by every point (``--set``, ``--resolution``, ``--config``).
    seed : int
        The seed of every point's simulated noise.
    units : str, optional
        The mesh files' unit.

    Returns
    -------
    list of SweepPoint
        Part-major, then the grid keys in order, the last varying fastest.

    Raises
    ------
    InputError
        For an unknown or repeated part, a grid key also fixed in ``values``, or a point
        whose settings fail validation (e.g. ``loop.q_tol=-1``).
    """
    from core.model.samples import resolve_part

    values = dict(values or {})
    if not parts:
        raise InputError("sweep needs at least one part (a sample name or a mesh file)")
    if len(set(parts)) < len(parts):
        raise InputError("a part is given twice; name each part once")
    both = sorted(set(grid) & set(values))
    if both:
        raise InputError(f"{', '.join(both)} is both swept (--grid) and fixed (--set, "
                         "--config or --resolution); drop one")
    specs = []
    for spec in parts:
        # a bad part is refused here, not on a worker
        resolve_part(spec, units, Settings.of(values))
        path = Path(spec)
        specs.append(str(path.resolve()) if path.suffix or path.exists() else spec)
    points = []
    for spec, combo in itertools.product(specs, itertools.product(*grid.values())):
        point_grid = dict(zip(grid, combo))
        point_values = {**values, **point_grid}
        for section in settings.SECTIONS:
            try:
                settings.build(section, point_values)
            except InputError as exc:
                where = " ".join(f"{k}={settings.format_value(v)}" for k, v in point_grid.items())
                raise InputError(f"{exc} (at the sweep point {where})" if where else str(exc)) \
                    from None
        points.append(SweepPoint(len(points), spec, units, point_grid, point_values, seed))
    return points


def run_point(point: SweepPoint) -> dict:
    """One sweep point as a Dask task: load the part, plan it, and return its row.

    A failure is caught and returned as the row's ``error`` (with the traceback under
    ``traceback``), so the sweep goes on.
    """
    from core.cli.report import plan_report
    from core.model.samples import resolve_part

    start = time.perf_counter()
    try:
        part, world = resolve_part(point.part, point.units, Settings.of(point.values))
        report = plan_report(part, world, point.values, seed=point.seed)
    except Exception as exc:  # noqa: BLE001 - a failed point is recorded, the sweep goes on
        message = str(exc) if isinstance(exc, InputError) else f"{type(exc).__name__}: {exc}"
        row = point_row(point, error=message, time_s=time.perf_counter() - start)
        if not isinstance(exc, InputError):  # a bug: keep its traceback for the report
            row["traceback"] = traceback.format_exc()
        return row
    return point_row(point, report, time_s=time.perf_counter() - start)


def point_row(point: SweepPoint, report: dict | None = None, error: str = "",
              time_s: float | None = None) -> dict:
    """The row of one point: its part, grid values and seed, then the plan's results.

    ``iterations`` counts the feedback iterations after V0's scan (the stop's k);
    ``rms_vs_truth_mm`` is the error map's RMS against the simulated truth.
    """
    row = {"index": point.index, "part": _part_name(point.part)}
    row.update({k: settings.format_value(v) if isinstance(v, (tuple, str)) else v
                for k, v in point.grid.items()})
    row["seed"] = point.seed
    row.update(dict.fromkeys(RESULT_COLUMNS))
    row.update(status="error" if report is None else "ok", error=error,
               time_s=None if time_s is None else round(time_s, 3))
    if report is not None:
        last = report["iterations"][-1]
        row.update(viewpoints=len(report["viewpoints"]),
                   reachable_fraction=report["robot"]["reachable_fraction"],
                   iterations=report["stop"]["k"], stop=report["stop"]["reason"],
                   Q=last["Q"], u=last["u"], coverage=report["coverage"],
                   cycle_time_s=report["cycle_time_s"],
                   measurable_coverage=report["measurable_coverage"],
                   unreachable_share=report["unreachable"]["share"],
                   sigma_mm=last["sigma_mm"],
                   rms_vs_truth_mm=report["error_map"]["rms_vs_truth_mm"],
                   error_map_rms_mm=report["error_map"].get("rms_mm"))
    return row


def _part_name(spec: str) -> str:
    path = Path(spec)
    return path.stem if path.suffix else spec


@contextlib.contextmanager
def dask_client(workers: int | None = None, scheduler: str | None = None):
    """A dask.distributed Client: on an existing cluster at ``scheduler``, or on a LocalCluster
    of ``workers`` processes with one thread each (a plan runs threads of its own); closed
    on leaving, whatever happens. On the LocalCluster a point whose worker dies fails (its
    row says so) and the worker is started again for the rest.

    Raises
    ------
    InputError
        When the scheduler cannot be reached.
    """
    from dask.distributed import Client, LocalCluster

    if scheduler:
        try:
            client = Client(scheduler, timeout="5s")
        except (OSError, TimeoutError) as exc:
            raise InputError(f"no Dask scheduler answers at {scheduler} ({exc}); start one "
                             "with `dask scheduler` and workers with `dask worker ADDRESS`, "
                             "or leave out --scheduler for a LocalCluster") from None
        with client:
            yield client
        return
    import dask
    from distributed.utils import get_mp_context

    from core.runtime import forkserver

    # a point whose worker dies (killed, out of memory) is recorded as failed at once rather
    # than tried again on the next worker, which it might take down too; workers are forked
    # from a server process that has imported the planner once (core.runtime.forkserver)
    with dask.config.set({"distributed.scheduler.allowed-failures": 0,
                          "distributed.worker.multiprocessing-method": "forkserver"}):
        get_mp_context()  # Dask sets its own preload list the first time: ours replaces it
        forkserver.context()
        with LocalCluster(n_workers=workers or default_workers(), threads_per_worker=1,
                          processes=True, dashboard_address=":0",
                          silence_logs=logging.ERROR) as cluster, Client(cluster) as client:
            yield client


def default_workers(points: int | None = None) -> int:
    """A LocalCluster's default size: one worker per core, no more than there are points."""
    return max(1, min(os.cpu_count() or 1, points or os.cpu_count() or 1))


def run_sweep(points: typing.Sequence[SweepPoint], workers: int | None = None,
              scheduler: str | None = None, progress=None, client=None) -> list[dict]:
    """Run every point as a Dask task; the rows in point order.

    Parameters
    ----------
    points : sequence of SweepPoint
        From :func:`sweep_points`.
    workers : int, optional
        The LocalCluster's worker processes (default: :func:`default_workers`).
    scheduler : str, optional
        Address of an existing Dask scheduler (``tcp://host:8786``) in place of a LocalCluster.
    progress : callable, optional
        ``progress(done, total, row)`` as each task finishes, in the order they finish.
    client : dask.distributed.Client, optional
        A client to use as it is (then ``workers`` and ``scheduler`` are not used).

    Returns
    -------
    list of dict
        One row per point (:func:`point_row`), by ``index``; failed points have ``status``
        ``error`` and their message in ``error``.
    """
    if client is None:
        with dask_client(workers or default_workers(len(points)), scheduler) as own:
            return run_sweep(points, progress=progress, client=own)
    from dask.distributed import as_completed

    futures = {client.submit(run_point, p, pure=False, key=f"sweep-point-{p.index}-"
                             f"{os.urandom(4).hex()}"): p for p in points}
    rows = {}
    for done, future in enumerate(as_completed(futures), 1):
        point = futures[future]
        if future.status == "error":  # the task itself died (its worker lost, say)
            exc = future.exception()
            why = ("its worker process died (killed, or out of memory)"
                   if type(exc).__name__ == "KilledWorker" else f"{type(exc).__name__}: {exc}")
            rows[point.index] = point_row(point, error=why)
        else:
            rows[point.index] = future.result()
        if progress:
            progress(done, len(points), rows[point.index])
    return [rows[p.index] for p in points]


def pareto_front(rows: typing.Sequence[dict], cost: str = "viewpoints") -> list[dict]:
    """The rows no other of the same part beats: as low a ``cost`` (a column of
    :data:`COSTS`: viewpoints, or the cycle time), as much coverage, and one of them strictly
    better. Failed points are left out; sorted by part, then cost."""
    ok = [r for r in rows if r["status"] == "ok"]
    front = [r for r in ok if not any(
        o["part"] == r["part"] and o[cost] <= r[cost] and o["coverage"] >= r["coverage"]
        and (o[cost] < r[cost] or o["coverage"] > r["coverage"]) for o in ok)]
    return sorted(front, key=lambda r: (r["part"], r[cost], -r["coverage"]))


def sweep_csv(rows: typing.Sequence[dict]) -> str:
    """The rows as CSV text (sweep.csv): a header of the row keys, one line per point."""
    columns = _columns(rows)
    text = io.StringIO()
    writer = csv.DictWriter(text, columns, extrasaction="ignore", lineterminator="\n")
    writer.writeheader()
    writer.writerows(rows)
    return text.getvalue()


def _columns(rows) -> list[str]:
    return [c for c in rows[0] if c != "traceback"] if rows else ["index", "part"]


def write_sweep(out: str | Path, rows: typing.Sequence[dict], meta: dict | None = None
                ) -> dict[str, Path]:
    """Write DIR/sweep.csv and DIR/sweep.json (the same rows, with ``meta``); the Pareto plot
    DIR/sweep.html is the figures layer's (:func:`viz.figures.write_sweep_html`).

    Returns
    -------
    dict
        The paths by kind: ``csv``, ``json``.
    """
    out = Path(out)
    out.mkdir(parents=True, exist_ok=True)
    paths = {"csv": out / "sweep.csv", "json": out / "sweep.json"}
    paths["csv"].write_text(sweep_csv(rows))
    columns = _columns(rows)
    failures = [{"index": r["index"], "error": r["error"], "traceback": r["traceback"]}
                for r in rows if "traceback" in r]
    data = {**(meta or {}), "rows": [{c: r[c] for c in columns} for r in rows],
            "failures": failures}
    paths["json"].write_text(jsontext.dumps(data) + "\n")
    return paths
