"""``mpcsmc report``: not built yet (see the issue tracker)."""
