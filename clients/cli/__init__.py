"""The clients' own ``pihr`` commands (``track``, ``calibrate``), registered as ``pihr.commands``
entry points; the ``pihr`` entry finds them there, so no server module imports a client."""
