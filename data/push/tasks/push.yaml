format: itmcd.task/1
steps:
- name: reach
  labels: [reach]
- name: push
  labels: [push]
- name: retract
  labels: [retract]
edges: [[reach, push], [push, retract]]
start: [reach]
