"""Distributed RL formation control on Pioneer P3-DX robots: the application (configs, run loop, safety, telemetry, CLI)."""
