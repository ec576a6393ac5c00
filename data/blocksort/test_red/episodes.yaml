format: itmcd.simdata/1
domain: blocksort
source_format: mcap
rate_hz: 10.0
state_names: [e_x, e_y, b_x, b_y, r, g, b, d_red, d_green, d_blue, d_block]
action_names: [de_x, de_y, k]
episodes:
- id: test_red
  file: test_red.mcap
  scenario: red
  seed: 2029
  index: 0
  steps: 132
  step_names: [grasp, sort_red, return]
  meta:
    domain: blocksort
    scenario: red
    colour: red
    region: null
    held: false
    rate_hz: 10.0
    units: {length: m, time: s, colour: 'rgb in [0, 1]'}
    block_start: [0.6226356701752012, 0.2945515625830884]
    block_end: [0.19346627536563635, 0.5935952885671102]
    bin: red
    duration_s: 13.100000000000001
    id: test_red
    seed: 2029
    index: 0
