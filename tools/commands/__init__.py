"""One module per CLI verb: `NAME`, `HELP`, `add_parser(sub) -> ArgumentParser`, `run(args) -> int`."""
