"""``ppcnet launch`` (the monitor and one process per node on 127.0.0.1),
``ppcnet router`` and ``ppcnet start``.

Topology (``ppcnet launch``): the launcher opens a Zenoh session in router
mode on ``tcp/127.0.0.1:<free port>``; the monitor and every agent are
clients of it (clients are routed by a router; peers would need gossip).
The launcher writes per-run credentials and an access-control list
(security.write_secure_configs, as ``ppcnet secure`` does) into a private
temporary folder, deleted at the end: a session without credentials cannot
connect, and each participant may publish only on its own keys; a read-only
``watcher`` credential is printed for observers. Across hosts the same works
with ``ppcnet router`` (or any zenohd) and ``--connect tcp/HOST:PORT`` or
``ppcnet secure``'s files, and ``ppcnet start`` as the start barrier's owner.

The launcher claims the run's folder and files before anything starts,
waits for every liveliness token (Presence), announces the start
(StartBarrier), and ends with the monitor; SIGINT/SIGTERM stop everyone
(``ctl/stop``, then SIGTERM, then SIGKILL).
"""

from __future__ import annotations

import os
import shutil
import signal
import subprocess
import sys
import tempfile
import threading
import time
from pathlib import Path

from .. import COMMAND
from ..keys import Keys
from ..network_measure import budget_text
from ..options import LaunchOptions
from ..provenance import LAUNCH_COMMAND
from ..scenario import Scenario
from ..security import write_secure_configs
from ..transport.zenoh import make_config
from .outputs import Outputs, RunError, free_port, run_outputs, serve_port
from .session import ProcessError, Presence, StartBarrier, open_transport, session_config


