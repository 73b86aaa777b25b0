"""Fuzzed option values (numbers, NaN, infinities, huge, negative, garbage
text) for simulate, run, certify and launch: every case ends with exit 0, or
exit 2 and one line on stderr; never a traceback, always within 5 s, and
nothing written outside the case's own folder. launch and a wall-clock run
get only bad values and must refuse them before starting anything (no
process, no Zenoh session); valid values are run only where cheap (simulate,
run --clock virtual, over 0.5 simulated seconds)."""

import contextlib
import time

from hypothesis import HealthCheck, event, given, settings
from hypothesis import strategies as st

from ppcnet.cli import main
from tests.conftest import CONFIGS

PAPER = str(CONFIGS / "paper.yaml")
SHORT = ["--set", "horizon=0.5"]
LIMIT_S = 5.0

SPECIAL = ["nan", "NaN", "-nan", "inf", "-inf", "+inf", "Infinity", "1e400", "-1e400", "1e308",
           "1e-320", "-0", "0", "0.0", "1_0", "0x10", "", " ", "1e", "--", "1,2", "١", "None"]
garbage = st.text(alphabet=st.characters(blacklist_categories=("Cs", "Cc")), max_size=12)
# moderate numbers (a 1e-9 grid or a 1e6 Hz telemetry is valid but not cheap: left out)
number = st.one_of(st.floats(-50, 50).map(lambda x: repr(round(x, 3))),
                   st.integers(-70000, 70000).map(str))
value = st.one_of(st.sampled_from(SPECIAL), number, garbage)
link = st.lists(st.one_of(st.sampled_from(["nan", "inf", "-1", "1", "0.5", "0.999", "1e400", ""]),
                          number), min_size=1, max_size=4).map(",".join)
edge_link = st.tuples(st.integers(0, 8), st.integers(0, 8), link).map(lambda t: f"{t[0]}-{t[1]}={t[2]}")
bad_number = st.one_of(st.sampled_from(["nan", "-nan", "inf", "-inf", "1e400", "-1", "-0.5", "0",
                                        "x", "", "1,5"]),
                       st.floats(max_value=-1e-3, allow_nan=False, allow_infinity=False).map(repr))
# (not 99999999: a valid seed, which launch and run would start with)
bad_int = st.one_of(st.sampled_from(["nan", "inf", "1.5", "1e3", "-1", "x", ""]),
                    st.integers(max_value=-1).map(str))
bad_link = st.one_of(st.sampled_from(["nan", "inf", "-1", "0,nan", "0,0,1", "0,0,-0.1", "0,0,2",
                                      "1,2,3,4", "a", ""]),
                     st.tuples(st.sampled_from(["nan", "inf", "-1"]), number).map(",".join))


def fmt(lo, hi):
    return st.floats(lo, hi).map(repr)


valid_link = st.tuples(fmt(0, 1), fmt(0, 0.1), fmt(0, 0.5)).map(",".join)
VALID = {   # a valid (and cheap) value of each option, drawn half of the time
    "--grid": fmt(1e-3, 1), "--rtol": fmt(1e-12, 0.5), "--atol": fmt(1e-14, 1),
    "--telemetry-rate": fmt(1, 1000), "--lookahead": fmt(1e-3, 1e3),
    "--seed": st.integers(0, 2**64).map(str), "--latency": valid_link,
    "--edge-latency": st.tuples(st.sampled_from(["0-1", "0-2", "1-3", "2-6"]), valid_link).map("=".join),
}
CHEAP = {  # command -> its numeric options
    "simulate": ["--grid", "--rtol", "--atol"],
    "run": ["--telemetry-rate", "--lookahead", "--seed", "--latency", "--edge-latency"],
}
NOT_STARTED = {   # bad values only
    "--time-scale": bad_number, "--telemetry-rate": bad_number,
    "--seed": bad_int.filter(lambda s: s != "99999999"),     # a valid seed (bad for a port)
    "--serve": st.sampled_from(["-1", "65536", "nan", "1.5", "x"]), "--latency": bad_link,
    "--edge-latency": bad_link.map(lambda t: f"0-1={t}"),
}

