"""The frozen options: built once from the command line, given back to a
child process as flags that parse to the same object."""

import dataclasses

import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

from ppcnet.cli.args import build_parser, injected, outputs, zenoh
from ppcnet.options import Injected, OutputOptions, RunOptions
from ppcnet.transport.latency import LinkModel

delays = st.floats(min_value=0, max_value=10, allow_nan=False, allow_infinity=False)
links = st.builds(LinkModel, delays, delays, st.floats(min_value=0, max_value=0.999))


def parse_agent(paper, argv):
    return build_parser().parse_args(["agent", str(paper.source), "--node", "1",
                                      "--run-name", "r", *argv])


@settings(max_examples=50, deadline=None)
@given(link=links, edge=st.one_of(st.none(), links), seed=st.integers(0, 2**63))
def test_injected_flags_parse_back_to_the_same_options(paper, link, edge, seed):
    edges = {} if edge is None else {(0, 1): edge}
    inj = Injected.of(link, edges, seed)
    args = parse_agent(paper, inj.to_argv())
    assert injected(args, paper) == inj


def test_an_edge_not_in_the_scenario_is_refused_by_name(paper):
    from ppcnet.cli.args import UsageError
    args = parse_agent(paper, ["--edge-latency", "5-1=0.1"])
    with pytest.raises(UsageError, match=r"--edge-latency 5-1: no such edge"):
        injected(args, paper)


def test_options_are_frozen(paper):
    opts = RunOptions(paper)
    with pytest.raises(dataclasses.FrozenInstanceError):
        opts.time_scale = 2.0                          # type: ignore[misc]
    with pytest.raises(dataclasses.FrozenInstanceError):
        opts.outputs.serve = 0                         # type: ignore[misc]


def test_run_flags_become_one_options_object(paper, tmp_path):
    args = build_parser().parse_args(["run", str(paper.source), "--out", str(tmp_path), "--serve",
                                      "0", "--json", "-", "--listen", "tcp/127.0.0.1:0"])
    assert outputs(args) == OutputOptions(tmp_path, "-", None, None, 0, False)
    assert zenoh(args).listen == ("tcp/127.0.0.1:0",) and zenoh(args).connect is None
    assert Injected.of().summary() == {"delay": 0.0, "jitter": 0.0, "loss": 0.0, "seed": 0}
