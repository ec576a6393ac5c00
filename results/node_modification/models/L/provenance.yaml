tool: itmcd
version: 0.1.0
command: 'itmcd --seed 0 --out results --hyper {"ridge": 0.01, "min_phase": 1.0, "anomaly_margin": 50} --penalty refit --criterion aic --jobs 2'
model: L
model_provenance:
  tool: itmcd
  version: 0.1.0
  command: 'itmcd --seed 0 --out results --hyper {"ridge": 0.01, "min_phase": 1.0, "anomaly_margin": 50} --penalty refit --criterion aic --jobs 2'
  inputs:
  - path: results/work/seed0/demos/pool_left
    sha256: 8dbfb13420c3150b774c0adf88ca5299baf894070a5a4a063669c5c1fbc67bb4
  - path: results/work/seed0/tasks/node_modification/L.yaml
    sha256: 41c94f2b8b2c3b560b3a6a9076c6c3b85d439badb682c7e4d81df865b06fc63c
  seed: 0
  method: user