def launch_main(opts: LaunchOptions) -> int:
    sc = opts.scenario
    # checked here, before anything starts, as the monitor would (its error would come late)
    try:
        outputs = run_outputs(sc.name, opts.run, opts.outputs.out_dir, opts.outputs.files)
        if opts.outputs.trace:       # the monitor writes it; checked here, before anything starts
            Outputs((opts.outputs.trace,)).check()
        if opts.outputs.serve:       # 0 is left to the monitor to choose
            serve_port(opts.outputs.serve)
    except RunError as exc:
        raise ProcessError(str(exc)) from None
    port = free_port()
    endpoint = f"tcp/127.0.0.1:{port}"
    try:
        # the folder (a new runs/<run> unless --out) and the monitor's files, claimed here;
        # the monitor is handed all three paths
        json_path, log_path, rrd_path, *_ = outputs.make()     # (and scenario.yaml: the monitor's)
    except RunError as exc:
        raise ProcessError(str(exc)) from None
    run = opts.run or outputs.name
    out = outputs.out_dir
    monitor_outputs = ["--json", json_path, "--log", log_path, "--rrd", rrd_path,
                       *(["--trace", opts.outputs.trace] if opts.outputs.trace else [])]
    # per-run credentials and access control (as `ppcnet secure` writes them), in a
    # private folder (mode 0700) that lives as long as the launcher
    secret = Path(tempfile.mkdtemp(prefix="ppcnet-launch-"))
    groups = process_groups([0, *sc.graph.ids], opts.agents_per_process, opts.agent_processes)
    who = "ppcnet launch" if opts.agent_processes is None else "ppcnet run"
    try:
        creds = write_secure_configs(sc, run, secret, "127.0.0.1", port,
                                     groups={g: nodes for g, nodes in groups.items() if len(nodes) > 1})
        router = open_transport(make_config(None, None, str(creds["router"]), mode="router"))
    except BaseException:
        shutil.rmtree(secret, ignore_errors=True)
        outputs.discard()
        raise
    base = [sys.executable, "-m", "ppcnet"]
    common = [opts.scenario_path, *sum((["--set", o] for o in opts.overrides), []),
              "--run-name", run]
    # what every agent injects (and the monitor reports), as flags that parse to the same
    child_args = ["--telemetry-rate", repr(opts.telemetry_rate), *opts.injected.to_argv()]
    verdict_args = ([] if opts.budget is None else ["--budget", budget_text(opts.budget)]) + \
        (["--strict"] if opts.strict else [])

    def creds_of(who: str) -> list[str]:
        return ["--zenoh-config", str(creds[who])]
    procs: dict[str, subprocess.Popen] = {}
    # the summary's provenance names the command the user typed, not the monitor's
    env = {**os.environ, LAUNCH_COMMAND: COMMAND.get() or ""}
    stop_requested = threading.Event()          # SIGINT or SIGTERM
    old = {s: signal.signal(s, lambda signum, frame: stop_requested.set())
           for s in (signal.SIGINT, signal.SIGTERM)}
    presence = Presence(router.session, run)
    present = presence.present
    barrier = StartBarrier(router.session, run)
    code = 2                        # until the monitor says otherwise: a launch that failed
    try:
        procs["monitor"] = subprocess.Popen(
            [*base, "monitor", *common, *creds_of("monitor"), "--out", str(out), *child_args, *verdict_args,
             *monitor_outputs,
             *(["--serve", str(opts.outputs.serve)] if opts.outputs.serve is not None else [])],
            start_new_session=True, env=env)
        for g, nodes in groups.items():
            procs[g] = subprocess.Popen([*base, "agent", *common, *creds_of(g),
                                         "--node", ",".join(map(str, nodes)), *child_args],
                                        stdout=subprocess.DEVNULL, start_new_session=True)
        # every node declares its own liveliness token, whichever process it is in
        want = {"monitor", *map(str, [0, *sc.graph.ids])}
        deadline = time.monotonic() + opts.alive_timeout
        while not want <= present:
            if stop_requested.is_set():
                break
            dead = [_name(k, groups) for k, p in procs.items() if p.poll() is not None]
            if dead:
                raise ProcessError(f"{', '.join(dead)} exited before the start (exit codes "
                                   f"{[p.returncode for p in procs.values() if p.poll() is not None]})")
            if time.monotonic() > deadline:
                raise ProcessError(f"not alive after {opts.alive_timeout:g} s: "
                                   f"{', '.join(sorted(want - present))}")
            time.sleep(0.01)
        if not stop_requested.is_set():
            start = barrier.announce(opts.time_scale)
            pids = " ".join(f"{_name(k, groups)}={p.pid}" for k, p in procs.items())
            print(f"{who}: run '{run}' via router {endpoint}; started at UNIX time "
                  f"{start['epoch_unix']:.3f}, time scale {opts.time_scale:g}; pids {pids}",
                  flush=True)
            print(f"{who}: to watch from another process: --zenoh-config "
                  f"{creds['watcher']} (read-only, deleted at the end of the run)", flush=True)
        monitor = procs["monitor"]
        while monitor.poll() is None:
            if stop_requested.is_set():
                _stop_all(router, run, procs)
                break
            time.sleep(0.02)
        code = monitor.wait()
        # agents finish at the horizon; give stragglers a moment, then stop them
        deadline = time.monotonic() + 2.0
        while any(p.poll() is None for p in procs.values()) and time.monotonic() < deadline:
            time.sleep(0.02)
        _stop_all(router, run, procs)
        return 130 if stop_requested.is_set() and code == 0 else code
    finally:
        _stop_all(router, run, procs)
        barrier.close()
        presence.close()
        router.close()
        shutil.rmtree(secret, ignore_errors=True)
        for s, h in old.items():
            signal.signal(s, h)
        if code == 2:
            outputs.discard()       # the monitor wrote no summary: no run to keep


