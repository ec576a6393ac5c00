format: itmcd.demoset/1
state_names: [x, y]
action_names: [vx, vy]
rate_hz: 10.0
demos:
- id: chain_000
  file: chain_000.npz
  steps: 55
  source:
    sampled: example_chain
- id: chain_001
  file: chain_001.npz
  steps: 65
  source:
    sampled: example_chain
- id: chain_002
  file: chain_002.npz
  steps: 58
  source:
    sampled: example_chain
- id: chain_003
  file: chain_003.npz
  steps: 58
  source:
    sampled: example_chain
provenance:
  script: data/make_example.py
  seed: 20180521
