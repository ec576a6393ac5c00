"""itmcd: Incremental Task Modification via Corrective Demonstrations."""

__version__ = "0.1.0"
