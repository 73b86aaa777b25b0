"""ppcnet sweep: 3 thresholds x 3 seeds on the virtual clock give the same
rows on the local process pool and on a Dask LocalCluster; a rerun skips
every point; results.parquet reads back with pyarrow; a failed point is
recorded and the sweep goes on; a bad spec is one line."""

from __future__ import annotations

import concurrent.futures
import json
import shutil

import pytest

from ppcnet.cli import main
from ppcnet.sweep import load_spec
from tests.conftest import CONFIGS

pq = pytest.importorskip("pyarrow.parquet")

SPEC = """\
scenario: paper.yaml
mode: virtual
set: ["horizon=2"]
grid:
  followers[*].threshold: [0.005, 0.01, 0.02]
  latency: ["0.005,0.002"]
  seed: [1, 2, 3]
"""


def spec_file(tmp_path, text=SPEC):
    shutil.copy(CONFIGS / "paper.yaml", tmp_path / "paper.yaml")
    path = tmp_path / "spec.yaml"
    path.write_text(text)
    return path


def rows_of(out):
    rows = pq.read_table(out / "results.parquet").to_pylist()
    for r in rows:
        r.pop("seconds")
    return rows


def test_local_pool_and_dask_give_the_same_rows_and_a_rerun_skips_every_point(tmp_path, capsys):
    distributed = pytest.importorskip("distributed")
    spec = spec_file(tmp_path)
    assert main(["sweep", str(spec), "--out", str(tmp_path / "local"), "--workers", "2",
                 "--no-progress"]) == 0
    out = capsys.readouterr().out
    assert "9 points, 0 skipped (done before); mode virtual, local pool" in out
    local = rows_of(tmp_path / "local")
    assert len(local) == 9 and all(r["status"] == "ok" for r in local)
    # one row per point, in the spec's order, with its parameters and figures
    loaded = load_spec(spec)
    assert [r["point"] for r in local] == [loaded.id(p) for p in loaded.points]
    assert [(r["param:followers[*].threshold"], r["param:seed"]) for r in local] == [
        (c, s) for c in (0.005, 0.01, 0.02) for s in (1, 2, 3)]
    assert all(r["delay"] == 0.005 and r["verdict_network"] is not None for r in local)
    tx = [r["transmissions"] for r in local]
    assert tx[0] > tx[3] > tx[6] > 0            # a larger threshold: fewer transmissions
    # the seeds reach the runs: other jitter draws, other errors (the counts barely move:
    # 1791 for each seed at c = 0.005 over 2 s)
    assert len({r["max_normalized_sampled"] for r in local[:3]}) == 3

    # on 127.0.0.1 over TCP (as a remote scheduler is reached), workers as threads; torn down after
    with distributed.LocalCluster(n_workers=1, threads_per_worker=2, processes=False,
                                  protocol="tcp://", host="127.0.0.1", scheduler_port=0,
                                  dashboard_address=None) as cluster:
        assert main(["sweep", str(spec), "--out", str(tmp_path / "dask"), "--scheduler",
                     cluster.scheduler_address, "--no-progress"]) == 0
        out = capsys.readouterr().out
        assert f"9 points, 0 skipped (done before); mode virtual, Dask at {cluster.scheduler_address}" in out
    assert rows_of(tmp_path / "dask") == local

    # a rerun: every point is done, none runs again (their files untouched)
    before = {p.name: p.stat().st_mtime_ns for p in (tmp_path / "local" / "points").iterdir()}
    assert main(["sweep", str(spec), "--out", str(tmp_path / "local"), "--no-progress"]) == 0
    assert "9 points, 9 skipped (done before)" in capsys.readouterr().out
    assert {p.name: p.stat().st_mtime_ns for p in (tmp_path / "local" / "points").iterdir()} == before
    assert rows_of(tmp_path / "local") == local
    for png in ("transmissions_vs_followers_threshold.png",):
        assert (tmp_path / "local" / png).read_bytes()[:8] == b"\x89PNG\r\n\x1a\n"


