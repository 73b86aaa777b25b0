import pytest

from ppcnet.certificate import certify
from ppcnet.monitor import Monitor
from ppcnet.keys import Keys
from ppcnet.runtime.agent import build_agents
from ppcnet.runtime.virtual import run_virtual
from ppcnet.transport.latency import LatencyModel, LinkModel


def virtual_run(sc, link=LinkModel(), seed=0, injections=(), period=0.01):
    agents = build_agents(sc, LatencyModel(link, seed=seed), period, lookahead=0.02,
                          telemetry_wake_every=0)
    monitor = Monitor(sc, certify(sc), period)
    stats = run_virtual(agents, Keys("test"), monitor, injections=list(injections))
    in_flight = {q: a.in_flight() for q, a in agents.items()}
    for q, a in agents.items():                  # as runtime.run.execute does
        monitor.add_faults(q, a.faults())
    return agents, monitor, monitor.summary("virtual", stats["wall_time"], in_flight=in_flight)


@pytest.fixture(scope="session")
def paper_virtual(paper):
    return virtual_run(paper)
