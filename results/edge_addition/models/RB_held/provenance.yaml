tool: itmcd
version: 0.1.0
command: 'itmcd --seed 0 --out results --hyper {"ridge": 0.01, "min_phase": 1.0, "anomaly_margin": 50} --penalty refit --criterion mixed --jobs 2'
model: RB_held
model_provenance:
  tool: itmcd
  version: 0.1.0
  command: 'itmcd --seed 0 --out results --hyper {"ridge": 0.01, "min_phase": 1.0, "anomaly_margin": 50} --penalty refit --criterion mixed --jobs 2'
  inputs:
  - path: results/work/seed0/demos/pool_red_blueheld
    sha256: d348488cc87ba5e7ff5f03a4791e39620a0e1cfd95569a1b87753c3d0812bcd4
  - path: results/work/seed0/tasks/edge_addition/RB_held.yaml
    sha256: bd8eaca2dc321cc1f1b34ea3c400a73c5598b19f5a07983dd6530092b1e05967
  seed: 0
  method: user
