"""prosim: promptable closed-loop traffic simulation (ProSim, CoRL 2024)."""

__version__ = "0.1.0"
