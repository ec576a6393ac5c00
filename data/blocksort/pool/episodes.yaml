format: itmcd.simdata/1
domain: blocksort
source_format: mcap
rate_hz: 10.0
state_names: [e_x, e_y, b_x, b_y, r, g, b, d_red, d_green, d_blue, d_block]
action_names: [de_x, de_y, k]
episodes:
- id: red_000
  file: red_000.mcap
  scenario: red
  seed: 2019
  index: 0
  steps: 127
  step_names: [grasp, sort_red, return]
  meta:
    domain: blocksort
    scenario: red
    colour: red
    region: null
    held: false
    rate_hz: 10.0
    units: {length: m, time: s, colour: 'rgb in [0, 1]'}
    block_start: [0.0959662215672206, 0.30581756078669486]
    block_end: [0.23126767205578777, 0.5805740961572581]
    bin: red
    duration_s: 12.600000000000001
    id: red_000
    seed: 2019
    index: 0
- id: red_001
  file: red_001.mcap
  scenario: red
  seed: 2019
  index: 1
  steps: 171
  step_names: [grasp, sort_red, return]
  meta:
    domain: blocksort
    scenario: red
    colour: red
    region: null
    held: false
    rate_hz: 10.0
    units: {length: m, time: s, colour: 'rgb in [0, 1]'}
    block_start: [0.8838747356243368, 0.41293480001144156]
    block_end: [0.2197997440057893, 0.6065281126459617]
    bin: red
    duration_s: 17.0
    id: red_001
    seed: 2019
    index: 1
- id: red_002
  file: red_002.mcap
  scenario: red
  seed: 2019
  index: 2
  steps: 168
  step_names: [grasp, sort_red, return]
  meta:
    domain: blocksort
    scenario: red
    colour: red
    region: null
    held: false
    rate_hz: 10.0
    units: {length: m, time: s, colour: 'rgb in [0, 1]'}
    block_start: [0.08571789211958139, 0.2404242660900516]
    block_end: [0.17997303547623925, 0.6102148604356685]
    bin: red
    duration_s: 16.7
    id: red_002
    seed: 2019
    index: 2
- id: red_003
  file: red_003.mcap
  scenario: red
  seed: 2019
  index: 3
  steps: 117
  step_names: [grasp, sort_red, return]
  meta:
    domain: blocksort
    scenario: red
    colour: red
    region: null
    held: false
    rate_hz: 10.0
    units: {length: m, time: s, colour: 'rgb in [0, 1]'}
    block_start: [0.20160341036858337, 0.4127176830438987]
    block_end: [0.18535897108379304, 0.6203581821580325]
    bin: red
    duration_s: 11.600000000000001
    id: red_003
    seed: 2019
    index: 3
- id: green_000
  file: green_000.mcap
  scenario: green
  seed: 2020
  index: 0
  steps: 128
  step_names: [grasp, sort_green, return]
  meta:
    domain: blocksort
    scenario: green
    colour: green
    region: null
    held: false
    rate_hz: 10.0
    units: {length: m, time: s, colour: 'rgb in [0, 1]'}
    block_start: [0.38207822168428673, 0.4199449139861585]
    block_end: [0.5346498840478705, 0.5911368342208129]
    bin: green
    duration_s: 12.700000000000001
    id: green_000
    seed: 2020
    index: 0
- id: green_001
  file: green_001.mcap
  scenario: green
  seed: 2020
  index: 1
  steps: 132
  step_names: [grasp, sort_green, return]
  meta:
    domain: blocksort
    scenario: green
    colour: green
    region: null
    held: false
    rate_hz: 10.0
    units: {length: m, time: s, colour: 'rgb in [0, 1]'}
    block_start: [0.37733087727729564, 0.2682774756559837]
    block_end: [0.5152424834846001, 0.5710683100257637]
    bin: green
    duration_s: 13.100000000000001
    id: green_001
    seed: 2020
    index: 1
- id: green_002
  file: green_002.mcap
  scenario: green
  seed: 2020
  index: 2
  steps: 133
  step_names: [grasp, sort_green, return]
  meta:
    domain: blocksort
    scenario: green
    colour: green
    region: null
    held: false
    rate_hz: 10.0
    units: {length: m, time: s, colour: 'rgb in [0, 1]'}
    block_start: [0.8604402073050501, 0.37446680239296914]
    block_end: [0.489396111358489, 0.5626768044994995]
    bin: green
    duration_s: 13.200000000000001
    id: green_002
    seed: 2020
    index: 2
- id: green_003
  file: green_003.mcap
  scenario: green
  seed: 2020
  index: 3
  steps: 144
  step_names: [grasp, sort_green, return]
  meta:
    domain: blocksort
    scenario: green
    colour: green
    region: null
    held: false
    rate_hz: 10.0
    units: {length: m, time: s, colour: 'rgb in [0, 1]'}
    block_start: [0.29478930499493156, 0.3371048789414064]
    block_end: [0.5166473192598254, 0.5792569646259849]
    bin: green
    duration_s: 14.3
    id: green_003
    seed: 2020
    index: 3
- id: blue_000
  file: blue_000.mcap
  scenario: blue
  seed: 2021
  index: 0
  steps: 117
  step_names: [grasp, sort_blue, return]
  meta:
    domain: blocksort
    scenario: blue
    colour: blue
    region: null
    held: false
    rate_hz: 10.0
    units: {length: m, time: s, colour: 'rgb in [0, 1]'}
    block_start: [0.5845562438249202, 0.33684556866254545]
    block_end: [0.7740699942683442, 0.5785098599622155]
    bin: blue
    duration_s: 11.600000000000001
    id: blue_000
    seed: 2021
    index: 0
- id: blue_001
  file: blue_001.mcap
  scenario: blue
  seed: 2021
  index: 1
  steps: 149
  step_names: [grasp, sort_blue, return]
  meta:
    domain: blocksort
    scenario: blue
    colour: blue
    region: null
    held: false
    rate_hz: 10.0
    units: {length: m, time: s, colour: 'rgb in [0, 1]'}
    block_start: [0.6259489121193131, 0.35912837004028764]
    block_end: [0.81401029805738, 0.5791319424259809]
    bin: blue
    duration_s: 14.8
    id: blue_001
    seed: 2021
    index: 1
- id: blue_002
  file: blue_002.mcap
  scenario: blue
  seed: 2021
  index: 2
  steps: 157
  step_names: [grasp, sort_blue, return]
  meta:
    domain: blocksort
    scenario: blue
    colour: blue
    region: null
    held: false
    rate_hz: 10.0
    units: {length: m, time: s, colour: 'rgb in [0, 1]'}
    block_start: [0.44848140995379393, 0.382996307062774]
    block_end: [0.8215585930837332, 0.5864308606341381]
    bin: blue
    duration_s: 15.600000000000001
    id: blue_002
    seed: 2021
    index: 2
- id: blue_003
  file: blue_003.mcap
  scenario: blue
  seed: 2021
  index: 3
  steps: 129
  step_names: [grasp, sort_blue, return]
  meta:
    domain: blocksort
    scenario: blue
    colour: blue
    region: null
    held: false
    rate_hz: 10.0
    units: {length: m, time: s, colour: 'rgb in [0, 1]'}
    block_start: [0.426338637943626, 0.2814865454383259]
    block_end: [0.7817463842972451, 0.5854094594747238]
    bin: blue
    duration_s: 12.8
    id: blue_003
    seed: 2021
    index: 3
