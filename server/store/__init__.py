"""I/O: the session's durable log (SQLite) and the journal that commits each handled frame and
resumes a restarted server from it."""
