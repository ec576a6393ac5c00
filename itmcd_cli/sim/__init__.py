"""Simulated domains for the experiments (DESIGN §7): block sorting (paper §V-A), pouring (§V-B) and
planar pushing by operators of different styles (:mod:`itmcd_cli.sim.reach`, domain ``push``).

Each domain module offers ``simulate(...)`` -> :class:`Episode` and ``generate(..., n, seed)`` ->
list of episodes; :mod:`itmcd_cli.sim.recording` writes them as ROS 2 MCAP or CSV recordings with
the ingest mapping that reads them back.
"""

from . import blocksort, pour, reach
from .recording import Episode, mapping, write_csv, write_dataset, write_mapping, write_mcap

DOMAINS = {"blocksort": blocksort, "pour": pour, "push": reach}

__all__ = [
    "DOMAINS",
    "Episode",
    "blocksort",
    "mapping",
    "pour",
    "reach",
    "write_csv",
    "write_dataset",
    "write_mapping",
    "write_mcap",
]
