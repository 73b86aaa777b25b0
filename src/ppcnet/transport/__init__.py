"""Transports: real Zenoh (zenoh.py) and the injected latency model
(latency.py), applied on the receiving side. The virtual clock's in-process
bus is ``runtime.virtual.MemoryBus``."""
