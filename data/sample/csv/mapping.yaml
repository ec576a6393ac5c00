format: itmcd.mapping/1
clock: {rate_hz: 10.0, time: header, max_gap_s: 0.5}
state:
- {name: e_x, path: e_x}
- {name: e_y, path: e_y}
- {name: b_x, path: b_x}
- {name: b_y, path: b_y}
- {name: r, path: r}
- {name: g, path: g}
- {name: b, path: b}
- {name: d_red, path: d_red}
- {name: d_green, path: d_green}
- {name: d_blue, path: d_blue}
- {name: d_block, path: d_block}
action:
- {name: de_x, path: de_x}
- {name: de_y, path: de_y}
- {name: k, path: k, interpolate: hold}
labels: {path: label}
