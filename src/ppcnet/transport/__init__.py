"""Transports, one interface (``put(key, payload)``, ``subscribe(key,
callback(key, payload, t_received))``): real Zenoh (zenoh.py) and the
in-process bus of the virtual clock (memory.py); the injected latency model
(latency.py) is applied on the receiving side over either."""
