format: itmcd.task/1
steps:
- name: reach
  labels: [reach]
- name: push
  labels: [push]
- name: press
  labels: [press]
- name: retract
  labels: [retract]
edges: [[reach, push], [push, press], [press, retract]]
start: [reach]
