"""``ppcnet sweep SPEC.yaml``: many runs of one scenario over a grid and/or
a random sample of parameters, on a local process pool or a Dask cluster.

A spec (YAML)::

    scenario: paper.yaml            # relative to the spec's folder
    mode: virtual                   # simulate (the exact reference) or virtual
    set: ["horizon=5"]              # fixed --set items, applied first
    grid:                           # every combination
      followers[*].threshold: [0.005, 0.01, 0.02]    # [*]: every element of the list
      latency: ["0", "0.005,0.002"]                  # link models, DELAY[,JITTER[,LOSS]]
      seed: [1, 2, 3]                                # the link model's seed
      baseline: ["periodic", "continuous"]           # mode simulate: compared, as --baseline
    random:                         # and/or n draws, uniform in [low, high] (combined with the grid)
      n: 4
      seed: 0                       # the draws' own seed
      ranges: {defaults.theta: [5, 20]}

Every point is a dict of parameters with a stable id (a hash of them and of
the context: the scenario file's text, the mode, the fixed overrides, the
telemetry rate and the ppcnet version). Each
finished point is written to ``OUT/points/<id>.json`` at once, so a sweep
that was stopped resumes where it was: points already done are skipped
(failed ones are run again). ``OUT/results.parquet`` has one row per point
(its parameters, the summary's figures, both verdicts, its error if it
failed), ``OUT/summary.txt`` the table printed at the end, and the trade-off
plots (transmissions against threshold, max normalized error against delay)
are PNG files beside them.

Where the points run: a ``concurrent.futures`` executor, either a local
process pool or ``distributed.Client(address).get_executor()``: the same
submission and collection code for both.
"""

from __future__ import annotations

import concurrent.futures
import hashlib
import json
import math
import os
import random
import sys
import time
import traceback
from collections.abc import Callable
from dataclasses import dataclass, field
from itertools import product
from pathlib import Path

from .scenario_file import ScenarioError, apply_override, read_raw

MODES = ("simulate", "virtual")
SPEC_FIELDS = ("scenario", "mode", "set", "grid", "random", "telemetry_rate")
SPECIAL = ("latency", "seed", "baseline")          # axes that are not --set paths


@dataclass(frozen=True)
class Spec:
    """A checked sweep spec: the scenario file, the mode, the fixed
    overrides and the points (each a dict of parameters, in order)."""

    source: str
    scenario: str
    mode: str
    fixed: tuple[str, ...]
    points: tuple[dict, ...]
    telemetry_rate: float = 100.0
    axes: tuple[str, ...] = field(default=())
    context: str = ""

    def id(self, params: dict) -> str:
        return point_id(params, self.context)


def point_id(params: dict, context: str = "") -> str:
    """A point's stable id: the same parameters in the same context (the
    scenario file's text, the mode, the fixed overrides, the telemetry
    rate and the ppcnet version: see load_spec), the same id, in every run;
    a change of any of them makes new points (nothing stale is skipped: a
    new version of ppcnet runs every point again)."""
    text = json.dumps({"params": params, "context": context}, sort_keys=True, separators=(",", ":"))
    return hashlib.sha256(text.encode()).hexdigest()[:12]


