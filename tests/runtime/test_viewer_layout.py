"""The default layout (issue 11 section 7; issue 10 section 5 at fleet size):
the views a blueprint holds, their fixed ranges and contents, and the
recording a fleet-size run writes (distributions, heat map, worst
followers), read back with rerun.chunk.RrdReader."""

import numpy as np
import pytest
from rerun.chunk import RrdReader

from ppcnet.certificate import certify
from ppcnet.cli import main
from ppcnet.recording import read_rrd, read_texts
from ppcnet.scenario import load
from ppcnet.viewer_layout import FLEET, INSET, Layout, blueprint, views
from tests.conftest import CONFIGS


def _range(view, name):
    prop = view.properties.get(name)
    if prop is None:
        return None
    arrow = (prop.ranges if name == "VisibleTimeRanges" else prop.view_range).as_arrow_array()
    r = arrow.to_pylist()[0]
    return (r["range"] if "range" in r else r)["start"] / 1e9, \
        (r["range"] if "range" in r else r)["end"] / 1e9


def _contents(view):
    return view.contents.as_arrow_array().to_pylist() if hasattr(view.contents, "as_arrow_array") \
        else view.contents


@pytest.fixture(scope="module")
def paper_views():
    return views(blueprint(load(CONFIGS / "paper.yaml")))


def test_four_figures_have_an_inset_of_the_final_5_s_beside_the_full_view(paper_views):
    horizon = 30.0
    by_origin = {}
    for v in paper_views:
        by_origin.setdefault(str(v.origin), []).append(v)
    for origin in ("/inputs", "/normalized", "/envelope/follower_4", "/correction"):
        full, inset = by_origin[origin]
        assert _range(full, "VisibleTimeRanges") is None        # the whole run
        assert _range(inset, "VisibleTimeRanges") == (horizon - INSET, horizon)
        assert str(inset.name).startswith("final 5 s: ")
        # the full view shows a little past the horizon: the last tick's label fits
        lo, hi = _range(full, "TimeAxis")
        assert lo < 0 < horizon < hi <= 1.05 * horizon
    assert len(by_origin["/states"]) == 1


def test_the_leader_bound_has_a_view_of_its_own(paper_views):
    lead = [v for v in paper_views if str(v.origin) == "/leader_error"]
    assert len(lead) == 2
    error, bound = (str(_contents(v)) for v in lead)
    assert "+ /leader_error/norm" in error and "/leader_error/**" not in error
    assert "- /leader_error/norm" in bound


def test_views_without_data_are_left_out_until_it_arrives(paper_views):
    sc = load(CONFIGS / "paper.yaml")
    origins = {str(v.origin) for v in paper_views}
    assert not origins & {"/latency", "/delay", "/faults"}
    assert {"/graph", "/certificate", "/scenario", "/events"} <= origins
    full = {str(v.origin) for v in views(blueprint(sc, Layout(latency=True, delay=True,
                                                              faults=True)))}
    assert full - origins == {"/latency", "/delay", "/faults"}


def _fleet_yaml(n: int) -> str:
    rng = np.random.default_rng(5)
    lines = ["name: fleet", "horizon: 2.0", "leader:", '  trajectory: "sin(0.5*t)"',
             "  threshold: 0.01", "  bounds: [-1.0, 1.0]", "  max_rate: 0.5", "defaults:",
             "  rho_inf: 0.1", "  decay: 0.6", "  gain: 1.0", "  theta: 10.0", "  threshold: 0.01",
             "followers:"]
    lines += [f"  - {{id: {i}, z0: {rng.uniform(-1.5, 1.5):.4f}, rho0: {rng.uniform(4, 5):.4f}}}"
              for i in range(1, n + 1)]
    lines += ["edges:"] + [f"  - {{from: {int(rng.integers(0, i))}, to: {i}, weight: 1.0}}"
                           for i in range(1, n + 1)]
    return "\n".join(lines) + "\n"


@pytest.fixture(scope="module")
def fleet(tmp_path_factory):
    d = tmp_path_factory.mktemp("fleet")
    (d / "fleet.yaml").write_text(_fleet_yaml(FLEET + 5))
    assert main(["simulate", str(d / "fleet.yaml"), "--rrd", str(d / "fleet.rrd"),
                 "--grid", "0.002"]) == 0
    return load(d / "fleet.yaml"), d / "fleet.rrd"


