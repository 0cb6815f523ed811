"""`wheelleg log` implementation: one module per sub-verb, all reading through `reader`."""
