format: itmcd.mapping/1
clock: {rate_hz: 10.0, time: header, max_gap_s: 0.5}
state:
- {name: e_x, path: /blocksort/state.e_x}
- {name: e_y, path: /blocksort/state.e_y}
- {name: b_x, path: /blocksort/state.b_x}
- {name: b_y, path: /blocksort/state.b_y}
- {name: r, path: /blocksort/state.r}
- {name: g, path: /blocksort/state.g}
- {name: b, path: /blocksort/state.b}
- {name: d_red, path: /blocksort/state.d_red}
- {name: d_green, path: /blocksort/state.d_green}
- {name: d_blue, path: /blocksort/state.d_blue}
- {name: d_block, path: /blocksort/state.d_block}
action:
- {name: de_x, path: /blocksort/action.de_x}
- {name: de_y, path: /blocksort/action.de_y}
- {name: k, path: /blocksort/action.k, interpolate: hold}
labels: {path: /task/step.data}
