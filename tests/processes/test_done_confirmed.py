"""An agent process confirms that its done messages reached the monitor
before its liveliness tokens go (agent_process.reached_monitor)."""

import threading


from ppcnet.keys import Keys
from ppcnet.runtime.agent_process import reached_monitor
from ppcnet.runtime.outputs import free_port
from ppcnet.transport.zenoh import ZenohTransport, make_config


def _pair():
    port = free_port()
    monitor = ZenohTransport(make_config(listen=[f"tcp/127.0.0.1:{port}"]))
    agent = ZenohTransport(make_config(listen=[], connect=[f"tcp/127.0.0.1:{port}"]))
    return monitor, agent


def test_the_done_messages_are_at_the_monitor_once_it_answers():
    keys = Keys("dc")
    monitor, agent = _pair()
    got = []
    all_in = threading.Event()

    def on_done(sample):
        got.append(sample.payload.to_bytes())
        if len(got) == 200:
            all_in.set()
    sub = monitor.session.declare_subscriber(keys.ctl("done/*"), on_done)
    answered = []

    def on_query(query):
        answered.append(len(got))
        query.reply_err(b"no telemetry for that node yet")    # an error answers too
        query.drop()
    queryable = monitor.session.declare_queryable(keys.state("*"), on_query)
    try:
        # wait (with a deadline) until the agent's session sees the monitor's subscriber
        pub = agent.session.declare_publisher(keys.ctl("done/1"))
        assert _until(lambda: pub.matching_status.matching, 10)
        for k in range(200):
            agent.put(keys.ctl(f"done/{k % 7}"), b"%d" % k)
        assert reached_monitor(agent, keys, 1, timeout=10.0) is True
        assert answered
        assert all_in.wait(10)
    finally:
        queryable.undeclare()
        sub.undeclare()
        agent.close()
        monitor.close()


def test_without_a_monitor_it_says_so():
    keys = Keys("dc2")
    monitor, agent = _pair()        # nobody declares the state queryable
    try:
        assert reached_monitor(agent, keys, 1, timeout=0.3) is False
    finally:
        agent.close()
        monitor.close()


def test_a_monitor_that_does_not_answer_is_not_a_confirmation():
    # Zenoh ends a get that nobody answers with its own "Timeout" error reply
    import time
    keys = Keys("dc3")
    monitor, agent = _pair()
    silent = []
    queryable = monitor.session.declare_queryable(keys.state("*"), silent.append)  # never replies
    try:
        assert _until(lambda: _queryable_seen(agent, keys), 10)
        t0 = time.monotonic()
        assert reached_monitor(agent, keys, 1, timeout=0.3) is False
        assert time.monotonic() - t0 >= 0.25          # it waited for its timeout
    finally:
        for q in silent:
            q.drop()
        queryable.undeclare()
        agent.close()
        monitor.close()


def _queryable_seen(agent, keys):
    # a get with a short timeout reaches the queryable (which keeps it unanswered)
    return any(True for _ in agent.session.get(keys.state("0") + "?probe", timeout=0.05))


def _until(cond, deadline_s):
    import time
    end = time.monotonic() + deadline_s
    while time.monotonic() < end:
        if cond():
            return True
        time.sleep(0.01)
    return False
