format: itmcd.fsa/1
name: RGB
nodes:
- id: 0
  name: grasp
  parents: [START]
  children: [sort_red, sort_green, sort_blue]
  eta: 2
- id: 1
  name: sort_red
  parents: [grasp]
  children: [return]
  eta: 2
- id: 2
  name: sort_green
  parents: [grasp]
  children: [return]
  eta: 2
- id: 3
  name: sort_blue
  parents: [grasp]
  children: [return]
  eta: 2
- id: 4
  name: return
  parents: [sort_red, sort_green, sort_blue]
  children: []
  eta: 3
edges: [[grasp, sort_red], [grasp, sort_green], [grasp, sort_blue], [sort_red, return], [sort_green, return], [sort_blue, return]]
start: [grasp]
k: 1364
