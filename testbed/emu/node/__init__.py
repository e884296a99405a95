"""A radio node process (home, relay or UAV): ``python -m testbed.emu.node --control-fd N``."""
