"""The ASP encodings, one concern per ``.lp`` file; ``path(name)`` finds one after install."""

from importlib.resources import files
from pathlib import Path


def path(name: str) -> Path:
    """Return the installed path of the encoding ``name`` (e.g. ``"domain.lp"``)."""
    return Path(str(files(__package__).joinpath(name)))
