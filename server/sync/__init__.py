"""Sans-I/O: the protocol around the pure session (the paper's SyncManager).

A frame in (its connection and the server's clock with it); the frames to send and the journal
record out. The limits it enforces and the live view's picture of the session are here too: all
pure, so every case of bad input runs without a socket.
"""
