format: itmcd.simdata/1
domain: blocksort
source_format: csv
rate_hz: 10.0
state_names: [e_x, e_y, b_x, b_y, r, g, b, d_red, d_green, d_blue, d_block]
action_names: [de_x, de_y, k]
episodes:
- id: red_000
  file: red_000.csv
  scenario: red
  seed: 2018
  index: 0
  steps: 167
  step_names: [grasp, sort_red, return]
  meta:
    domain: blocksort
    scenario: red
    colour: red
    region: null
    held: false
    rate_hz: 10.0
    units: {length: m, time: s, colour: 'rgb in [0, 1]'}
    block_start: [0.9143729658320644, 0.3429965123766103]
    block_end: [0.20920413715429642, 0.5844481883067839]
    bin: red
    duration_s: 16.6
    id: red_000
    seed: 2018
    index: 0
