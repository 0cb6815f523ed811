"""One module per CLI verb: `NAME`, `HELP`, `add_parser(sub)`, `run(args) -> int`."""
