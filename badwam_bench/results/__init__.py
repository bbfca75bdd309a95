"""Results: the SQLite store, the metrics over it, and the tables and figures made from it."""
