"""pihr's server side, by layer. Sans-I/O (no sockets, files, clocks or threads of their own):
``engine`` (scene in, decision out), ``session`` (the state machine), ``sync`` (the protocol
around the session: a frame in, frames out and a journal record). I/O at the edge: ``net`` (the
sockets), ``store`` (the session log). Offline: ``scenes`` (scene files and generators),
``study`` (the simulator, exports, reports) and ``cli`` (one module per command)."""