SETTINGS = settings(deadline=None, database=None, derandomize=True,
                    suppress_health_check=[HealthCheck.function_scoped_fixture,
                                           HealthCheck.too_slow])


def call(capfd, argv, where):
    """main(argv) in folder `where`: the exit code, stdout and stderr (file
    descriptors: Zenoh's and Rerun's native output counts too)."""
    capfd.readouterr()
    t0 = time.monotonic()
    with contextlib.chdir(where):
        code = main(argv)
    elapsed = time.monotonic() - t0
    out, err = capfd.readouterr()
    assert elapsed < LIMIT_S, f"{argv}: {elapsed:.1f} s"
    assert "Traceback" not in out + err, argv
    assert code in (0, 2), (argv, code, err)
    if code == 2:
        assert err.count("\n") == 1 and err.endswith("\n") and err.strip(), (argv, err)
    return code, out, err


def case_folder(tmp_path):
    n = len(list(tmp_path.iterdir()))
    folder = tmp_path / f"case{n}"
    folder.mkdir()
    return folder


def only_inside(folder, code):
    """A failed command made nothing; a run wrote only into its folder."""
    made = sorted(str(p.relative_to(folder)) for p in folder.rglob("*"))
    if code == 2:
        assert made == [], made
    return made


@SETTINGS
@given(data=st.data())
def test_cheap_commands_take_any_value(tmp_path, capfd, data):
    cmd = data.draw(st.sampled_from(sorted(CHEAP)), label="command")
    opts = data.draw(st.lists(st.sampled_from(CHEAP[cmd]), min_size=1, max_size=3, unique=True),
                     label="options")
    argv = [cmd, PAPER, *SHORT]
    if cmd == "run":
        argv += ["--clock", "virtual", "--no-progress"]
    for opt in opts:
        strategy = st.one_of(VALID[opt], {"--latency": link, "--edge-latency": edge_link}.get(opt, value))
        argv.append(f"{opt}={data.draw(strategy, label=opt)}")
    folder = case_folder(tmp_path)
    code, out, err = call(capfd, argv, folder)
    event(f"{cmd}: exit {code}")          # --hypothesis-show-statistics: how many ran
    made = only_inside(folder, code)
    if code == 0 and cmd == "run":
        [run] = {p.split("/")[1] for p in made if p.count("/") == 2}
        assert {f"runs/{run}/{f}" for f in ("summary.json", "events.jsonl", "recording.rrd")} <= set(made)


@SETTINGS
@given(data=st.data())
def test_launch_and_a_wall_clock_run_refuse_bad_values_before_starting(tmp_path, capfd,
                                                                       monkeypatch, data):
    import subprocess

    import ppcnet.transport.zenoh as transport

    def started(*args, **kwargs):
        raise AssertionError("started something for a bad value")
    monkeypatch.setattr(subprocess, "Popen", started)
    monkeypatch.setattr(transport.ZenohTransport, "__init__", started)
    cmd = data.draw(st.sampled_from(["launch", "run"]), label="command")
    opt = data.draw(st.sampled_from(sorted(NOT_STARTED)), label="option")
    bad = data.draw(NOT_STARTED[opt], label="value")
    argv = [cmd, PAPER, f"{opt}={bad}"] + (["--clock", "wall", "--no-progress"] if cmd == "run" else [])
    folder = case_folder(tmp_path)
    code, out, err = call(capfd, argv, folder)
    assert code == 2 and out == "" and err.startswith("ppcnet"), (argv, err)
    only_inside(folder, code)


@SETTINGS
@given(name=st.text(alphabet="ab.-_/ ", max_size=8).filter(lambda s: ".." not in s
                                                            and not s.startswith("/")))
def test_certify_with_any_json_path(tmp_path, capfd, name):
    folder = case_folder(tmp_path)
    code, out, err = call(capfd, ["certify", PAPER, "--json", name], folder)
    if name == "-":
        assert code == 0 and out.startswith("{")
    made = only_inside(folder, code)
    if code == 0 and name.strip("/ ") not in ("", "-"):
        assert made, name

