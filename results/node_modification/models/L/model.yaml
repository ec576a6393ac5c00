format: itmcd.fsa/1
name: L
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
  name: return
  parents: [sort_red]
  children: []
  eta: 1
edges: [[grasp, sort_red], [sort_red, return]]
start: [grasp]
k: 780
