# robosuite 1.0.1 Door (Panda): end effector, gripper opening, door handle, the door's hinge angle.
format: itmcd.mapping/1
clock: {rate_hz: 20.0}          # the stored time states[:, 0]
state:
- {name: ee_x, path: "/mujoco/site/gripper0_grip_site/pos[0]"}
- {name: ee_y, path: "/mujoco/site/gripper0_grip_site/pos[1]"}
- {name: ee_z, path: "/mujoco/site/gripper0_grip_site/pos[2]"}
- {name: grip, difference: [/mujoco/joint/gripper0_finger_joint1/qpos, /mujoco/joint/gripper0_finger_joint2/qpos]}
- {name: handle_x, path: "/mujoco/site/door_handle/pos[0]"}
- {name: handle_y, path: "/mujoco/site/door_handle/pos[1]"}
- {name: handle_z, path: "/mujoco/site/door_handle/pos[2]"}
- {name: d_ee_handle, distance: [/mujoco/site/gripper0_grip_site/pos, /mujoco/site/door_handle/pos]}
- {name: hinge, path: /mujoco/joint/door_hinge/qpos}
action:
- {name: dx, path: "/actions[0]"}
- {name: dy, path: "/actions[1]"}
- {name: dz, path: "/actions[2]"}
- {name: drx, path: "/actions[3]"}
- {name: dry, path: "/actions[4]"}
- {name: drz, path: "/actions[5]"}
- {name: gripper, path: "/actions[6]"}
