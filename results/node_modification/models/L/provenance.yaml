tool: itmcd
version: 0.1.0
command: 'itmcd --seed 0 --out results --hyper {"ridge": 0.01, "min_phase": 1.0, "anomaly_margin": 50} --penalty refit --criterion mixed --jobs 2'
model: L
model_provenance:
  tool: itmcd
  version: 0.1.0
  command: 'itmcd --seed 0 --out results --hyper {"ridge": 0.01, "min_phase": 1.0, "anomaly_margin": 50} --penalty refit --criterion mixed --jobs 2'
  inputs:
  - path: results/work/seed0/demos/pool_left
    sha256: 715ab0d9df03b89e56ab406756eb2962be5bee8979ac6ad193e7ca2bb76ff861
  - path: results/work/seed0/tasks/node_modification/L.yaml
    sha256: 41c94f2b8b2c3b560b3a6a9076c6c3b85d439badb682c7e4d81df865b06fc63c
  seed: 0
  method: user
