"""A run's outputs: where they go, checked before anything starts, made
once every check has passed, removed again when the run fails.

``Outputs`` is the file logic of any command (summary, event log,
recording, trace: checked, claimed exclusively, discarded on failure);
``RunOutputs`` is what ``run`` and ``monitor`` share around it: the ``--serve``
port, the event log (LineWriter), the Rerun sink and the live viewer line, the
Monitor writing to them (the sink reads its grid), and the summary file.

This module is longer than 400 lines: the outputs' checks, creation and
removal stay in one place, with the run's writers they guard."""

from __future__ import annotations

import os
import socket
import sys
import time
from pathlib import Path

from ..certificate import Certificate
from ..options import OutputOptions
from ..provenance import provenance, scenario_yaml
from ..report import json_text
from ..scenario import Scenario


class RunError(RuntimeError):
    """A run that cannot start: one line, exit 2."""


def free_port() -> int:
    with socket.socket(socket.AF_INET, socket.SOCK_STREAM) as s:
        s.bind(("127.0.0.1", 0))
        return s.getsockname()[1]


def check_port(port: int) -> None:
    with socket.socket(socket.AF_INET, socket.SOCK_STREAM) as s:
        try:
            s.bind(("127.0.0.1", port))
        except OSError:
            raise RunError(f"--serve {port}: port already in use on 127.0.0.1") from None


OUTPUT_FILES = ("summary.json", "events.jsonl", "recording.rrd")


def default_run_name(scenario_name: str) -> str:
    """<scenario>-<timestamp>-<4 hex digits>: two runs of one scenario started
    in the same second get different names (and folders, and key scopes)."""
    import secrets           # (here: it loads hashlib and OpenSSL, which simulate never needs)
    return f"{scenario_name}-{time.strftime('%Y%m%d-%H%M%S')}-{secrets.token_hex(2)}"


