format: itmcd.fsa/1
name: RG
nodes:
- id: 0
  name: grasp
  parents: [START]
  children: [sort_red, sort_green]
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
  name: return
  parents: [sort_red, sort_green]
  children: []
  eta: 2
edges: [[grasp, sort_red], [grasp, sort_green], [sort_red, return], [sort_green, return]]
start: [grasp]
k: 1072
