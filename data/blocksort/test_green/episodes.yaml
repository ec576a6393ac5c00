format: itmcd.simdata/1
domain: blocksort
source_format: mcap
rate_hz: 10.0
state_names: [e_x, e_y, b_x, b_y, r, g, b, d_red, d_green, d_blue, d_block]
action_names: [de_x, de_y, k]
episodes:
- id: test_green
  file: test_green.mcap
  scenario: green
  seed: 2030
  index: 0
  steps: 134
  step_names: [grasp, sort_green, return]
  meta:
    domain: blocksort
    scenario: green
    colour: green
    region: null
    held: false
    rate_hz: 10.0
    units: {length: m, time: s, colour: 'rgb in [0, 1]'}
    block_start: [0.5551891322834767, 0.2787283876113697]
    block_end: [0.49780938130147356, 0.5959187484642495]
    bin: green
    duration_s: 13.3
    id: test_green
    seed: 2030
    index: 0