class Outputs:
    """The output files of one command.

    ``check()`` makes sure each can be written without creating anything;
    ``make()``, called once every other check has passed, creates the run's
    folder and claims the files that default into it (created exclusively:
    an earlier run's outputs are refused, never overwritten); ``discard()``
    removes what ``make()`` and the command made (never a file or folder that
    existed before ``check()``), for a command that fails before its results
    exist. A file named explicitly (--json, --log, --rrd, --trace) is
    overwritten, as asked.

    With ``name`` (a generated run name, see default_run_name) and no
    ``out_dir``, the folder is runs/<name>, created with
    mkdir(exist_ok=False); on a collision the name is drawn again.
    """

    def __init__(self, explicit: tuple[str | None, ...], out_dir: Path | None = None,
                 defaults: tuple[str, ...] = (), name: str | None = None,
                 new_name=None):
        self.explicit = explicit
        self.fixed_dir = out_dir
        self.defaults = defaults
        self.name = name
        self._new_name = new_name       # draws another name on a collision (generated names)
        self._existed: dict[str, bool] = {}
        self._made_dirs: list[Path] = []
        self._made_files: list[str] = []

    @property
    def out_dir(self) -> Path | None:
        if self.fixed_dir is not None:
            return self.fixed_dir
        return None if self.name is None else Path("runs") / self.name

    @property
    def paths(self) -> tuple[str | None, ...]:
        """Each output: the explicit path, else its default file in out_dir."""
        out = self.out_dir
        return tuple(p if p is not None or out is None else str(out / d)
                     for p, d in zip(self.explicit, self.defaults + (None,) * len(self.explicit)))

    def _claimed(self) -> list[str]:
        return [p for p, e in zip(self.paths, self.explicit) if e is None and p is not None]

    def check(self) -> "Outputs":
        """RunError (one line naming the path) for an output that cannot be
        written or that would overwrite an earlier run's; creates nothing."""
        claimed = set(self._claimed())
        redraw = self._new_name is not None and self.fixed_dir is None
        files = [os.path.realpath(p) for p in self.paths if p not in (None, "-")]
        for p in self.paths:
            if p in (None, "-"):
                continue
            if files.count(os.path.realpath(p)) > 1:       # one would overwrite the other
                raise RunError(f"{p}: named for two outputs; each needs a file of its own")
            self._existed[p] = os.path.lexists(p)
            if p in claimed and self._existed[p] and redraw:
                continue            # a generated name that is taken: make() draws another
            if p in claimed and self._existed[p]:
                raise _taken(p)
            _check_writable(p)
        return self

    def make(self) -> tuple[str | None, ...]:
        """Create the folder(s) and claim the default files; the paths."""
        if self._new_name is not None and self.fixed_dir is None:
            while True:                 # runs/<name>, new: another name if taken meanwhile
                try:
                    self._mkdirs(self.out_dir, exclusive=True)
                    break
                except _Collision:
                    self.name = self._new_name()
        for folder in dict.fromkeys(Path(p).parent for p in self.paths if p not in (None, "-")):
            self._mkdirs(folder, exclusive=False)
        for p in self._claimed():
            try:
                with open(p, "x"):
                    pass
            except FileExistsError:
                self.discard()
                raise _taken(p) from None
            except OSError as exc:
                self.discard()
                raise RunError(f"{p}: cannot write: {exc.strerror or exc}") from None
            self._made_files.append(p)
        return self.paths

    def _mkdirs(self, folder: Path, exclusive: bool) -> None:
        """Make ``folder`` and its missing parents, remembering which were
        made here; exclusive: _Collision if ``folder`` exists already."""
        missing = []
        d = folder
        while str(d) not in ("", ".") and not d.exists():
            missing.append(d)
            d = d.parent
        if exclusive and not missing:
            raise _Collision()
        for d in reversed(missing):
            try:
                d.mkdir()
            except FileExistsError:
                if exclusive and d == folder:
                    raise _Collision() from None
                continue            # made meanwhile by someone else: not ours
            except OSError as exc:
                self.discard()
                raise RunError(f"{folder}: cannot create: {exc.strerror or exc}") from None
            self._made_dirs.append(d)

    def discard(self) -> None:
        """Remove what this command made: the files that did not exist at
        check() and the folders make() created (when empty)."""
        for p in self.paths:
            if p in (None, "-") or self._existed.get(p, True) and p not in self._made_files:
                continue
            try:
                os.remove(p)
            except OSError:
                pass
        for d in reversed(self._made_dirs):
            try:
                d.rmdir()
            except OSError:
                pass
        self._made_dirs.clear()
        self._made_files.clear()


class _Collision(Exception):
    pass


def _taken(p: str) -> RunError:
    """The error for a default output file that an earlier run left."""
    return RunError(f"{os.path.dirname(p) or '.'}: already holds a run's outputs "
                    f"({os.path.basename(p)}); choose another --out or --run-name")


def _check_writable(p: str) -> None:
    """RunError unless ``p`` can be created or overwritten (its nearest
    existing ancestor a writable folder); nothing is created."""
    if os.path.isdir(p):
        raise RunError(f"{p}: cannot write: is a folder")
    d = os.path.dirname(os.path.abspath(p))
    while not os.path.lexists(d):
        d = os.path.dirname(d)
    if not os.path.isdir(d):
        raise RunError(f"{p}: cannot write: {_shown(p, d)} is not a folder")
    if d != os.path.dirname(os.path.abspath(p)):     # its folder is still to be made
        if not os.access(d, os.W_OK | os.X_OK):
            raise RunError(f"{p}: cannot write: Permission denied")
        return
    try:                      # its folder exists: try it (a new file is removed again)
        existed = os.path.lexists(p)
        with open(p, "a"):
            pass
        if not existed:
            os.remove(p)
    except OSError as exc:
        raise RunError(f"{p}: cannot write: {exc.strerror or exc}") from None


