"""The application layer: the whole stack run as a mission (launcher, supervisor, report), the
benches of whole missions and the paper's table. ``cli/`` parses arguments and calls it."""