def test_a_failed_point_is_recorded_and_the_sweep_goes_on(tmp_path, capsys):
    spec = spec_file(tmp_path, SPEC.replace("[0.005, 0.01, 0.02]", "[0.01, -1]")
                     .replace("seed: [1, 2, 3]", "seed: [1]"))
    assert main(["sweep", str(spec), "--out", str(tmp_path / "o"), "--workers", "1",
                 "--no-progress"]) == 0
    text = capsys.readouterr().out
    rows = pq.read_table(tmp_path / "o" / "results.parquet").to_pylist()
    assert [r["status"] for r in rows] == ["ok", "error"]
    assert rows[1]["error"] == f"{tmp_path / 'paper.yaml'}: followers[0].threshold: must be > 0 (got -1)"
    assert rows[1]["transmissions"] is None and rows[0]["transmissions"] > 0
    assert "2 points: 1 done, 1 failed" in text and "failed: " in text
    # a rerun runs the failed point again, not the done one
    done = json.loads((tmp_path / "o" / "points" / f"{rows[0]['point']}.json").read_text())
    assert main(["sweep", str(spec), "--out", str(tmp_path / "o"), "--workers", "1",
                 "--no-progress"]) == 0
    assert "2 points, 1 skipped" in capsys.readouterr().out
    assert json.loads((tmp_path / "o" / "points" / f"{rows[0]['point']}.json").read_text()) == done
    # another mode in the same folder: other points, none skipped
    spec.write_text(spec.read_text().replace("mode: virtual", "mode: simulate"))
    assert main(["sweep", str(spec), "--out", str(tmp_path / "o"), "--workers", "1",
                 "--no-progress"]) == 0
    assert "2 points, 0 skipped" in capsys.readouterr().out


def test_random_points_and_simulate_mode(tmp_path, capsys):
    spec = spec_file(tmp_path, """\
scenario: paper.yaml
mode: simulate
set: ["horizon=1"]
grid: {latency: ["0", "0.01"]}
random: {n: 2, seed: 5, ranges: {defaults.theta: [5, 20]}}
""")
    points = load_spec(spec).points
    assert len(points) == 4 and points == load_spec(spec).points         # drawn the same each time
    thetas = {p["defaults.theta"] for p in points}
    assert len(thetas) == 2 and all(5 <= t <= 20 for t in thetas)
    assert main(["sweep", str(spec), "--out", str(tmp_path / "o"), "--workers", "1",
                 "--no-progress"]) == 0
    capsys.readouterr()
    rows = pq.read_table(tmp_path / "o" / "results.parquet").to_pylist()
    assert [r["delay"] for r in rows] == [0.0, 0.0, 0.01, 0.01]
    assert rows[0]["verdict_network"] is None and rows[2]["verdict_network"] is not None
    assert (tmp_path / "o" / "max_normalized_vs_delay.png").is_file()


def test_a_baseline_axis_compares_the_communication(tmp_path, capsys):
    spec = spec_file(tmp_path, """\
scenario: paper.yaml
mode: simulate
set: ["horizon=2"]
grid: {baseline: ["periodic:0.05", "periodic:0.2"]}
""")
    assert main(["sweep", str(spec), "--out", str(tmp_path / "o"), "--workers", "1",
                 "--no-progress"]) == 0
    capsys.readouterr()
    rows = pq.read_table(tmp_path / "o" / "results.parquet").to_pylist()
    assert [r["param:baseline"] for r in rows] == ["periodic:0.05", "periodic:0.2"]
    # every node every period over 2 s: 7 x 40 and 7 x 10; the event-triggered run is the same
    assert [r["baseline_transmissions"] for r in rows] == [280, 70]
    assert rows[0]["transmissions"] == rows[1]["transmissions"]
    assert [r["transmissions_saved"] for r in rows] == [280 - rows[0]["transmissions"],
                                                        70 - rows[0]["transmissions"]]


