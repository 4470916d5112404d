"""``mpcsmc compare``: not built yet (see the issue tracker)."""
