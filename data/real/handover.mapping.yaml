# robosuite TwoArmHandover (two Pandas): both end effectors and grippers, the hammer, the 14 actions.
format: itmcd.mapping/1
clock: {rate_hz: 20.0}          # the stored time states[:, 0]
state:
- {name: ee0_x, path: "/mujoco/site/gripper0_grip_site/pos[0]"}
- {name: ee0_y, path: "/mujoco/site/gripper0_grip_site/pos[1]"}
- {name: ee0_z, path: "/mujoco/site/gripper0_grip_site/pos[2]"}
- {name: grip0, difference: [/mujoco/joint/gripper0_finger_joint1/qpos, /mujoco/joint/gripper0_finger_joint2/qpos]}
- {name: ee1_x, path: "/mujoco/site/gripper1_grip_site/pos[0]"}
- {name: ee1_y, path: "/mujoco/site/gripper1_grip_site/pos[1]"}
- {name: ee1_z, path: "/mujoco/site/gripper1_grip_site/pos[2]"}
- {name: grip1, difference: [/mujoco/joint/gripper1_finger_joint1/qpos, /mujoco/joint/gripper1_finger_joint2/qpos]}
- {name: hammer_x, path: "/mujoco/body/hammer_root/pos[0]"}
- {name: hammer_y, path: "/mujoco/body/hammer_root/pos[1]"}
- {name: hammer_z, path: "/mujoco/body/hammer_root/pos[2]"}
- {name: d_ee0_hammer, distance: [/mujoco/site/gripper0_grip_site/pos, /mujoco/body/hammer_root/pos]}
- {name: d_ee1_hammer, distance: [/mujoco/site/gripper1_grip_site/pos, /mujoco/body/hammer_root/pos]}
action:
- {name: dx0, path: "/actions[0]"}
- {name: dy0, path: "/actions[1]"}
- {name: dz0, path: "/actions[2]"}
- {name: drx0, path: "/actions[3]"}
- {name: dry0, path: "/actions[4]"}
- {name: drz0, path: "/actions[5]"}
- {name: gripper0, path: "/actions[6]"}
- {name: dx1, path: "/actions[7]"}
- {name: dy1, path: "/actions[8]"}
- {name: dz1, path: "/actions[9]"}
- {name: drx1, path: "/actions[10]"}
- {name: dry1, path: "/actions[11]"}
- {name: drz1, path: "/actions[12]"}
- {name: gripper1, path: "/actions[13]"}