def _shown(p: str, ancestor: str) -> str:
    """``ancestor`` (absolute) as a prefix of ``p`` as the user wrote it."""
    rel = p
    while rel and os.path.abspath(rel) != ancestor:
        rel = os.path.dirname(rel)
    return rel or ancestor


def serve_port(port: int | None) -> int | None:
    """--serve: None (no live server), 0 (a free port, chosen here) or a port
    that must be free on 127.0.0.1 (RunError otherwise)."""
    if port == 0:
        return free_port()
    if port is not None:
        check_port(port)
    return port


def run_outputs(scenario_name: str, run_name: str | None, out_dir: Path | None,
                explicit: tuple[str | None, str | None, str | None]) -> Outputs:
    """The summary, event log and recording of a run (explicit paths, else
    OUTPUT_FILES in out_dir, default runs/<run name>) and, when the run has a
    folder (one of them defaults into it), the resolved scenario there,
    scenario.yaml: checked (RunError) but not made yet: see Outputs."""
    folder = any(p is None for p in explicit)
    defaults = OUTPUT_FILES + (("scenario.yaml",) if folder else ())
    explicit = tuple(explicit) + ((None,) if folder else ())
    if run_name is None:
        def draw() -> str:
            return default_run_name(scenario_name)
        outputs = Outputs(explicit, out_dir, defaults, name=draw(), new_name=draw)
    else:
        outputs = Outputs(explicit, out_dir, defaults, name=run_name)
    return outputs.check()


#: how an emulation's recording is named in the viewer, by the event log's mode
_RECORDING_NAMES = {"virtual": "virtual clock", "wall": "wall clock", "processes": "processes"}


