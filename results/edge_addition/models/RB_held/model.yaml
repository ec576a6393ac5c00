format: itmcd.fsa/1
name: RB_held
nodes:
- id: 0
  name: grasp
  parents: [START]
  children: [sort_red]
  eta: 2
- id: 1
  name: sort_red
  parents: [grasp]
  children: [return]
  eta: 2
- id: 2
  name: sort_blue
  parents: [START]
  children: [return]
  eta: 2
- id: 3
  name: return
  parents: [sort_red, sort_blue]
  children: []
  eta: 2
edges: [[grasp, sort_red], [sort_red, return], [sort_blue, return]]
start: [grasp, sort_blue]
k: 1072
