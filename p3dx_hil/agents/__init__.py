"""One laptop per robot: the agent protocol (what one agent tells the others, and when) and the transports
that carry it (in-process for one laptop and the tests, Zenoh between laptops)."""
