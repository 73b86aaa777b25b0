"""ppcnet plot (issue 11 section 5) and ppcnet compare (section 7): the
figures from a simulate trace, a run's recording and an emulation's trace
(plot.save_run_trace); bad input is one line, exit 2."""

import numpy as np
import pytest

from ppcnet.cli import main
from tests.conftest import CONFIGS

pytest.importorskip("matplotlib")

PAPER = str(CONFIGS / "paper.yaml")
FIVE = ["fig_follower_states.png", "fig_agent_inputs.png", "fig_normalized_performance.png",
        "fig_prescribed_error_follower_4.png", "fig_correction_states.png"]


def _is_png(path):
    return path.read_bytes()[:8] == b"\x89PNG\r\n\x1a\n" and path.stat().st_size > 10_000


@pytest.fixture(scope="module")
def runs(tmp_path_factory):
    d = tmp_path_factory.mktemp("plot")
    assert main(["simulate", PAPER, "--set", "horizon=8", "--grid", "0.005",
                 "--trace", str(d / "ref.npz"), "--rrd", str(d / "ref.rrd")]) == 0
    assert main(["run", PAPER, "--clock", "virtual", "--set", "horizon=8", "--out", str(d / "v"),
                 "--no-progress"]) == 0
    return d


def test_plot_a_simulate_trace_writes_the_five_figures_and_the_raster(runs, capsys):
    out = runs / "png_ref"
    assert main(["plot", str(runs / "ref.npz"), "--scenario", PAPER, "--set", "horizon=8",
                 "--out", str(out)]) == 0
    assert sorted(p.name for p in out.iterdir()) == sorted(FIVE + ["broadcasts.png"])
    assert all(_is_png(p) for p in out.iterdir())
    assert "wrote 6 figures" in capsys.readouterr().out


def test_plot_a_run_folder_reads_its_recording(runs):
    out = runs / "png_v"
    assert main(["plot", str(runs / "v"), "--out", str(out), "--follower", "6"]) == 0
    names = {p.name for p in out.iterdir()}
    assert "fig_prescribed_error_follower_6.png" in names and "broadcasts.png" in names
    assert all(_is_png(p) for p in out.iterdir())


def test_the_recording_and_the_trace_give_the_same_figure_data(runs):
    from ppcnet.plot import load
    from ppcnet.scenario import load as load_scenario
    sc = load_scenario(PAPER, ["horizon=8"])
    a, b = load(runs / "ref.npz", sc), load(runs / "ref.rrd")
    # the recording's times are whole nanoseconds
    assert a.ids == b.ids and np.allclose(a.t, b.t, rtol=0, atol=5e-10)
    for field in ("z", "u", "e", "s", "z0"):
        assert np.allclose(getattr(a, field), getattr(b, field), rtol=0, atol=1e-12, equal_nan=True)
    # Delta_i from the scenario (npz) against the recorded envelope rho+Delta+s (rrd)
    assert np.allclose(a.envelope, b.envelope, rtol=1e-12)
    assert np.allclose(a.continuous_max, b.continuous_max, rtol=1e-12)
    assert np.allclose(a.sampled_max, b.sampled_max, rtol=1e-12)
    assert sorted(zip(np.round(a.bcast_t * 1e9), a.bcast_node)) == \
        sorted(zip(np.round(b.bcast_t * 1e9), b.bcast_node))
    assert b.name == "paper" and b.mode == "reference"


def test_an_emulation_trace_has_the_simulate_arrays_and_plots_with_its_latency(tmp_path):
    from ppcnet.certificate import certify
    from ppcnet.plot import figures, load, save_run_trace
    from ppcnet.scenario import load as load_scenario
    from tests.runtime.conftest import virtual_run
    sc = load_scenario(PAPER, ["horizon=3"])
    _, monitor, summary = virtual_run(sc)
    path = tmp_path / "run.npz"
    save_run_trace(path, monitor, "virtual")
    assert main(["simulate", PAPER, "--set", "horizon=3", "--trace", str(tmp_path / "s.npz")]) == 0
    with np.load(path) as run, np.load(tmp_path / "s.npz") as ref:
        assert set(ref.files) <= set(run.files)
        assert set(run.files) - set(ref.files) == {"delta", "sbar", "recv_t", "recv_latency_ms"}
        assert run["z"].shape == (6, 301) and run["bcast_t"].size == sum(
            1 + n for n in summary["transmissions"]["per_node"].values())
        assert np.allclose(run["sbar"], [f.sbar for f in certify(sc).followers])
        assert run["recv_t"].size == 0                     # the virtual clock: no wall latency
    fd = load(path)
    fd.latency = (np.array([0.5, 1.0, 2.0]), np.array([1.0, 2.0, 3.0]))   # as a wall run has
    paths = figures(fd, tmp_path / "png")
    assert [p.name for p in paths] == FIVE + ["broadcasts.png", "latency.png"]


