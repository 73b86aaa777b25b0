"""Transports: real Zenoh (zenoh.py) and in-process memory (memory.py), with
the injected latency model (latency.py) applied on the receiving side."""
