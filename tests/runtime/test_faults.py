"""The monitor's FaultBook: a vanished token is a fault in the summary and on
the sink alike, only when its node did not finish, whatever the order in
which the DELETE and the node's done message arrive."""

from ppcnet.runtime.faults import LOSS_SETTLE, FaultBook

HORIZON = 30.0


class Sink:
    def __init__(self):
        self.rows = []

    def fault(self, node, t_sim, what):
        self.rows.append((node, t_sim, what))


class Timers:
    """schedule(delay, fn, *args) that fires only when told."""

    def __init__(self):
        self.due = []

    def __call__(self, delay, fn, *args):
        timer = _Timer(delay, fn, args)
        self.due.append(timer)
        return timer

    def fire(self):
        for t in self.due:
            if not t.cancelled:
                t.fn(*t.args)
        self.due = []


class _Timer:
    def __init__(self, delay, fn, args):
        self.delay, self.fn, self.args, self.cancelled = delay, fn, args, False

    def cancel(self):
        self.cancelled = True


def book():
    sink, timers, done = Sink(), Timers(), {}
    return FaultBook(sink, HORIZON, done, timers), sink, timers, done


def as_logged(b):
    return [(f["node"], f["t_sim"], "lost liveliness" if f["kind"] == "lost" else "rejoined")
            for f in b.faults]


def test_a_token_deleted_after_the_done_message_is_no_fault():
    b, sink, timers, done = book()
    done[3] = {"complete": True}
    b.done(3)
    b.token_lost(3, 30.2, 0.0, 1.0)
    timers.fire()
    b.finish()
    assert b.faults == [] and sink.rows == [] and b.lost == set()


def test_a_token_deleted_before_the_done_message_is_no_fault():
    # at the end of a clean run: the DELETE overtakes the done message
    b, sink, timers, done = book()
    b.token_lost(3, 30.2, 0.0, 1.0)
    assert timers.due == []                 # at the horizon: open until done or the end
    done[3] = {"complete": True}
    b.done(3)
    b.finish()
    assert b.faults == [] and sink.rows == []
    # ... and before the horizon (a stopped node: done with complete false)
    b, sink, timers, done = book()
    b.token_lost(4, 12.0, 0.0, 1.0)
    assert [t.delay for t in timers.due] == [LOSS_SETTLE]
    done[4] = {"complete": False}
    b.done(4)
    timers.fire()
    b.finish()
    assert b.faults == [] and sink.rows == []


def test_a_killed_node_is_one_fault_in_the_summary_and_on_the_sink():
    b, sink, timers, done = book()
    b.token_lost(3, 10.1, 0.002, 5.0)
    assert sink.rows == []                  # not yet known
    timers.fire()                           # LOSS_SETTLE later, no done message
    assert sink.rows == [(3, 10.1, "lost liveliness")] == as_logged(b)
    assert b.faults[0]["detected_at_unix"] == 5.0 and b.faults[0]["detected_after_s"] == 0.002
    b.finish()
    assert sink.rows == as_logged(b) and len(sink.rows) == 1


def test_a_loss_at_the_horizon_without_a_done_message_is_a_fault_at_the_end():
    b, sink, timers, done = book()
    b.token_lost(5, 30.0, 0.0, 1.0)
    timers.fire()
    assert sink.rows == []
    b.finish()
    assert sink.rows == [(5, 30.0, "lost liveliness")] == as_logged(b)


def test_a_rejoin_records_the_loss_then_the_rejoin():
    b, sink, timers, done = book()
    b.token_lost(3, 10.1, 0.0, 1.0)
    b.token_back(3, 10.15, 1.2)             # back even before the settle time
    timers.fire()
    b.token_back(3, 11.0, 1.5)              # a second PUT: nothing new
    b.finish()
    assert sink.rows == [(3, 10.1, "lost liveliness"), (3, 10.15, "rejoined")] == as_logged(b)
    assert b.lost == set()
