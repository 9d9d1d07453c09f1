"""Mission layer: executive, CLI, configuration, recording and the hardware abstraction."""

__version__ = "0.1.0"
