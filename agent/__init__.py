"""The reasoning side: ASP facts, the clingo wrapper, the mission planner and the agent loop.

Knows nothing of sockets or processes; the emulator's nodes call into it.
"""
