"""The JSON Schemas (draft 2020-12) of itmcd's file formats; shipped inside the package as ``itmcd_cli.schemas``."""
