tool: itmcd
version: 0.1.0
command: 'itmcd --seed 0 --out results --hyper {"ridge": 0.01, "min_phase": 1.0, "anomaly_margin": 50} --penalty refit --criterion mixed --jobs 2'
model: RGB
model_provenance:
  tool: itmcd
  version: 0.1.0
  command: 'itmcd --seed 0 --out results --hyper {"ridge": 0.01, "min_phase": 1.0, "anomaly_margin": 50} --penalty refit --criterion mixed --jobs 2'
  inputs:
  - path: results/work/seed0/demos/pool_rgb
    sha256: b42c5e81f207c642fbc99f9dcb1dc511cf5031b2296a2d5ba3cae246f270ea3e
  - path: results/work/seed0/tasks/node_addition/RGB.yaml
    sha256: 24f7b3e469c4a7ea00c0c4bbba4306e595c0b21b1bf78debe46893280250bba0
  seed: 0
  method: user
