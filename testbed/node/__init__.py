"""A radio node process (home, relay or UAV): ``python -m testbed.node --control-fd N``."""