def test_a_fleet_layout_shows_the_distributions_not_every_follower(fleet):
    sc, _ = fleet
    bp_views = views(blueprint(sc, Layout(worst=(7, 3, 12), worst_values={7: 0.5})))
    origins = [str(v.origin) for v in bp_views]
    for o in ("/fleet/continuous_norm", "/fleet/sampled_norm", "/fleet/s_ratio",
              "/fleet/broadcast_heatmap", "/fleet/broadcast_rate"):
        assert o in origins
    assert [o for o in origins if o.startswith("/envelope/")] == \
        ["/envelope/follower_7", "/envelope/follower_3", "/envelope/follower_12"]
    assert not {"/states", "/inputs", "/correction", "/events"} & set(origins)


def test_the_fleet_recording_holds_distributions_that_match_the_followers(fleet):
    sc, path = fleet
    s = read_rrd(path)
    ids = sc.graph.ids
    delta = np.array([sc.delta[i] for i in ids])[:, None]
    # the per-follower series are thinned to the telemetry period (10 ms), the fleet
    # distributions keep every grid instant (2 ms)
    t, mx = s["/fleet/continuous_norm/max"]
    assert t.size == 1001 and s["/envelope/follower_1/e"][0].size == 201
    assert np.array_equal(mx, s["/normalized/continuous_max"][1])
    e = np.vstack([s[f"/envelope/follower_{i}/e"][1] for i in ids])
    env = np.vstack([s[f"/envelope/follower_{i}/upper"][1] for i in ids])
    xi = np.abs(e) / env
    k = np.searchsorted(t, s["/envelope/follower_1/e"][0])
    assert np.allclose(mx[k], xi.max(axis=0), rtol=1e-12)
    assert np.allclose(s["/fleet/continuous_norm/median"][1][k], np.median(xi, axis=0), rtol=1e-12)
    assert np.allclose(s["/fleet/continuous_norm/p95"][1][k], np.percentile(xi, 95, axis=0),
                       rtol=1e-12)
    sbar = np.array([f.sbar for f in certify(sc).followers])[:, None]
    ratio = np.vstack([s[f"/correction/follower_{i}"][1] for i in ids]) / sbar
    assert np.allclose(s["/fleet/s_ratio/max"][1][k], ratio.max(axis=0), rtol=1e-12)
    del delta


def test_the_worst_followers_are_named_by_their_largest_normalized_error(fleet):
    sc, path = fleet
    doc = read_texts(path)["/fleet/worst"]
    rows = [line.split("|")[1:3] for line in doc.splitlines()[2:]]
    named = [int(r[0]) for r in rows]
    assert len(named) == 3
    # the recorded 2 ms fleet max is attained by someone; the named three are the top
    # three of the per-follower maxima (recomputed here on the recorded 10 ms series,
    # which can only be lower)
    s = read_rrd(path)
    per = {i: np.max(np.abs(s[f"/envelope/follower_{i}/e"][1]) / s[f"/envelope/follower_{i}/upper"][1])
           for i in sc.graph.ids}
    values = [float(r[1]) for r in rows]                  # printed to 6 digits
    for i, v in zip(named, values):
        assert v >= per[i] * (1 - 1e-6)
    assert values[0] == pytest.approx(np.max(s["/fleet/continuous_norm/max"][1]), rel=1e-6)
    assert values == sorted(values, reverse=True)
    # an unnamed follower above the third named one on the coarser series would be above
    # it on the full grid too, and named
    assert all(per[i] <= values[2] * (1 + 1e-6) for i in sc.graph.ids if i not in named)


def test_the_broadcast_heat_map_counts_every_broadcast(fleet):
    sc, path = fleet
    counts = {q: s[0].size for e, s in read_rrd(path).items() if e.startswith("/events/")
              for q in [int(e.rsplit("_", 1)[1])]}
    tensor = bars = None
    for chunk in RrdReader(str(path)).stream():
        b = chunk.to_record_batch()
        if chunk.entity_path == "/fleet/broadcast_heatmap":
            tensor = b.column("Tensor:data").to_pylist()[-1]
        if chunk.entity_path == "/fleet/broadcast_rate":
            bars = b.column("BarChart:values").to_pylist()[-1]
    assert tensor is not None and bars is not None
    nodes = [0, *sc.graph.ids]
    rate = np.asarray(bars[0]["buffer"], float)
    assert np.allclose(rate * sc.horizon, [counts[q] for q in nodes])
    heat = np.asarray(tensor[0]["buffer"], float).reshape(tensor[0]["shape"])
    assert heat.shape == (len(nodes), 100) and tensor[0]["names"] == ["node", "time bin"]
    assert np.allclose(heat.sum(axis=1) * sc.horizon / 100, [counts[q] for q in nodes])
    first = {q: s[0][0] for e, s in read_rrd(path).items() if e.startswith("/events/")
             for q in [int(e.rsplit("_", 1)[1])]}
    assert all(first[q] == 0.0 and heat[k, 0] > 0 for k, q in enumerate(nodes))


