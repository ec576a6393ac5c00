format: itmcd.model/1
name: chain3
state_names: [x, y]
action_names: [vx, vy]
features:
  mean: [0.5, 0.5]
  scale: [0.5, 0.5]
nodes:
- id: 0
  name: right
  init: [3.0, 0.0, 0.0]
  term: [-15.0, 15.0, 0.0]
  dynamics:
    A: [[1.0, 0.0], [0.0, 1.0]]
    B: [[1.0, 0.0], [0.0, 1.0]]
    Sigma: [[2.5e-05, 0.0], [0.0, 2.5e-05]]
  policy:
    K: [[0.0, 0.0], [0.0, 0.0]]
    k: [0.05, 0.0]
    Sigma: [[0.0001, 0.0], [0.0, 0.0001]]
- id: 1
  name: up
  init: [-15.0, 15.0, 0.0]
  term: [-15.0, 0.0, 15.0]
  dynamics:
    A: [[1.0, 0.0], [0.0, 1.0]]
    B: [[2.0, 0.0], [0.0, 2.0]]
    Sigma: [[2.5e-05, 0.0], [0.0, 2.5e-05]]
  policy:
    K: [[0.0, 0.0], [0.0, 0.0]]
    k: [0.0, 0.05]
    Sigma: [[0.0001, 0.0], [0.0, 0.0001]]
- id: 2
  name: left
  init: [-15.0, 0.0, 15.0]
  term: [-15.0, -15.0, 0.0]
  dynamics:
    A: [[1.0, 0.0], [0.0, 1.0]]
    B: [[0.5, 0.0], [0.0, 0.5]]
    Sigma: [[2.5e-05, 0.0], [0.0, 2.5e-05]]
  policy:
    K: [[0.0, 0.0], [0.0, 0.0]]
    k: [-0.1, 0.0]
    Sigma: [[0.0001, 0.0], [0.0, 0.0001]]
edges: [[0, 1], [1, 2]]
start: [0]
trained_on: []
hyper:
  offset: false
provenance:
  tool: itmcd
  script: data/make_example.py
  seed: 20180521
