"""Publishing, the run side of the board: an entry's protocol as a cascade, submissions from a store, verification."""