@pytest.mark.parametrize("text, message", [
    ("scenario: paper.yaml\nmode: virtual\ngrid: {baseline: [continuous]}\n",
     "spec.yaml: grid.baseline: needs mode simulate (a baseline is a reference run) (got 'virtual')"),
    ("scenario: paper.yaml\ngrid: {baseline: [hourly]}\n", "spec.yaml: grid.baseline: baseline must be"),
    ("scenario: paper.yaml\nmode: fast\ngrid: {seed: [1]}\n", "spec.yaml: mode: must be one of simulate, virtual (got 'fast')"),
    ("scenario: paper.yaml\ngrid:\n  followers[*].nope: [1]\n",
     "spec.yaml: grid.followers[*].nope: unknown key; allowed: id, z0"),
    ("scenario: paper.yaml\ngrid:\n  leader[*].threshold: [1]\n",
     "spec.yaml: grid.leader[*].threshold: [*]: leader is not a list"),
    ("scenario: paper.yaml\ngrid: {seed: [-1]}\n", "spec.yaml: grid.seed: seeds must be integers >= 0 (got -1)"),
    ("scenario: paper.yaml\ngrid: {latency: ['0.01,x']}\n", "spec.yaml: grid.latency: latency must be"),
    ("scenario: paper.yaml\n", "spec.yaml: has no points: give grid and/or random"),
    ("scenario: nope.yaml\ngrid: {seed: [1]}\n", "nope.yaml: no such file"),
])
def test_a_bad_spec_is_one_line(tmp_path, capsys, monkeypatch, text, message):
    monkeypatch.chdir(tmp_path)
    spec_file(tmp_path, text)
    assert main(["sweep", "spec.yaml", "--no-progress"]) == 2
    err = capsys.readouterr().err
    assert err.count("\n") == 1 and message in err
    assert not (tmp_path / "sweeps").exists()          # nothing made before the checks passed


def test_a_new_ppcnet_version_makes_new_points(tmp_path, monkeypatch):
    import ppcnet
    spec = spec_file(tmp_path)
    before = load_spec(spec)
    monkeypatch.setattr(ppcnet, "__version__", ppcnet.__version__ + ".changed")
    after = load_spec(spec)
    assert before.points == after.points
    assert not {before.id(p) for p in before.points} & {after.id(p) for p in after.points}


QUICK = """\
scenario: paper.yaml
mode: simulate
set: ["horizon=0.5"]
grid:
  seed: [1, 2, 3]
"""


class Manual(concurrent.futures.Executor):
    """An executor run by hand: the first ``run`` points computed at once,
    the others left queued (or failed with ``crash``); what shutdown was asked."""

    def __init__(self, run=1, crash=None):
        self.run, self.crash, self.futures, self.shutdowns = run, crash, [], []

    def submit(self, fn, *args, **kwargs):
        fut = concurrent.futures.Future()
        if self.crash is not None:
            fut.set_exception(self.crash)
        elif len(self.futures) < self.run:
            fut.set_result(fn(*args, **kwargs))
        self.futures.append(fut)
        return fut

    def shutdown(self, wait=True, *, cancel_futures=False):
        self.shutdowns.append(cancel_futures)


def test_ctrl_c_cancels_the_queued_points(tmp_path, monkeypatch):
    from ppcnet import sweep as sw
    spec = load_spec(spec_file(tmp_path, QUICK))
    ex = Manual(run=1)
    monkeypatch.setattr(sw, "local_executor", lambda workers: ex)

    def interrupt(ok):
        raise KeyboardInterrupt
    monkeypatch.setattr(sw, "Progress", lambda total, enabled: interrupt)
    with pytest.raises(KeyboardInterrupt):
        sw.sweep(spec, tmp_path / "o")
    assert len(ex.futures) == 3 and ex.futures[0].done() and not ex.futures[0].cancelled()
    assert all(f.cancelled() for f in ex.futures[1:])       # the queued points: not run
    assert ex.shutdowns == [True]                          # shutdown(cancel_futures=True)
    assert len(list((tmp_path / "o" / "points").glob("*.json"))) == 1   # the finished one kept
    # a rerun resumes: the finished point is skipped
    ex2 = Manual(run=3)
    monkeypatch.undo()
    monkeypatch.setattr(sw, "local_executor", lambda workers: ex2)
    res = sw.sweep(spec, tmp_path / "o")
    assert res["skipped"] == 1 and len(ex2.futures) == 2 and ex2.shutdowns == [False]
    assert all(r["status"] == "ok" for r in res["rows"])