class RunOutputs:
    """The outputs of ``run`` and ``monitor``, in three steps: construction
    checks them and the --serve port (RunError, nothing created); ``open()``
    makes the folder and files, opens the event log and the Rerun sink
    (prints the live viewer line) and returns the Monitor that writes to
    them; ``finish(summary)`` closes them and writes the summary. On a failure
    in between, ``close()`` and ``discard()`` leave nothing behind."""

    def __init__(self, scenario: Scenario, cert: Certificate, run_name: str | None,
                 options: OutputOptions, telemetry_rate: float):
        self.sc, self.cert, self.options, self.telemetry_rate = scenario, cert, options, telemetry_rate
        self._run_name = run_name
        self.files = run_outputs(scenario.name, run_name, options.out_dir, options.files)
        # --trace: an explicit file only, checked now, made with the others
        self.trace = Outputs((options.trace,)).check() if options.trace else None
        self.serve_port = serve_port(options.serve)
        self.paths: tuple[str | None, ...] = (None, None, None)
        self.log = self.sink = self.monitor = None
        self.header: dict | None = None
        self.scenario_path: str | None = None

    @property
    def run_name(self) -> str:
        """The run's name: as given, else the folder's (known once opened)."""
        return self._run_name or self.files.name

    def open(self, header: dict | None = None) -> Monitor:  # noqa: F821 (imported below: simulate needs none)
        """``header``: the event log's first record (event_log_header)."""
        from ..event_log import LineWriter
        from ..monitor import Monitor
        from ..viewer import RerunSink
        self.header = header
        try:
            made = self.files.make()
            if self.trace is not None:
                self.trace.make()
            self.paths = json_path, log_path, rrd_path = made[:3]
            self.scenario_path = made[3] if len(made) > 3 else None
            try:
                self.log = LineWriter(log_path)
            except OSError as exc:
                raise RunError(f"{log_path}: cannot write: {exc.strerror or exc}") from None
            if header is not None:
                self.log.write(header)
            try:
                self.sink = RerunSink(self.sc, self.cert, rrd=rrd_path, serve_port=self.serve_port,
                                      spawn=self.options.spawn, recording_id=self.run_name,
                                      telemetry_rate=self.telemetry_rate,
                                      mode=_RECORDING_NAMES.get((header or {}).get("mode")))
            except (RuntimeError, ValueError) as exc:
                raise RunError(str(exc)) from None
            self.monitor = Monitor(self.sc, self.cert, 1.0 / self.telemetry_rate, sink=self.sink,
                                   log=self.log)      # (inside: a failure leaves nothing behind)
        except BaseException:
            self.close()
            self.discard()
            raise
        if self.sink.url:
            print(f"live viewer: rerun --connect {self.sink.url}", flush=True)
        return self.monitor

    def record_network(self, summary: dict) -> None:
        """Give the recording the network-aware certificate the summary was
        audited against (before close())."""
        if self.sink is not None and self.monitor.network is not None and "network" in summary:
            self.sink.network(self.monitor.network, summary["network"]["source"])

    def close(self) -> None:
        if self.sink is not None:
            self.sink.close()
        if self.log is not None:
            self.log.close()
        self.sink = self.log = None

    def discard(self) -> None:
        self.files.discard()
        if self.trace is not None:
            self.trace.discard()

    def finish(self, summary: dict) -> dict:
        """Close the log and the sink, write ``summary`` with its provenance
        (to stdout for ``--json -``) and, beside a summary.json, the resolved
        scenario as scenario.yaml; the summary with ``_paths`` added."""
        self.close()
        json_path, log_path, rrd_path = self.paths
        trace_path = self.options.trace
        if trace_path:            # first: a trace that cannot be written leaves no run behind
            from ..plot import save_run_trace
            try:
                save_run_trace(trace_path, self.monitor, summary.get("mode", "emulation"))
            except OSError as exc:
                self.discard()
                raise RunError(f"{trace_path}: cannot write: {exc.strerror or exc}") from None
        h = self.header or {}
        summary["provenance"] = provenance(self.sc, h.get("overrides", ()), h.get("injected", {}),
                                           h.get("mode", "unknown"))
        text = json_text(summary)
        scenario_path = self.scenario_path
        if json_path == "-":
            sys.stdout.write(text)
        else:
            Path(json_path).write_text(text)
            if scenario_path is None and os.path.basename(json_path) == "summary.json":
                # launch's monitor: the launcher made the folder and claimed the file (empty)
                beside = os.path.join(os.path.dirname(json_path), "scenario.yaml")
                if os.path.isfile(beside) and os.path.getsize(beside) == 0:
                    scenario_path = beside
        if scenario_path is not None:
            Path(scenario_path).write_text(scenario_yaml(self.sc))
        summary["_paths"] = {"summary": json_path, "events": log_path, "rrd": rrd_path,
                             "scenario": scenario_path, "trace": trace_path}
        return summary


class MemoryOutputs:
    """RunOutputs' steps for a run kept in memory (the Python API without
    ``out=``): no folder, no file, no viewer; the Monitor alone."""

    paths: tuple[str | None, ...] = (None, None, None)
    sink = log = None

    def __init__(self, scenario: Scenario, cert: Certificate, run_name: str | None,
                 telemetry_rate: float):
        self.sc, self.cert, self.telemetry_rate = scenario, cert, telemetry_rate
        self.run_name = run_name or default_run_name(scenario.name)
        self.header: dict | None = None
        self.monitor: Monitor | None = None  # noqa: F821 (imported where used)

    def open(self, header: dict | None = None) -> Monitor:  # noqa: F821
        from ..monitor import Monitor
        self.header, self.monitor = header, Monitor(self.sc, self.cert, 1.0 / self.telemetry_rate)
        return self.monitor

    def record_network(self, summary: dict) -> None:
        pass

    def close(self) -> None:
        pass

    def discard(self) -> None:
        pass

    def finish(self, summary: dict) -> dict:
        h = self.header or {}
        summary["provenance"] = provenance(self.sc, h.get("overrides", ()), h.get("injected", {}),
                                           h.get("mode", "unknown"))
        summary["_paths"] = {}
        return summary
