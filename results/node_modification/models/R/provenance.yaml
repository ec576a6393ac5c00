tool: itmcd
version: 0.1.0
command: 'itmcd --seed 0 --out results --hyper {"ridge": 0.01, "min_phase": 1.0, "anomaly_margin": 50} --penalty refit --criterion mixed --jobs 2'
model: R
model_provenance:
  tool: itmcd
  version: 0.1.0
  command: 'itmcd --seed 0 --out results --hyper {"ridge": 0.01, "min_phase": 1.0, "anomaly_margin": 50} --penalty refit --criterion mixed --jobs 2'
  inputs:
  - path: results/work/seed0/demos/pool_right
    sha256: 1c7f817cab9ec633d9f5feda3018b4677cc6fd71600661ed232e2c465977b770
  - path: results/work/seed0/tasks/node_modification/R.yaml
    sha256: 41c94f2b8b2c3b560b3a6a9076c6c3b85d439badb682c7e4d81df865b06fc63c
  seed: 0
  method: user