def load_spec(path: str | os.PathLike) -> Spec:
    """Read and check a spec (ScenarioError naming the spec, the field and the value)."""
    name = str(path)
    raw = read_raw(path)
    if not isinstance(raw, dict):
        raise ScenarioError(name, "", "must be a mapping with scenario, mode and grid and/or random",
                            raw)
    unknown = sorted(set(raw) - set(SPEC_FIELDS))
    if unknown:
        raise ScenarioError(name, unknown[0], f"unknown field; the fields are {', '.join(SPEC_FIELDS)}")
    if "scenario" not in raw or not isinstance(raw["scenario"], str):
        raise ScenarioError(name, "scenario", "must name a scenario file", raw.get("scenario"))
    scenario = Path(raw["scenario"])
    if not scenario.is_absolute():
        scenario = Path(path).parent / scenario
    mode = raw.get("mode", "simulate")
    if mode not in MODES:
        raise ScenarioError(name, "mode", f"must be one of {', '.join(MODES)}", mode)
    fixed = raw.get("set") or []
    if not isinstance(fixed, list) or not all(isinstance(s, str) for s in fixed):
        raise ScenarioError(name, "set", "must be a list of PATH=VALUE items", fixed)
    rate = raw.get("telemetry_rate", 100.0)
    if isinstance(rate, bool) or not isinstance(rate, (int, float)) or not 0 < rate < math.inf:
        raise ScenarioError(name, "telemetry_rate", "must be a number > 0", rate)
    base = read_raw(scenario)
    for item in fixed:
        base = apply_override(str(scenario), base, item)

    grid = raw.get("grid") or {}
    if not isinstance(grid, dict):
        raise ScenarioError(name, "grid", "must map parameters to lists of values", grid)
    axes: list[tuple[str, list]] = []
    for key, values in grid.items():
        if not isinstance(values, list) or not values:
            raise ScenarioError(name, f"grid.{key}", "must be a non-empty list of values", values)
        _check_axis(name, f"grid.{key}", key, base, values[0])
        for v in values:
            _check_value(name, f"grid.{key}", key, v)
        axes.append((key, values))
    if mode != "simulate" and "baseline" in grid:
        raise ScenarioError(name, "grid.baseline", "needs mode simulate (a baseline is a reference "
                            "run)", mode)
    draws: list[dict] = [{}]
    rnd = raw.get("random")
    if rnd is not None:
        draws = _draws(name, rnd, base)
    if not axes and rnd is None:
        raise ScenarioError(name, "", "has no points: give grid and/or random")
    points = []
    for combo in product(*(values for _, values in axes)):
        for draw in draws:
            points.append({**dict(zip((k for k, _ in axes), combo)), **draw})
    from . import __version__
    context = hashlib.sha256(json.dumps([Path(scenario).read_text(), mode, fixed, float(rate),
                                         __version__]).encode()).hexdigest()
    ids = [point_id(p, context) for p in points]
    if len(set(ids)) != len(ids):
        raise ScenarioError(name, "grid", "lists one point twice")
    names = tuple(dict.fromkeys([k for k, _ in axes] + [k for d in draws for k in d]))
    return Spec(name, str(scenario), mode, tuple(fixed), tuple(points), float(rate), names,
                context)


def _check_axis(spec: str, where: str, key, base, value=1.0) -> None:
    """``key`` is latency, seed or a --set path of the scenario (a key the
    scenario may hold: the values themselves are checked per point, where a
    bad one is that point's recorded error)."""
    from .scenario import from_dict
    if not isinstance(key, str):
        raise ScenarioError(spec, where, "must be a --set path, latency, seed or baseline", key)
    if key in SPECIAL:
        return
    try:
        raw = json.loads(json.dumps(base))
        for item in expand(key, value, raw):
            raw = apply_override("<check>", raw, item)
        from_dict(raw, "<check>")
    except ScenarioError as exc:
        if exc.file != "<check>" or "unknown key" in exc.message or exc.path.startswith("--set") \
                or "[*]" in exc.path:
            raise ScenarioError(spec, where, exc.message) from None


def _check_value(spec: str, where: str, key: str, v) -> None:
    if key == "seed":
        if isinstance(v, bool) or not isinstance(v, int) or v < 0:
            raise ScenarioError(spec, where, "seeds must be integers >= 0", v)
    elif key == "latency":
        from .transport.latency import parse_link
        try:
            parse_link(str(v))
        except ValueError as exc:
            raise ScenarioError(spec, where, f"latency {exc}", v) from None
    elif key == "baseline":
        from .baseline import parse
        try:
            parse(str(v))
        except ValueError as exc:
            raise ScenarioError(spec, where, f"baseline must be {exc}", v) from None
    elif isinstance(v, bool) or not isinstance(v, (int, float, str)):
        raise ScenarioError(spec, where, "values must be numbers or strings", v)


