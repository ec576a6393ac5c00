format: itmcd.simdata/1
domain: blocksort
source_format: mcap
rate_hz: 10.0
state_names: [e_x, e_y, b_x, b_y, r, g, b, d_red, d_green, d_blue, d_block]
action_names: [de_x, de_y, k]
episodes:
- id: test_blue
  file: test_blue.mcap
  scenario: blue
  seed: 2031
  index: 0
  steps: 168
  step_names: [grasp, sort_blue, return]
  meta:
    domain: blocksort
    scenario: blue
    colour: blue
    region: null
    held: false
    rate_hz: 10.0
    units: {length: m, time: s, colour: 'rgb in [0, 1]'}
    block_start: [0.3100444451778534, 0.32788062249894695]
    block_end: [0.8121289037149952, 0.6144145433141697]
    bin: blue
    duration_s: 16.7
    id: test_blue
    seed: 2031
    index: 0
