"""A network-aware ASP agent testbed for UAV teams (Balduccini, Regli, Nguyen), emulated."""

__version__ = "0.1.0"
