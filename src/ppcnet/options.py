"""The options of a run, frozen: built once (by the CLI from its arguments,
checked as they are parsed, cli/args.py; or by a caller) and never changed
afterwards.

Groups shared by several commands, each with one meaning everywhere:

* ``Injected``: the link model every receiving agent injects (delay,
  jitter, loss, per edge) and its seed; ``to_argv`` gives it back as the
  command-line flags that parse to the same object (``launch`` hands it to
  its children this way: floats by ``repr``, which round-trips);
* ``ZenohOptions``: where a session connects and listens, or its config file;
* ``OutputOptions``: the run's folder, its three files and the live viewer.

The commands' own options (``RunOptions``, ``AgentOptions``,
``MonitorOptions``, ``LaunchOptions``) are made of these.
"""

from __future__ import annotations

from dataclasses import dataclass, field
from pathlib import Path

from .scenario import Scenario
from .transport.latency import LatencyModel, LinkModel

Edge = tuple[int, int]


def link_text(model: LinkModel) -> str:
    """A LinkModel as --latency text (exact: repr round-trips floats)."""
    return f"{model.delay!r},{model.jitter!r},{model.loss!r}"


@dataclass(frozen=True)
class Injected:
    """The injected network: ``link`` on every edge but those of
    ``edge_links`` ((from, to), model), drawn from streams seeded by ``seed``."""

    link: LinkModel = field(default_factory=LinkModel)
    edge_links: tuple[tuple[Edge, LinkModel], ...] = ()
    seed: int = 0

    @classmethod
    def of(cls, link: LinkModel | None = None, edge_links: dict | None = None,
           seed: int = 0) -> Injected:
        return cls(link or LinkModel(), tuple(sorted((edge_links or {}).items())), seed)

    @property
    def edges(self) -> dict[Edge, LinkModel]:
        return dict(self.edge_links)

    def latency_model(self) -> LatencyModel:
        return LatencyModel(self.link, self.edges, seed=self.seed)

    def summary(self) -> dict:
        """The summary's "injected": the global link model, the seed and, when
        there are any, the per-edge models as "from->to": [delay, jitter, loss]."""
        link = self.link
        out = {"delay": link.delay, "jitter": link.jitter, "loss": link.loss, "seed": self.seed}
        if self.edge_links:
            out["edges"] = {f"{q}->{i}": [m.delay, m.jitter, m.loss]
                            for (q, i), m in self.edge_links}
        return out

    def to_argv(self) -> list[str]:
        argv = ["--seed", str(self.seed)]
        if not self.link.is_zero:
            argv += ["--latency", link_text(self.link)]
        for (q, i), model in self.edge_links:
            argv += ["--edge-latency", f"{q}-{i}={link_text(model)}"]
        return argv


@dataclass(frozen=True)
class ZenohOptions:
    """--connect, --listen (None: the default for the command) and --zenoh-config."""

    connect: tuple[str, ...] | None = None
    listen: tuple[str, ...] | None = None
    config: str | None = None


@dataclass(frozen=True)
class OutputOptions:
    """The run's folder (None: a new runs/<run name>), its summary, event log
    and recording (None: the default file in the folder), --serve PORT (0:
    any free port) and --spawn."""

    out_dir: Path | None = None
    json: str | None = None
    log: str | None = None
    rrd: str | None = None
    serve: int | None = None
    spawn: bool = False
    trace: str | None = None        # the monitor's grid as .npz (simulate --trace's arrays), if asked

    @property
    def files(self) -> tuple[str | None, str | None, str | None]:
        return (self.json, self.log, self.rrd)


@dataclass(frozen=True)
class RunOptions:
    """``ppcnet run``: every agent and the monitor in one process."""

    scenario: Scenario
    clock: str = "wall"                 # "wall" or "virtual"
    time_scale: float = 1.0
    injected: Injected = field(default_factory=Injected)
    telemetry_rate: float = 100.0       # per simulated second
    outputs: OutputOptions = field(default_factory=OutputOptions)
    run_name: str | None = None
    zenoh: ZenohOptions = field(default_factory=ZenohOptions)
    progress: bool = True
    lookahead: float | None = None      # simulated seconds of look-ahead integration
    injections: tuple = ()              # virtual clock only: (t, key, payload)
    budget: object = None               # NetworkBudget of the network-aware verdict (None: measured)
    overrides: tuple[str, ...] = ()     # the --set items the scenario was loaded with (event log)


@dataclass(frozen=True)
class AgentOptions:
    """``ppcnet agent``: one node (or a group of nodes) as its own process."""

    scenario: Scenario
    nodes: tuple[int, ...]
    run: str
    zenoh: ZenohOptions = field(default_factory=ZenohOptions)
    injected: Injected = field(default_factory=Injected)
    telemetry_rate: float = 100.0
    start_timeout: float = 30.0
    rejoin: bool = False


@dataclass(frozen=True)
class MonitorOptions:
    """``ppcnet monitor``: the monitor as its own process."""

    scenario: Scenario
    run: str
    outputs: OutputOptions = field(default_factory=OutputOptions)
    zenoh: ZenohOptions = field(default_factory=ZenohOptions)
    injected: Injected = field(default_factory=Injected)   # what the agents inject (reported)
    telemetry_rate: float = 100.0
    start_timeout: float = 60.0
    grace: float = 2.0          # wall seconds past the horizon to wait for lost nodes
    budget: object = None       # NetworkBudget of the network-aware verdict (None: measured)
    overrides: tuple[str, ...] = ()     # the --set items the scenario was loaded with (event log)


@dataclass(frozen=True)
class LaunchOptions:
    """``ppcnet launch``: the monitor and one process per node."""

    scenario_path: str
    overrides: tuple[str, ...]
    scenario: Scenario
    time_scale: float = 1.0
    run: str | None = None
    outputs: OutputOptions = field(default_factory=OutputOptions)
    injected: Injected = field(default_factory=Injected)
    telemetry_rate: float = 100.0
    alive_timeout: float = 30.0
    budget: object = None       # handed to the monitor (--budget), None: the measured network
    strict: bool = False        # handed to the monitor (--strict)
    agents_per_process: int = 1  # nodes hosted by each agent process
    agent_processes: int | None = None  # run --workers K: the nodes split into K processes instead