def _draws(spec: str, rnd, base) -> list[dict]:
    if not isinstance(rnd, dict) or set(rnd) - {"n", "seed", "ranges"}:
        raise ScenarioError(spec, "random", "must have n, ranges and optionally seed", rnd)
    n = rnd.get("n")
    if isinstance(n, bool) or not isinstance(n, int) or n < 1:
        raise ScenarioError(spec, "random.n", "must be an integer >= 1", n)
    seed = rnd.get("seed", 0)
    if isinstance(seed, bool) or not isinstance(seed, int):
        raise ScenarioError(spec, "random.seed", "must be an integer", seed)
    ranges = rnd.get("ranges")
    if not isinstance(ranges, dict) or not ranges:
        raise ScenarioError(spec, "random.ranges", "must map parameters to [low, high]", ranges)
    for key, r in ranges.items():
        if key in SPECIAL:
            raise ScenarioError(spec, f"random.ranges.{key}", "is drawn from a grid list, not a range")
        ok = (isinstance(r, list) and len(r) == 2
              and all(isinstance(x, (int, float)) and not isinstance(x, bool) and math.isfinite(x)
                      for x in r) and r[0] <= r[1])
        if not ok:
            raise ScenarioError(spec, f"random.ranges.{key}", "must be [low, high], low <= high", r)
        _check_axis(spec, f"random.ranges.{key}", key, base, r[0])
    gen = random.Random(seed)
    return [{k: gen.uniform(lo, hi) for k, (lo, hi) in ranges.items()} for _ in range(n)]


def expand(key: str, value, raw) -> list[str]:
    """``followers[*].gain`` = v as one --set item per list element."""
    if "[*]" not in key:
        return [f"{key}={json.dumps(value)}"]
    head, tail = key.split("[*]", 1)
    node = raw
    for part in head.split("."):
        node = node.get(part) if isinstance(node, dict) else None
    if not isinstance(node, list):
        raise ScenarioError("<check>", key, f"[*]: {head} is not a list")
    out = []
    for k in range(len(node)):
        out += expand(f"{head}[{k}]{tail}", value, raw)
    return out


# -- one point ----------------------------------------------------------------------------------

def run_point(scenario: str, fixed: tuple[str, ...], mode: str, params: dict,
              telemetry_rate: float = 100.0, pid: str | None = None) -> dict:
    """One point (id ``pid``): its row (parameters, figures, verdicts; or its
    error). A top-level function of plain arguments: it travels to any worker."""
    row: dict = {"point": pid or point_id(params),
                 **{f"param:{k}": _cell(v) for k, v in params.items()}}
    t0 = time.perf_counter()
    try:
        from . import api
        raw = read_raw(scenario)
        items = list(fixed)
        for item in fixed:
            raw = apply_override(scenario, raw, item)
        for key, value in params.items():
            if key not in SPECIAL:
                items += expand(key, value, raw)
        sc = api.load(scenario, items)
        latency, seed = params.get("latency"), params.get("seed", 0)
        latency = None if latency is None else str(latency)
        if mode == "simulate":
            baseline = params.get("baseline")
            res = api.simulate(sc, latency=latency, seed=seed,
                               baseline=None if baseline is None else str(baseline))
        else:
            res = api.emulate(sc, clock="virtual", latency=latency, seed=seed,
                              telemetry_rate=telemetry_rate)
        from .sweep_report import figures
        row.update(figures(res.summary))
        row.update(status="ok", error=None)
    except Exception as exc:             # a failed point is recorded; the sweep goes on
        msg = str(exc) if isinstance(exc, (ScenarioError, RuntimeError, ArithmeticError)) else \
            "".join(traceback.format_exception_only(type(exc), exc)).strip()
        row.update(status="error", error=msg)
    row["seconds"] = time.perf_counter() - t0
    return row


def _cell(v):
    return v if isinstance(v, (int, float)) and not isinstance(v, bool) else str(v)


# -- the sweep ----------------------------------------------------------------------------------

class Progress:
    """points done / total on stderr, when it is a terminal."""

    def __init__(self, total: int, enabled: bool):
        self.total, self.done, self.failed = total, 0, 0
        self.enabled = enabled and sys.stderr.isatty()

    def __call__(self, ok: bool) -> None:
        self.done += 1
        self.failed += not ok
        if self.enabled:
            frac = self.done / max(self.total, 1)
            sys.stderr.write(f"\r  [{'#' * int(30 * frac):<30}] {self.done}/{self.total} points"
                             f"{f' ({self.failed} failed)' if self.failed else ''}")
            sys.stderr.flush()
            if self.done == self.total:
                sys.stderr.write("\n")


def done_points(out: Path) -> dict[str, dict]:
    """The rows of the points already done (status ok) in ``out``."""
    rows = {}
    for f in sorted((out / "points").glob("*.json")):
        try:
            row = json.loads(f.read_text())
        except (OSError, ValueError):
            continue
        if row.get("status") == "ok":
            rows[row["point"]] = row
    return rows


