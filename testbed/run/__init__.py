"""Orchestration: one mission (``harness``, ``stepper``, ``mission``) and many (``batch``).

``registry`` records what a run creates so that ``testbed clean`` removes exactly that;
``rundir`` names and creates run directories.
"""
