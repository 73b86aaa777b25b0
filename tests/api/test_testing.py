"""The pytest plugin ppcnet.testing: the README's example run by pytest on a
user's test file (pytester, the plugin loaded through its pytest11 entry
point), a broken scenario and a violated bound failing readably, the
assertion's counts equal to the summary's, and the project's own scenarios
checked with the fixture."""

from __future__ import annotations

import re
import shutil

import pytest

import ppcnet
from ppcnet.testing import BOUNDS, assert_bounds, violations
from tests.conftest import CONFIGS, ROOT


def readme_plugin_example() -> str:
    readme = (ROOT / "README.md").read_text()
    section = readme[readme.index("### Testing your scenarios (pytest)"):]
    return re.search(r"```python\n(.*?)```", section, re.S).group(1)


def user_folder(pytester):
    shutil.copy(CONFIGS / "paper.yaml", pytester.path / "paper.yaml")


def test_the_readme_example_passes_in_a_users_pytest(pytester):
    user_folder(pytester)
    pytester.makepyfile(test_fleet=readme_plugin_example())
    # a fresh interpreter: the plugin comes from the entry point, nothing else set up
    result = pytester.runpytest_subprocess("-p", "no:cacheprovider")
    result.assert_outcomes(passed=2)


def test_a_broken_scenario_fails_readably(pytester):
    user_folder(pytester)
    text = (CONFIGS / "paper.yaml").read_text().replace("{id: 2, z0: -1.0, rho0: 1.5}",
                                                        "{id: 2, z0: -1.0, rho0: 1.5, gain: -1}")
    (pytester.path / "broken.yaml").write_text(text)
    pytester.makepyfile(test_user="""
        from ppcnet.testing import assert_bounds

        def test_broken(ppcnet_run):
            assert_bounds(ppcnet_run("broken.yaml"))

        def test_too_slow_a_network_for_the_theorem(ppcnet_run):
            res = ppcnet_run("paper.yaml", {"horizon": 10}, latency="0.005,0.002", seed=1)
            assert_bounds(res)                     # the network-aware verdict holds
            assert_bounds(res, verdict="ideal")    # the theorem assumes zero delay: fails
    """)
    result = pytester.runpytest_subprocess("-p", "no:cacheprovider")
    result.assert_outcomes(passed=0, failed=2)
    out = result.stdout.str()
    # the scenario's one line, no traceback
    section = out.split("_ test_broken _")[1].split("_ test_too_slow")[0]
    assert [line for line in section.splitlines() if line.strip("_ ")] == [
        "broken.yaml: followers[1].gain: must be > 0 (got -1)"]
    # which bound, which follower, when, by how much
    result.stdout.fnmatch_lines([
        "*ppcnet: 1 of 4 bounds violated in scenario 'paper' (virtual, ideal verdict):",
        "*  eq:s_result s_i <= sbar_i: follower 1, * samples from t = * s; worst at t = * s: "
        "* > *, by * (* % over)",
    ])


@pytest.mark.parametrize("mode", ["virtual", "reference"])
def test_the_assertion_counts_what_the_summary_counts(mode):
    sc = ppcnet.load(CONFIGS / "paper.yaml", {"horizon": 10})
    net = "0.005,0.002"
    res = (ppcnet.emulate(sc, latency=net, seed=1) if mode == "virtual"
           else ppcnet.simulate(sc, latency=net, seed=1))
    for verdict, key in (("ideal", "violations"), ("network", "violations_network")):
        found = violations(res, verdict)
        counts = {b: sum(v.count for v in found if v.bound == b) for b, _ in BOUNDS}
        assert counts == res.summary[key]
    assert res.summary["violations"]["s_bound"] > 0          # something to find (fails otherwise)
    worst = max(violations(res, "ideal"), key=lambda v: v.value - v.limit)
    assert worst.value > worst.limit and 0 <= worst.t_first <= worst.t_worst <= sc.horizon
    with pytest.raises(AssertionError, match=r"follower \d+, \d+ samples from t = "):
        assert_bounds(res, verdict="ideal")
    assert_bounds(res)           # the network-aware verdict: held


def test_a_moved_sample_is_found_where_it_was_moved():
    # the assertion reads the trace itself: an error pushed over its envelope at one grid
    # instant is reported at that instant, for that follower, by that much
    import dataclasses
    import numpy as np
    from ppcnet.metrics import signals
    sc = ppcnet.load(CONFIGS / "paper.yaml", {"horizon": 2})
    res = ppcnet.emulate(sc)
    assert violations(res) == []
    k, j = 3, 57                                  # follower 4, t = 0.57 s
    sig = signals(sc, res.trace)
    limit = sig["rho"][k, j] + res.trace.s[k, j]
    ehat = sig["ehat"].copy()
    ehat[k, j] = 1.25 * limit
    bad = dataclasses.replace(res, trace=dataclasses.replace(res.trace, ehat=ehat))
    [v] = violations(bad)
    assert (v.bound, v.node, v.count, v.t_first, v.t_worst) == ("sampled", 4, 1, res.trace.t[j],
                                                                 res.trace.t[j])
    assert np.isclose(v.value, 1.25 * limit) and np.isclose(v.limit, limit)


@pytest.mark.parametrize("name", sorted(p.stem for p in CONFIGS.glob("*.yaml") if p.stem != "large"))
def test_every_bundled_scenario_holds_its_bounds(ppcnet_run, name):
    # the project's own scenarios, through the fixture its users get
    assert_bounds(ppcnet_run(CONFIGS / f"{name}.yaml", {"horizon": 3}), verdict="ideal")


def test_the_fixture_fails_on_a_missing_file(pytester):
    pytester.makepyfile(test_user="""
        def test_missing(ppcnet_run):
            ppcnet_run("nope.yaml")
    """)
    result = pytester.runpytest_subprocess("-p", "no:cacheprovider")
    result.assert_outcomes(failed=1)
    result.stdout.fnmatch_lines(["*Failed: nope.yaml: no such file"])


@pytest.mark.parametrize("verdict", ["ideal", "network"])
def test_a_nan_is_counted_as_the_summary_counts_it(verdict):
    # NaN in s_i and in the states: the normalized errors count it (a broken barrier), s_i's
    # and the leader bound's comparisons do not (metrics.summarize); the plugin agrees
    import dataclasses
    import numpy as np
    from ppcnet.certificate import certify
    from ppcnet.metrics import summarize
    sc = ppcnet.load(CONFIGS / "paper.yaml", {"horizon": 2})
    res = ppcnet.emulate(sc, latency="0.005,0.002", seed=1)
    s, z = res.trace.s.copy(), res.trace.z.copy()
    s[1, 40:43] = np.nan                       # follower 2: three NaN instants
    z[3, 90] = np.nan                          # follower 4's state: its e, its neighbours', the leader error
    trace = dataclasses.replace(res.trace, s=s, z=z)
    bad = dataclasses.replace(res, trace=trace)
    summary = summarize(sc, certify(sc), trace, res.broadcasts, res.updates, "virtual", 0.0,
                        network=res.network)
    key = "violations" if verdict == "ideal" else "violations_network"
    found = violations(bad, verdict)
    counts = {b: sum(v.count for v in found if v.bound == b) for b, _ in BOUNDS}
    assert counts == summary[key]
    assert counts["sampled"] >= 3 and counts["continuous"] >= 4     # the NaNs were found
    [worst] = [v for v in found if v.bound == "sampled" and v.node == 2]
    assert worst.count == 3 and worst.t_first == trace.t[40] and np.isnan(worst.limit)