def run_sweep(spec: Spec, out: Path, executor: concurrent.futures.Executor,
              progress: Callable[[bool], None] | None = None) -> tuple[list[dict], int]:
    """Run the points of ``spec`` not yet done in ``out`` on ``executor``
    (any concurrent.futures.Executor: a process pool, or a Dask client's);
    each row saved as it arrives. Returns (every row in spec order, the
    number of points skipped)."""
    (out / "points").mkdir(parents=True, exist_ok=True)
    done = done_points(out)
    todo = [p for p in spec.points if spec.id(p) not in done]
    futures = {executor.submit(run_point, spec.scenario, spec.fixed, spec.mode, p,
                               spec.telemetry_rate, spec.id(p)): p for p in todo}
    rows = dict(done)
    try:
        for fut in concurrent.futures.as_completed(futures):
            try:
                row = fut.result()
            except Exception as exc:     # the worker died (BrokenProcessPool, KilledWorker...)
                row = _crashed(futures[fut], spec.id(futures[fut]), exc)
            _write_atomic(out / "points" / f"{row['point']}.json", json.dumps(row, indent=1))
            rows[row["point"]] = row
            if progress:
                progress(row["status"] == "ok")
    except BaseException:                # Ctrl-C: the points not started are not run
        for fut in futures:
            fut.cancel()
        raise
    return [rows[spec.id(p)] for p in spec.points], len(spec.points) - len(todo)


def _crashed(params: dict, pid: str, exc: Exception) -> dict:
    """The row of a point whose worker died under it: its error (a rerun runs it again)."""
    what = f"{type(exc).__name__}: {exc}" if str(exc) else type(exc).__name__
    return {"point": pid, **{f"param:{k}": _cell(v) for k, v in params.items()},
            "status": "error", "error": f"the worker running this point died: {what}",
            "seconds": None}


def _write_atomic(path: Path, text: str) -> None:
    tmp = path.with_name(path.name + ".tmp")
    tmp.write_text(text)
    os.replace(tmp, path)


def local_executor(workers: int | None) -> concurrent.futures.Executor:
    """A process pool over ``workers`` (default: every core)."""
    import multiprocessing
    return concurrent.futures.ProcessPoolExecutor(workers or os.cpu_count() or 1,
                                                  mp_context=multiprocessing.get_context("spawn"))


def dask_executor(address: str):
    """(executor, client) of the Dask scheduler at ``address`` (tcp://HOST:PORT)."""
    from distributed import Client
    client = Client(address, timeout="10s")
    return client.get_executor(pure=False), client


def _stop(executor, client, cancel: bool = True) -> None:
    """Shut the executor down: after an interruption (Ctrl-C) or a failure,
    with its queued points cancelled (run_sweep has cancelled its futures;
    a Dask executor's shutdown(wait=False) cancels what remains)."""
    if client is not None:               # Dask: shutdown(wait=False) cancels the futures
        executor.shutdown(wait=not cancel)
        client.close()
        return
    executor.shutdown(wait=True, cancel_futures=cancel)


def sweep(spec: Spec, out: Path, scheduler: str | None = None, workers: int | None = None,
          progress: bool = False) -> dict:
    """Run a sweep to its files; returns {"rows", "skipped", "paths", "table"}."""
    client = None
    if scheduler is None:
        executor = local_executor(workers)
    else:
        executor, client = dask_executor(scheduler)
    done = done_points(out) if (out / "points").is_dir() else {}
    todo = sum(spec.id(p) not in done for p in spec.points)     # as run_sweep counts them
    try:
        rows, skipped = run_sweep(spec, out, executor, Progress(todo, progress))
    except BaseException:
        _stop(executor, client)          # the queued points are cancelled, not run
        raise
    _stop(executor, client, cancel=False)
    from .sweep_report import plots, summary_table, write_parquet
    write_parquet(rows, out / "results.parquet")
    table = summary_table(spec, rows)
    (out / "summary.txt").write_text(table)
    pngs = plots(spec, rows, out)
    return {"rows": rows, "skipped": skipped, "table": table,
            "paths": [out / "results.parquet", out / "summary.txt", *pngs]}