def test_an_emulated_fleet_logs_its_followers_at_10_hz_and_says_so(tmp_path):
    # issue 10: the monitor at fleet size; the distributions keep the telemetry rate
    (tmp_path / "fleet.yaml").write_text(_fleet_yaml(FLEET + 5))
    assert main(["run", str(tmp_path / "fleet.yaml"), "--clock", "virtual", "--out",
                 str(tmp_path / "v"), "--no-progress", "--latency", "0.01"]) == 0
    path = tmp_path / "v" / "recording.rrd"
    s = read_rrd(path)
    t, mx = s["/fleet/continuous_norm/max"]
    assert np.array_equal(np.sort(t), np.arange(201) / 100)          # 100 Hz, 2 s
    # the measured network's envelope (10 ms delays) at the follower's instants, its
    # leader bound at every instant
    assert np.array_equal(np.sort(s["/envelope/follower_7/net_measured/upper"][0]),
                          np.sort(s["/envelope/follower_7/upper"][0]))
    assert np.array_equal(np.sort(s["/leader_error/bound_net_measured"][0]), np.sort(t))
    sc = load(tmp_path / "fleet.yaml")
    for kind in ("states", "inputs", "correction"):
        for i in (1, FLEET + 5):
            ts = np.sort(s[f"/{kind}/follower_{i}"][0])
            assert np.allclose(ts, np.arange(21) / 10, rtol=0, atol=1e-9), (kind, i)
    xi = np.vstack([np.abs(s[f"/envelope/follower_{i}/e"][1]) / s[f"/envelope/follower_{i}/upper"][1]
                    for i in sc.graph.ids])
    te = s["/envelope/follower_1/e"][0]
    k = np.searchsorted(t, te)
    assert np.array_equal(t[k], te)
    assert np.allclose(mx[k], xi.max(axis=0), rtol=1e-12)   # the same instants, the same rows
    assert read_texts(path)["/fleet/rates"] == (
        "The per-follower series (states, inputs, correction, envelope) are sampled at 10 Hz; "
        "the maxima and the fleet's distributions at 100 Hz.")


def test_a_small_fleet_keeps_every_instant_of_every_follower(tmp_path):
    assert main(["run", str(CONFIGS / "paper.yaml"), "--set", "horizon=1", "--clock", "virtual",
                 "--out", str(tmp_path / "v"), "--no-progress"]) == 0
    s = read_rrd(tmp_path / "v" / "recording.rrd")
    assert s["/states/follower_3"][0].size == s["/normalized/continuous_max"][0].size == 101
    assert "/fleet/rates" not in read_texts(tmp_path / "v" / "recording.rrd")


def test_fleet_stats_are_nanmax_and_nanpercentile_bit_for_bit():
    import warnings
    from ppcnet.viewer_layout import fleet_stats
    x = np.random.default_rng(1).random((30, 40))
    x[3, 7] = np.nan
    x[:, 9] = np.nan            # a column of NaN only
    x[5:, 11] = np.nan
    with warnings.catch_warnings():
        warnings.simplefilter("ignore", RuntimeWarning)
        got = fleet_stats(x)
        want = (np.nanmax(x, axis=0), *np.nanpercentile(x, [95, 50], axis=0))
    for g, w in zip(got, want):
        assert np.array_equal(g, w, equal_nan=True)
    assert np.isnan(got[1][9]) and not np.isnan(got[1][7])


@pytest.mark.parametrize("rate", [100.0, 25.0, 14.0, 10.0, 5.0, 1000.0])
def test_a_fleets_per_follower_series_are_at_most_10_hz(tmp_path, rate):
    from ppcnet.viewer import RerunSink
    from ppcnet.viewer_layout import FLEET_SERIES_RATE
    (tmp_path / "fleet.yaml").write_text(_fleet_yaml(FLEET + 1))
    sc = load(tmp_path / "fleet.yaml")
    sink = RerunSink(sc, certify(sc), memory=True, telemetry_rate=rate)
    try:
        every = sink.series_every
        assert rate / every <= FLEET_SERIES_RATE * (1 + 1e-12)      # at most 10 Hz...
        assert every == 1 or rate / (every - 1) > FLEET_SERIES_RATE  # ...and no sparser
    finally:
        sink.close()