@pytest.mark.parametrize("argv, message", [
    (["plot", "nope.npz"], "nope.npz: no such file or folder"),
    (["plot", PAPER], "must be a run folder, a .npz trace or a .rrd recording"),
    (["plot", "{d}/ref.npz"], "the trace has no Delta_i; give the scenario"),
    (["plot", "{d}/ref.npz", "--set", "horizon=8"], "--set needs --scenario"),
    (["plot", "{d}/ref.rrd", "--follower", "9"], "--follower must be a follower of paper, 1..6"),
    (["plot", "{d}/ref.rrd", "--follower", "-1"], "--follower must be an integer >= 0"),
    (["compare", "{d}/ref.rrd"], "needs two recordings or more"),
    (["compare", "{d}/ref.rrd", "nope.rrd", "--out", "{d}/c.rrd"], "nope.rrd: no such file"),
    (["compare", "{d}/ref.rrd", "{d}/ref.rrd", "--names", "a"], "--names must give one name"),
])
def test_bad_input_is_one_line(runs, capsys, argv, message):
    argv = [a.format(d=runs) for a in argv]
    assert main(argv) == 2
    err = capsys.readouterr().err
    assert message in err and err.count("\n") == 1


def test_compare_puts_both_runs_in_one_recording(runs, capsys):
    from ppcnet.recording import read_rrd, recording_name
    out = runs / "cmp.rrd"
    v = runs / "v" / "recording.rrd"
    assert main(["compare", str(runs / "ref.rrd"), str(v), "--out", str(out)]) == 0
    text = capsys.readouterr().out
    s = read_rrd(out)
    assert recording_name(out) == "compare · reference · paper vs virtual clock · paper"
    ref, emu = read_rrd(runs / "ref.rrd"), read_rrd(v)
    for key, rec in (("reference_paper", ref), ("virtual_clock_paper", emu)):
        for kind, entity in (("continuous_max", "/normalized/continuous_max"),
                             ("sampled_max", "/normalized/sampled_max"),
                             ("leader_error", "/leader_error/norm")):
            assert np.array_equal(s[f"/compare/{kind}/{key}"][1], rec[entity][1])
        n = sum(np.count_nonzero(tv[0] > 0) for e, tv in rec.items() if e.startswith("/events/"))
        assert s[f"/compare/broadcasts/{key}"][1][-1] == n
        assert f"{n:>10}" in text
    line = next(x for x in text.splitlines() if x.startswith("virtual clock"))
    assert f"{np.max(emu['/normalized/continuous_max'][1]):.4g}" in line


def test_run_and_launch_write_a_trace_with_the_simulate_arrays(tmp_path, capsys):
    # run --trace writes the monitor's grid as simulate --trace's arrays; ppcnet plot reads it
    trace = tmp_path / "run.npz"
    assert main(["run", str(CONFIGS / "paper.yaml"), "--clock", "virtual", "--set", "horizon=2",
                 "--out", str(tmp_path / "r"), "--trace", str(trace), "--no-progress"]) == 0
    assert str(trace) in capsys.readouterr().out            # in the 'wrote' line
    ref = tmp_path / "ref.npz"
    assert main(["simulate", str(CONFIGS / "paper.yaml"), "--set", "horizon=2", "--trace", str(ref),
                 "--grid", "0.01"]) == 0
    got, want = np.load(trace), np.load(ref)
    assert set(want.files) <= set(got.files)
    assert np.array_equal(got["t"], want["t"])               # the 100 Hz telemetry grid
    assert np.allclose(got["z"], want["z"], atol=1e-7)
    assert main(["plot", str(trace), "--out", str(tmp_path / "figs")]) == 0
    assert len(list((tmp_path / "figs").glob("fig_*.png"))) == 5
