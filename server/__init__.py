"""pihr server side: the engine (``server.retargeting``), the session state machine, the
simulator and the CLI."""
