"""The scenario and the world's rules: pure data and functions, no I/O, no processes.

``topology`` loads and validates a scenario file; ``geometry`` is the waypoint lattice;
``links`` decides who hears whom; ``faults`` applies a scenario's events; ``camera`` makes
the picture a UAV takes of a target. The agents (``agent/``) depend on this layer only.
"""
