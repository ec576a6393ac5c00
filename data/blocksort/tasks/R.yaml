format: itmcd.task/1
steps:
- name: grasp
  labels: [grasp]
- name: sort_red
  labels: [sort_red]
- name: return
  labels: [return]
edges: [[grasp, sort_red], [sort_red, return]]
start: [grasp]
