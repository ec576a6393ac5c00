tool: itmcd
version: 0.1.0
command: 'itmcd --seed 0 --out results --hyper {"ridge": 0.01, "min_phase": 1.0, "anomaly_margin": 50} --penalty refit --criterion mixed --jobs 2'
model: RG
model_provenance:
  tool: itmcd
  version: 0.1.0
  command: 'itmcd --seed 0 --out results --hyper {"ridge": 0.01, "min_phase": 1.0, "anomaly_margin": 50} --penalty refit --criterion mixed --jobs 2'
  inputs:
  - path: results/work/seed0/demos/pool_rgb
    sha256: b42c5e81f207c642fbc99f9dcb1dc511cf5031b2296a2d5ba3cae246f270ea3e
  - path: results/work/seed0/tasks/node_addition/RG.yaml
    sha256: 4b57bc3e9d8fb81e14f145c49ce3a2ad1e13a9223dd866d0c1627a0e274a823f
  seed: 0
  method: user
