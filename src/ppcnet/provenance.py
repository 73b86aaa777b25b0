"""Where a run's results came from: the summaries' "provenance" (the ppcnet
version, the command line, the scenario file, its overrides, the seed and
link model) and the resolved scenario, as a mapping and as the run folder's
scenario.yaml (scenario.from_dict reads either back into an equal Scenario), and the
event log's first record (event_log_header: what ppcnet replay rebuilds a run from)."""

from __future__ import annotations

import re
from pathlib import Path

from .scenario import Scenario


def resolved_scenario(sc: Scenario) -> dict:
    """The scenario as it ran, every default applied and every override in:
    a mapping that scenario.from_dict validates back into an equal Scenario
    (the leader's bounds and rate only where the file gave them; else they
    are estimated again, to the same values)."""
    lead = sc.leader
    leader: dict = {"trajectory": lead.text, "threshold": sc.leader_threshold}
    if not lead.bounds_estimated:
        leader["bounds"] = [lead.z_min, lead.z_max]
    if not lead.rate_estimated:
        leader["max_rate"] = lead.max_rate
    return {"name": sc.name, "horizon": sc.horizon, "leader": leader,
            "followers": [{"id": f.id, "z0": f.z0, "rho0": f.rho0, "rho_inf": f.rho_inf,
                           "decay": f.decay, "gain": f.gain, "theta": f.theta,
                           "threshold": f.threshold} for f in sc.followers],
            "edges": [{"from": q, "to": i, "weight": w} for q, i, w in sc.graph.edges]}


#: the only text a resolved scenario holds (its name, the leader's trajectory) that
#: scenario_yaml hands to libyaml's emitter: printable ASCII
_ASCII = re.compile(r"[ -~]*")


def scenario_yaml(sc: Scenario) -> str:
    """resolved_scenario as YAML (floats by repr: they round-trip). Written by
    libyaml's emitter (4x faster on a 1000-follower scenario: 0.13 s against
    0.49 s) when the strings are printable ASCII, where it gives PyYAML's
    text (tests/unit/test_provenance_yaml.py); by PyYAML's otherwise."""
    import yaml
    raw = resolved_scenario(sc)
    fast = yaml.__with_libyaml__ and all(_ASCII.fullmatch(x) for x in (raw["name"],
                                                                        sc.leader.text))
    text = yaml.dump(raw, Dumper=yaml.CSafeDumper if fast else yaml.SafeDumper, sort_keys=False,
                     default_flow_style=None, width=100)
    return (f"# the scenario as it ran (ppcnet resolved it from {sc.source}: defaults and "
            "overrides applied)\n" + text)


#: the environment variable by which the launcher hands its command line to its processes
LAUNCH_COMMAND = "PPCNET_LAUNCH_COMMAND"


def provenance(sc: Scenario, overrides, link: dict, mode: str, command: str | None = None) -> dict:
    """The summary's "provenance": what it takes to run it again (the ppcnet
    version, the command line, the scenario file, its overrides, the seed and
    link model, and the resolved scenario). ``link``: Injected.summary().
    In a process that ``ppcnet launch`` (or ``run --workers``) started, the
    command is the launcher's (LAUNCH_COMMAND in the environment), and the
    process's own is ``process_command``."""
    import os

    from . import COMMAND, __version__
    own = command if command is not None else COMMAND.get()
    launched = os.environ.get(LAUNCH_COMMAND)
    return {"ppcnet": __version__, "command": launched or own,
            **({"process_command": own} if launched else {}),
            "mode": mode, "scenario_file": str(sc.source), "overrides": list(overrides),
            "seed": link.get("seed", 0), "link": link, "scenario": resolved_scenario(sc)}


def event_log_header(sc: Scenario, overrides, injected, telemetry_rate: float, mode: str) -> dict:
    """The event log's first record: what ``ppcnet replay`` needs to rebuild
    the run's scenario and network (the scenario file's text as it was read
    now, its overrides, the injected link model and seed)."""
    from . import __version__
    try:
        text = Path(sc.source).read_text()
    except (OSError, UnicodeDecodeError):
        text = None
    return {"type": "header", "ppcnet": __version__, "mode": mode, "scenario_file": str(sc.source),
            "scenario_yaml": text, "overrides": list(overrides), "injected": injected.summary(),
            "telemetry_rate": telemetry_rate}
