format: itmcd.task/1
steps:
- name: grasp
  labels: [grasp]
- name: sort_red
  labels: [sort_red]
- name: sort_green
  labels: [sort_green]
- name: return
  labels: [return]
edges: [[grasp, sort_red], [grasp, sort_green], [sort_red, return], [sort_green, return]]
start: [grasp]