def test_an_axis_mixing_numbers_and_strings_is_one_text_column(tmp_path, capsys):
    spec = spec_file(tmp_path, QUICK.replace("seed: [1, 2, 3]", 'latency: [0, "0.005,0.002"]'))
    for rerun in (False, True):             # the rerun (every point saved) writes it too
        assert main(["sweep", str(spec), "--out", str(tmp_path / "o"), "--workers", "1",
                     "--no-progress"]) == 0
        assert f"2 points, {2 if rerun else 0} skipped" in capsys.readouterr().out
        table = pq.read_table(tmp_path / "o" / "results.parquet")
        assert str(table.schema.field("param:latency").type) == "string"
        assert table.column("param:latency").to_pylist() == ["0", "0.005,0.002"]
        assert table.column("status").to_pylist() == ["ok", "ok"]


def test_a_crashed_worker_is_that_points_error(tmp_path, monkeypatch, capsys):
    from concurrent.futures.process import BrokenProcessPool

    from ppcnet import sweep as sw
    ex = Manual(crash=BrokenProcessPool("A process in the process pool was terminated abruptly"))
    monkeypatch.setattr(sw, "local_executor", lambda workers: ex)
    spec = spec_file(tmp_path, QUICK)
    assert main(["sweep", str(spec), "--out", str(tmp_path / "o"), "--no-progress"]) == 1
    assert "3 points: 0 done, 3 failed" in capsys.readouterr().out
    rows = pq.read_table(tmp_path / "o" / "results.parquet").to_pylist()
    assert [r["status"] for r in rows] == ["error"] * 3
    assert [r["param:seed"] for r in rows] == [1, 2, 3]
    assert rows[0]["error"] == ("the worker running this point died: BrokenProcessPool: "
                                "A process in the process pool was terminated abruptly")
    # a rerun runs them again
    monkeypatch.setattr(sw, "local_executor", lambda workers: Manual(run=3))
    assert main(["sweep", str(spec), "--out", str(tmp_path / "o"), "--no-progress"]) == 0
    assert "3 points, 0 skipped" in capsys.readouterr().out


def test_the_progress_total_counts_this_specs_points_only(tmp_path, monkeypatch):
    from ppcnet import sweep as sw
    path = spec_file(tmp_path, QUICK)
    out = tmp_path / "o"
    monkeypatch.setattr(sw, "local_executor", lambda workers: Manual(run=3))
    sw.sweep(load_spec(path), out)               # 3 points of one context
    path.write_text(QUICK.replace("horizon=0.5", "horizon=0.4").replace("[1, 2, 3]", "[1, 2, 3, 4]"))
    totals = []

    class Counting(sw.Progress):
        def __init__(self, total, enabled):
            totals.append(total)
            super().__init__(total, enabled)
    monkeypatch.setattr(sw, "Progress", Counting)
    monkeypatch.setattr(sw, "local_executor", lambda workers: Manual(run=4))
    res = sw.sweep(load_spec(path), out)       # another context: none of the 3 is this spec's
    assert totals == [4] and res["skipped"] == 0
    monkeypatch.setattr(sw, "local_executor", lambda workers: Manual(run=4))
    path.write_text(QUICK.replace("horizon=0.5", "horizon=0.4").replace("[1, 2, 3]", "[1, 2, 3, 4, 5]"))
    sw.sweep(load_spec(path), out)
    assert totals == [4, 1]
