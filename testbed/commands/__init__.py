"""One module per ``testbed`` sub-command; each exposes ``add_arguments(parser)`` and ``run(args) -> int``."""
