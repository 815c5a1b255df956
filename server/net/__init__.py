"""I/O: the socket edge. A FastAPI app served by uvicorn moves text between the sockets and the
SyncManager, commits the journal record and sends; it decides nothing itself."""
