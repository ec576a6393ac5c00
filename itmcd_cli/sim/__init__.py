"""Simulated domains for the experiments (DESIGN §7): block sorting (paper §V-A) and pouring (§V-B).

Each domain module offers ``simulate(...)`` -> :class:`Episode` and ``generate(..., n, seed)`` ->
list of episodes; :mod:`itmcd_cli.sim.recording` writes them as ROS 2 MCAP or CSV recordings with
the ingest mapping that reads them back.
"""

from . import blocksort, pour
from .recording import Episode, mapping, write_csv, write_dataset, write_mapping, write_mcap

DOMAINS = {"blocksort": blocksort, "pour": pour}

__all__ = [
    "DOMAINS",
    "Episode",
    "blocksort",
    "mapping",
    "pour",
    "write_csv",
    "write_dataset",
    "write_mapping",
    "write_mcap",
]