def _name(proc: str, groups: dict[str, list[int]]) -> str:
    """How a process is named in messages: ``monitor``, a node id, or its nodes."""
    nodes = groups.get(proc)
    if nodes is None:
        return proc
    if len(nodes) > 2 and nodes == list(range(nodes[0], nodes[-1] + 1)):
        return f"{nodes[0]}-{nodes[-1]}"
    return ",".join(map(str, nodes))


def process_groups(nodes: list[int], per_process: int = 1,
                   processes: int | None = None) -> dict[str, list[int]]:
    """The launcher's agent processes: ``nodes`` in order, ``per_process`` to
    a process (launch --agents-per-process) or, with ``processes`` (run
    --workers), split into that many processes (at most one per node) whose
    sizes differ by at most one. A process of one node is ``agent<q>`` (as
    before), one of several ``group<k>``."""
    if processes is not None:
        k = min(processes, len(nodes))
        size, extra = divmod(len(nodes), k)
        bounds = [i * size + min(i, extra) for i in range(k + 1)]
        chunks = [nodes[bounds[i]:bounds[i + 1]] for i in range(k)]
    else:
        chunks = [nodes[k:k + per_process] for k in range(0, len(nodes), per_process)]
    return {(f"agent{c[0]}" if len(c) == 1 else f"group{k}"): c for k, c in enumerate(chunks)}


def _stop_all(router, run: str, procs: dict, timeout: float = 1.2) -> None:
    """Ask everyone to stop (ctl/stop and SIGTERM), then SIGKILL after timeout."""
    alive_procs = [p for p in procs.values() if p.poll() is None]
    if not alive_procs:
        return
    try:
        router.put(Keys(run).ctl("stop"), b"{}")
    except Exception:  # noqa: BLE001 - the router may be closing
        pass
    for p in alive_procs:
        try:
            os.kill(p.pid, signal.SIGTERM)
        except ProcessLookupError:
            pass
    deadline = time.monotonic() + timeout
    for p in alive_procs:
        try:
            p.wait(max(0.0, deadline - time.monotonic()))
        except subprocess.TimeoutExpired:
            p.kill()
            p.wait()


def router_main(listen: list[str], zenoh_config: str | None) -> int:
    transport = open_transport(session_config(None, listen, zenoh_config, mode="router"))
    print(f"ppcnet router: listening on {', '.join(listen)}", flush=True)
    stop = threading.Event()
    for s in (signal.SIGINT, signal.SIGTERM):
        signal.signal(s, lambda signum, frame: stop.set())
    try:
        while not stop.wait(0.1):
            pass
    finally:
        transport.close()
    return 0


def start_main(sc: Scenario, run: str, connect: list[str] | None, zenoh_config: str | None,
               time_scale: float, alive_timeout: float) -> int:
    """``ppcnet start``: wait for the monitor and every node of ``sc`` to be
    alive in run ``run``, then publish the start barrier (as the launcher
    does, for fleets started by hand or on several hosts)."""
    transport = open_transport(session_config(connect, None, zenoh_config))
    presence = Presence(transport.session, run)
    barrier = StartBarrier(transport.session, run)
    want = {"monitor", *map(str, [0, *sc.graph.ids])}
    try:
        deadline = time.monotonic() + alive_timeout
        while not want <= presence.present:
            if time.monotonic() > deadline:
                raise ProcessError(f"not alive after {alive_timeout:g} s in run '{run}': "
                                   f"{', '.join(sorted(want - presence.present))}")
            time.sleep(0.01)
        start = barrier.announce(time_scale)
        # answer late askers until the epoch (a process whose subscription missed the
        # publication asks again every FETCH_RETRY s); a process that had the
        # publication may not ask at all, so `answered` cannot tell when all have it
        while time.time() < start["epoch_unix"]:
            time.sleep(0.01)
        print(f"ppcnet start: run '{run}' started at UNIX time {start['epoch_unix']:.3f}, "
              f"time scale {time_scale:g}", flush=True)
        return 0
    finally:
        barrier.close()
        presence.close()
        transport.close()
