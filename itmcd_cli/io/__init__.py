"""Files at the edges: YAML and JSON-Schema validation, demo-set folders, model files, exported views, plots."""
