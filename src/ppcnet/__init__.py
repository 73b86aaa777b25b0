"""ppcnet: prescribed-performance leader-following consensus with event-based
broadcasting, simulated exactly, certified, and emulated over Eclipse Zenoh."""

__version__ = "0.1.0"
