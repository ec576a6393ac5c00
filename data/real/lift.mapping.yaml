# robosuite Lift (Panda): paper-style states from the stored MuJoCo states, the 7 OSC_POSE actions.
format: itmcd.mapping/1
clock: {rate_hz: 20.0}          # the stored time states[:, 0] (robosuite records at 20 Hz)
state:
- {name: ee_x, path: "/mujoco/site/gripper0_grip_site/pos[0]"}
- {name: ee_y, path: "/mujoco/site/gripper0_grip_site/pos[1]"}
- {name: ee_z, path: "/mujoco/site/gripper0_grip_site/pos[2]"}
- {name: grip, difference: [/mujoco/joint/gripper0_finger_joint1/qpos, /mujoco/joint/gripper0_finger_joint2/qpos]}
- {name: cube_x, path: "/mujoco/body/cube_main/pos[0]"}
- {name: cube_y, path: "/mujoco/body/cube_main/pos[1]"}
- {name: cube_z, path: "/mujoco/body/cube_main/pos[2]"}
- {name: d_ee_cube, distance: [/mujoco/site/gripper0_grip_site/pos, /mujoco/body/cube_main/pos]}
action:
- {name: dx, path: "/actions[0]"}
- {name: dy, path: "/actions[1]"}
- {name: dz, path: "/actions[2]"}
- {name: drx, path: "/actions[3]"}
- {name: dry, path: "/actions[4]"}
- {name: drz, path: "/actions[5]"}
- {name: gripper, path: "/actions[6]"}
