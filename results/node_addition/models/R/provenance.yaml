tool: itmcd
version: 0.1.0
command: 'itmcd --seed 0 --out results --hyper {"ridge": 0.01, "min_phase": 1.0, "anomaly_margin": 50} --penalty refit --criterion mixed --jobs 2'
model: R
model_provenance:
  tool: itmcd
  version: 0.1.0
  command: 'itmcd --seed 0 --out results --hyper {"ridge": 0.01, "min_phase": 1.0, "anomaly_margin": 50} --penalty refit --criterion mixed --jobs 2'
  inputs:
  - path: results/work/seed0/demos/pool_rgb
    sha256: b42c5e81f207c642fbc99f9dcb1dc511cf5031b2296a2d5ba3cae246f270ea3e
  - path: results/work/seed0/tasks/node_addition/R.yaml
    sha256: 41c94f2b8b2c3b560b3a6a9076c6c3b85d439badb682c7e4d81df865b06fc63c
  seed: 0
  method: user
