"""Transports, one interface (``put(key, payload)``, ``subscribe(key,
callback(key, payload, t_received))``): real Zenoh (zenoh.py) and the
in-process bus of the virtual clock (memory.py); the injected latency model
(latency.py) is applied on the receiving side over either."""

#: the liveliness lease (ms) of the run's process sessions (runtime/session.py)
#: and of the configs security.py writes: how soon a stopped process is noticed
LEASE_MS = 1000
