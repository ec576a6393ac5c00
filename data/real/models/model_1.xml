<mujoco model="base">
  <compiler angle="radian" meshdir="meshes/" />
  <option cone="elliptic" impratio="20" />
  <size nconmax="5000" njmax="5000" />

  <asset>
  <texture builtin="gradient" height="256" rgb1=".9 .9 1." rgb2=".2 .3 .4" type="skybox" width="256" />
    <texture file="/Users/creme_brule/Documents/PAIR/refactor_arm/robosuite/models/assets/arenas/../textures/wood-tiles.png" name="texplane" type="2d" />
    <material name="floorplane" reflectance="0.01" shininess="0.0" specular="0.0" texrepeat="2 2" texture="texplane" texuniform="true" />
    
    <texture file="/Users/creme_brule/Documents/PAIR/refactor_arm/robosuite/models/assets/arenas/../textures/ceramic.png" name="tex-ceramic" type="cube" />
    <material name="table_ceramic" reflectance="0.0" shininess="0.0" specular="0.2" texrepeat="1 1" texture="tex-ceramic" />
    
    <texture file="/Users/creme_brule/Documents/PAIR/refactor_arm/robosuite/models/assets/arenas/../textures/steel-brushed.png" name="tex-steel-brushed" type="cube" />
    <material name="table_legs_metal" reflectance="0.8" shininess="0.8" texrepeat="1 1" texture="tex-steel-brushed" />
    
    <texture file="/Users/creme_brule/Documents/PAIR/refactor_arm/robosuite/models/assets/arenas/../textures/cream-plaster.png" name="tex-cream-plaster" type="2d" />
    <material name="walls_mat" reflectance="0.0" shininess="0.1" specular="0.1" texrepeat="3 3" texture="tex-cream-plaster" texuniform="true" />
    
    <texture builtin="flat" height="512" name="textable" rgb1="0.5 0.5 0.5" rgb2="0.5 0.5 0.5" width="512" />
    <material name="table_mat" texture="textable" />

  <mesh file="/Users/creme_brule/Documents/PAIR/refactor_arm/robosuite/models/assets/robots/panda/meshes/link0.stl" name="robot0_link0" />
        <mesh file="/Users/creme_brule/Documents/PAIR/refactor_arm/robosuite/models/assets/robots/panda/meshes/link1.stl" name="robot0_link1" />
        <mesh file="/Users/creme_brule/Documents/PAIR/refactor_arm/robosuite/models/assets/robots/panda/meshes/link2.stl" name="robot0_link2" />
        <mesh file="/Users/creme_brule/Documents/PAIR/refactor_arm/robosuite/models/assets/robots/panda/meshes/link3.stl" name="robot0_link3" />
        <mesh file="/Users/creme_brule/Documents/PAIR/refactor_arm/robosuite/models/assets/robots/panda/meshes/link4.stl" name="robot0_link4" />
        <mesh file="/Users/creme_brule/Documents/PAIR/refactor_arm/robosuite/models/assets/robots/panda/meshes/link5.stl" name="robot0_link5" />
        <mesh file="/Users/creme_brule/Documents/PAIR/refactor_arm/robosuite/models/assets/robots/panda/meshes/link6.stl" name="robot0_link6" />
        <mesh file="/Users/creme_brule/Documents/PAIR/refactor_arm/robosuite/models/assets/robots/panda/meshes/link7.stl" name="robot0_link7" />
        <mesh file="/Users/creme_brule/Documents/PAIR/refactor_arm/robosuite/models/assets/robots/panda/meshes/link0_vis.stl" name="robot0_link0_vis" />
        <mesh file="/Users/creme_brule/Documents/PAIR/refactor_arm/robosuite/models/assets/robots/panda/meshes/link1_vis.stl" name="robot0_link1_vis" />
        <mesh file="/Users/creme_brule/Documents/PAIR/refactor_arm/robosuite/models/assets/robots/panda/meshes/link2_vis.stl" name="robot0_link2_vis" />
        <mesh file="/Users/creme_brule/Documents/PAIR/refactor_arm/robosuite/models/assets/robots/panda/meshes/link3_vis.stl" name="robot0_link3_vis" />
        <mesh file="/Users/creme_brule/Documents/PAIR/refactor_arm/robosuite/models/assets/robots/panda/meshes/link4_vis.stl" name="robot0_link4_vis" />
        <mesh file="/Users/creme_brule/Documents/PAIR/refactor_arm/robosuite/models/assets/robots/panda/meshes/link5_vis.stl" name="robot0_link5_vis" />
        <mesh file="/Users/creme_brule/Documents/PAIR/refactor_arm/robosuite/models/assets/robots/panda/meshes/link6_vis.stl" name="robot0_link6_vis" />
        <mesh file="/Users/creme_brule/Documents/PAIR/refactor_arm/robosuite/models/assets/robots/panda/meshes/link7_vis.stl" name="robot0_link7_vis" />
        <mesh file="/Users/creme_brule/Documents/PAIR/refactor_arm/robosuite/models/assets/robots/panda/meshes/pedestal.stl" name="robot0_pedestal" />

        
        <texture builtin="flat" height="100" name="robot0_pedestal_tex" rgb1="0.2 0.2 0.2" rgb2="0.2 0.2 0.2" type="cube" width="100" />
        <texture builtin="flat" height="100" name="robot0_torso_tex" rgb1="0.2 0.2 0.2" rgb2="0.2 0.2 0.2" type="cube" width="100" />
        <texture builtin="flat" height="100" name="robot0_arm_tex" rgb1="1 1 1" rgb2="1 1 1" type="cube" width="100" />

        
        <material name="robot0_pedestal_mat" texture="robot0_pedestal_tex" />
        <material name="robot0_torso_mat" texture="robot0_torso_tex" />
        <material name="robot0_arm_mat" texture="robot0_arm_tex" />
    <mesh file="/Users/creme_brule/Documents/PAIR/refactor_arm/robosuite/models/assets/grippers/meshes/panda_gripper/hand.stl" name="gripper0_hand" />
        <mesh file="/Users/creme_brule/Documents/PAIR/refactor_arm/robosuite/models/assets/grippers/meshes/panda_gripper/hand_vis.stl" name="gripper0_hand_vis" />
        <mesh file="/Users/creme_brule/Documents/PAIR/refactor_arm/robosuite/models/assets/grippers/meshes/panda_gripper/finger.stl" name="gripper0_finger" />
        <mesh file="/Users/creme_brule/Documents/PAIR/refactor_arm/robosuite/models/assets/grippers/meshes/panda_gripper/finger_vis.stl" name="gripper0_finger_vis" />
        <mesh file="/Users/creme_brule/Documents/PAIR/refactor_arm/robosuite/models/assets/grippers/meshes/panda_gripper/finger_longer.stl" name="gripper0_finger_vis2" />

        
        <texture builtin="flat" height="100" name="gripper0_hand_tex" rgb1="1 1 1" rgb2="1 1 1" type="cube" width="100" />
        <texture builtin="flat" height="100" name="gripper0_finger_tex" rgb1="0.5 0.5 0.5" rgb2="0.5 0.5 0.5" type="cube" width="100" />

        
        <material name="gripper0_hand_mat" texture="gripper0_hand_tex" />
        <material name="gripper0_finger_mat" texture="gripper0_finger_tex" />
    <texture file="/Users/creme_brule/Documents/PAIR/refactor_arm/robosuite/models/assets/objects/../textures/light-wood.png" name="light-wood" type="cube" />
    <texture file="/Users/creme_brule/Documents/PAIR/refactor_arm/robosuite/models/assets/objects/../textures/dark-wood.png" name="dark-wood" type="cube" />
    <texture file="/Users/creme_brule/Documents/PAIR/refactor_arm/robosuite/models/assets/objects/../textures/brass-ambra.png" name="metal" type="cube" />
    <material name="MatMetal" rgba="0.9 0.9 0.9 1" shininess="0.3" specular="1" texture="metal" />
    <material name="MatDarkWood" shininess="0.1" specular="0.4" texrepeat="3 3" texture="dark-wood" />
    <material name="MatLightWood" shininess="0.1" specular="0.4" texrepeat="3 3" texture="light-wood" />
  </asset>

  <visual>
    <map znear="0.001" />
  </visual>

  <actuator>
  <motor ctrllimited="true" ctrlrange="-80.0 80.0" joint="robot0_joint1" name="robot0_torq_j1" />
        <motor ctrllimited="true" ctrlrange="-80.0 80.0" joint="robot0_joint2" name="robot0_torq_j2" />
        <motor ctrllimited="true" ctrlrange="-80.0 80.0" joint="robot0_joint3" name="robot0_torq_j3" />
        <motor ctrllimited="true" ctrlrange="-80.0 80.0" joint="robot0_joint4" name="robot0_torq_j4" />
        <motor ctrllimited="true" ctrlrange="-80.0 80.0" joint="robot0_joint5" name="robot0_torq_j5" />
        <motor ctrllimited="true" ctrlrange="-12.0 12.0" joint="robot0_joint6" name="robot0_torq_j6" />
        <motor ctrllimited="true" ctrlrange="-12.0 12.0" joint="robot0_joint7" name="robot0_torq_j7" />
    <position ctrllimited="true" ctrlrange="0.0 0.04" forcelimited="true" forcerange="-20 20" joint="gripper0_finger_joint1" kp="1000000" name="gripper0_gripper_finger_joint1" />
        <position ctrllimited="true" ctrlrange="-0.04 0.0" forcelimited="true" forcerange="-20 20" joint="gripper0_finger_joint2" kp="1000000" name="gripper0_gripper_finger_joint2" />
    </actuator>

  <worldbody>
  <geom condim="3" material="floorplane" name="floor" pos="0.0 0.0 0.0" size="3 3 .125" type="plane" />
    
    <geom conaffinity="0" contype="0" group="1" material="walls_mat" name="wall_leftcorner_visual" pos="-1.25 2.25 1.5" quat="0.6532815 0.6532815 0.2705981 0.2705981" size="1.06 1.5 0.01" type="box" />
    <geom conaffinity="0" contype="0" group="1" material="walls_mat" name="wall_rightcorner_visual" pos="-1.25 -2.25 1.5" quat="0.6532815 0.6532815 -0.2705981 -0.2705981" size="1.06 1.5 0.01" type="box" />
    <geom conaffinity="0" contype="0" group="1" material="walls_mat" name="wall_left_visual" pos="1.25 3.0 1.5" quat="0.7071 0.7071 0 0" size="1.75 1.5 0.01" type="box" />
    <geom conaffinity="0" contype="0" group="1" material="walls_mat" name="wall_right_visual" pos="1.25 -3.0 1.5" quat="0.7071 -0.7071 0 0" size="1.75 1.5 0.01" type="box" />
    <geom conaffinity="0" contype="0" group="1" material="walls_mat" name="wall_rear_visual" pos="-2.0 0.0 1.5" quat="0.5 0.5 0.5 0.5" size="1.5 1.5 0.01" type="box" />
    <geom conaffinity="0" contype="0" group="1" material="walls_mat" name="wall_front_visual" pos="3.0 0.0 1.5" quat="0.5 0.5 -0.5 -0.5" size="3 1.5 0.01" type="box" />
    
    <body name="table" pos="-0.2 -0.35 0.775">
      <geom friction="1 0.005 0.0001" name="table_collision" pos="0 0 0" size="0.4 0.15 0.025" type="box" />
      <geom conaffinity="0" contype="0" group="1" material="table_ceramic" name="table_visual" pos="0 0 0" size="0.4 0.15 0.025" type="box" />
      <site name="table_top" pos="0.0 0.0 0.025" rgba="0 0 0 0" size="0.001 0.001 0.001" />
      
      <geom conaffinity="0" contype="0" group="1" material="table_legs_metal" name="table_leg1_visual" pos="0.30000000000000004 0 -0.3875" size="0.025 0.3875" type="cylinder" />
      <geom conaffinity="0" contype="0" group="1" material="table_legs_metal" name="table_leg2_visual" pos="-0.30000000000000004 0 -0.3875" size="0.025 0.3875" type="cylinder" />
      <geom conaffinity="0" contype="0" group="1" material="table_legs_metal" name="table_leg3_visual" pos="-0.30000000000000004 0 -0.3875" size="0.025 0.3875" type="cylinder" />
      <geom conaffinity="0" contype="0" group="1" material="table_legs_metal" name="table_leg4_visual" pos="0.30000000000000004 0 -0.3875" size="0.025 0.3875" type="cylinder" />
    </body>

    <light castshadow="false" diffuse=".8 .8 .8" dir="0 -.15 -1" directional="false" name="light1" pos="1.0 1.0 4.0" specular="0.3 0.3 0.3" />
    <light castshadow="false" diffuse=".8 .8 .8" dir="0 -.15 -1" directional="false" name="light2" pos="-3.0 -3.0 4.0" specular="0.3 0.3 0.3" />
    
    <camera mode="fixed" name="frontview" pos="1.6 0.0 1.45" quat="0.56 0.43 0.43 0.56" />
    
    <camera mode="fixed" name="birdview" pos="-0.2 0.0 3.0" quat="0.7071 0 0 0.7071" />
    
    <camera mode="fixed" name="agentview" pos="0.5 0.0 1.35" quat="0.653 0.271 0.271 0.653" />
    
    <camera mode="fixed" name="sideview" pos="-0.05651774593317116 1.2761224129427358 1.4879572214102434" quat="0.009905065491771751 0.006877963156909582 0.5912228352893879 0.806418094001364" />
  <body name="robot0_link0" pos="-0.56 0.0 0.913">
            <body name="robot0_base" pos="0 0 0">

                
                <camera mode="fixed" name="robot0_robotview" pos="1.0 0 0.4" quat="0.653 0.271 0.271 0.653" />
                <inertial diaginertia="0 0 0" mass="0" pos="0 0 0" />
                <body name="robot0_controller_box" pos="0 0 0">
                    <inertial diaginertia="1.71363 1.27988 0.809981" mass="46.64" pos="-0.325 0 -0.38" />
                    <geom name="robot0_controller_box_col" pos="-0.325 0 -0.38" size="0.11 0.2 0.265" type="box" />
                </body>
                <body name="robot0_pedestal_feet" pos="0 0 0">
                    <inertial diaginertia="8.16095 9.59375 15.0785" mass="167.09" pos="-0.1225 0 -0.758" />
                    <geom name="robot0_pedestal_feet_col" pos="-0.1225 0 -0.758" size="0.385 0.35 0.155" type="box" />
                </body>
                <body name="robot0_torso" pos="0 0 0">
                    <inertial diaginertia="1e-08 1e-08 1e-08" mass="0.0001" pos="0 0 0" />
                    <geom conaffinity="0" contype="0" group="1" material="robot0_torso_mat" name="robot0_torso_col" pos="0 0 -0.05" size="0.05 0.05 0.05" type="box" />
                </body>
                <body name="robot0_pedestal" pos="0 0 0">
                    <inertial diaginertia="6.0869 5.81635 4.20915" mass="60.864" pos="0 0 0" quat="0.659267 -0.259505 -0.260945 0.655692" />
                    <geom conaffinity="0" contype="0" group="1" material="robot0_pedestal_mat" mesh="robot0_pedestal" name="robot0_pedestal_col1" type="mesh" />
                    <geom name="robot0_pedestal_col2" pos="-0.02 0 -0.29" rgba="0.2 0.2 0.2 1" size="0.18 0.31" type="cylinder" />
                </body>
            </body>
            <inertial diaginertia="0.4 0.4 0.4" mass="4" pos="0 0 0.05" />
            <geom conaffinity="0" contype="0" group="1" material="robot0_arm_mat" mesh="robot0_link0_vis" name="robot0_link0_visual" type="mesh" />
            <geom group="0" mesh="robot0_link0" name="robot0_link0_collision" type="mesh" />
            <body name="robot0_link1" pos="0 0 0.333">
                <inertial diaginertia="0.3 0.3 0.3" mass="3" pos="0 0 -0.07" />
                <joint axis="0 0 1" damping="0.1" limited="true" name="robot0_joint1" pos="0 0 0" range="-2.8973 2.8973" />
                <geom conaffinity="0" contype="0" group="1" material="robot0_arm_mat" mesh="robot0_link1_vis" name="robot0_link1_visual" type="mesh" />
                <geom group="0" mesh="robot0_link1" name="robot0_link1_collision" type="mesh" />
                <body name="robot0_link2" pos="0 0 0" quat="0.707107 -0.707107 0 0">
                    <inertial diaginertia="0.3 0.3 0.3" mass="3" pos="0 -0.1 0" />
                    <joint axis="0 0 1" damping="0.1" limited="true" name="robot0_joint2" pos="0 0 0" range="-1.7628 1.7628" />
                    <geom conaffinity="0" contype="0" group="1" material="robot0_arm_mat" mesh="robot0_link2_vis" name="robot0_link2_visual" type="mesh" />
                    <geom group="0" mesh="robot0_link2" name="robot0_link2_collision" type="mesh" />
                    <body name="robot0_link3" pos="0 -0.316 0" quat="0.707107 0.707107 0 0">
                        <inertial diaginertia="0.2 0.2 0.2" mass="2" pos="0.04 0 -0.05" />
                        <joint axis="0 0 1" damping="0.1" limited="true" name="robot0_joint3" pos="0 0 0" range="-2.8973 2.8973" />
                        <geom conaffinity="0" contype="0" group="1" material="robot0_arm_mat" mesh="robot0_link3_vis" name="robot0_link3_visual" type="mesh" />
                        <geom group="0" mesh="robot0_link3" name="robot0_link3_collision" type="mesh" />
                        <body name="robot0_link4" pos="0.0825 0 0" quat="0.707107 0.707107 0 0">
                            <inertial diaginertia="0.2 0.2 0.2" mass="2" pos="-0.04 0.05 0" />
                            <joint axis="0 0 1" damping="0.1" limited="true" name="robot0_joint4" pos="0 0 0" range="-3.0718 -0.0698" />
                            <geom conaffinity="0" contype="0" group="1" material="robot0_arm_mat" mesh="robot0_link4_vis" name="robot0_link4_visual" type="mesh" />
                            <geom group="0" mesh="robot0_link4" name="robot0_link4_collision" type="mesh" />
                            <body name="robot0_link5" pos="-0.0825 0.384 0" quat="0.707107 -0.707107 0 0">
                                <inertial diaginertia="0.2 0.2 0.2" mass="2" pos="0 0 -0.15" />
                                <joint axis="0 0 1" damping="0.1" limited="true" name="robot0_joint5" pos="0 0 0" range="-2.8973 2.8973" />
                                <geom conaffinity="0" contype="0" group="1" material="robot0_arm_mat" mesh="robot0_link5_vis" name="robot0_link5_visual" type="mesh" />
                                <geom group="0" mesh="robot0_link5" name="robot0_link5_collision" type="mesh" />
                                <body name="robot0_link6" pos="0 0 0" quat="0.707107 0.707107 0 0">
                                    <inertial diaginertia="0.1 0.1 0.1" mass="1.5" pos="0.06 0 0" />
                                    <joint axis="0 0 1" damping="0.01" limited="true" name="robot0_joint6" pos="0 0 0" range="-0.0175 3.7525" />
                                    <geom conaffinity="0" contype="0" group="1" material="robot0_arm_mat" mesh="robot0_link6_vis" name="robot0_link6_visual" type="mesh" />
                                    <geom group="0" mesh="robot0_link6" name="robot0_link6_collision" type="mesh" />
                                    <body name="robot0_link7" pos="0.088 0 0" quat="0.707107 0.707107 0 0">
                                        <inertial diaginertia="0.05 0.05 0.05" mass="0.5" pos="0 0 0.08" />
                                        <joint axis="0 0 1" damping="0.01" limited="true" name="robot0_joint7" pos="0 0 0" range="-2.8973 2.8973" />
                                        <geom conaffinity="0" contype="0" group="1" material="robot0_arm_mat" mesh="robot0_link7_vis" name="robot0_link7_visual" type="mesh" />
                                        <geom group="0" mesh="robot0_link7" name="robot0_link7_collision" type="mesh" />
                                        
                                        <body name="robot0_right_hand" pos="0 0 0.1065" quat="0.924 0 0 -0.383">
                                            <inertial diaginertia="0.05 0.05 0.05" mass="0.5" pos="0 0 0" />
                                            
                                            
                                            
                                            <site group="1" name="robot0_ee" pos="0 0 0" rgba="0 0 1 1" size="0.01 0.01 0.01" type="sphere" />
                                            <site group="1" name="robot0_ee_x" pos="0 0 0" quat="0.707105 0.707108 0 0 " rgba="1 0 0 0" size="0.005 .1" type="cylinder" />
                                            <site group="1" name="robot0_ee_z" pos="0 0 0" quat="0.707105 0 0 0.707108" rgba="0 0 1 0" size="0.005 .1" type="cylinder" />
                                            <site group="1" name="robot0_ee_y" pos="0 0 0" quat="0.707105 0 0.707108 0 " rgba="0 1 0 0" size="0.005 .1" type="cylinder" />
                                            
                                            <camera fovy="75" mode="fixed" name="robot0_eye_in_hand" pos="0.05 0 0" quat="0 0.707108 0.707108 0" />
                                            
                                        <body name="gripper0_right_gripper" pos="0 0 0" quat="0.707107 0 0 -0.707107">
            <site group="1" name="gripper0_ft_frame" pos="0 0 0" rgba="1 0 0 1" size="0.01 0.01 0.01" type="sphere" />
            <inertial diaginertia="0.09 0.07 0.05" mass="0.3" pos="0 0 0.17" quat="0.707107 0.707107 0 0" />
            <geom conaffinity="0" contype="0" group="1" material="gripper0_hand_mat" mesh="gripper0_hand_vis" name="gripper0_hand_visual" pos="0 0 0." quat="0.707107 0 0 0.707107" type="mesh" />
            <geom group="0" mesh="gripper0_hand" name="gripper0_hand_collision" pos="0 0 0." quat="0.707107 0 0 0.707107" type="mesh" />
            
            <site group="1" name="gripper0_grip_site" pos="0 0 0.097" rgba="1 0 0 1" size="0.01 0.01 0.01" type="sphere" />
            
            <site group="1" name="gripper0_grip_site_cylinder" pos="0 0 0.1399" rgba="0 1 0 0.3" size="0.005 10" type="cylinder" />
            <body name="gripper0_leftfinger" pos="0 0 0.0524" quat="0.707107 0 0 0.707107">
                <inertial diaginertia="0.01 0.01 0.005" mass="0.1" pos="0 0 0.05" />
                <joint axis="0 1 0" damping="100" limited="true" name="gripper0_finger_joint1" pos="0 0 0" range="0.0 0.04" type="slide" />
                <geom conaffinity="0" contype="0" group="1" material="gripper0_finger_mat" mesh="gripper0_finger_vis" name="gripper0_finger1_visual" type="mesh" />
                <geom conaffinity="1" condim="4" contype="0" friction="1 0.005 0.0001" mesh="gripper0_finger" name="gripper0_finger1_collision" solref="0.02 1" type="mesh" />
                <body name="gripper0_finger_joint1_tip" pos="0 0.0085 0.056">
                    <inertial diaginertia="0.01 0.01 0.01" mass="0.01" pos="0 0 0" quat="0 0 0 1" />
                    <geom conaffinity="1" contype="1" friction="2 0.05 0.0001" name="gripper0_finger1_tip_collision" pos="0 -0.005 -0.015" quat="0 0 0 1" size="0.008 0.004 0.008" solref="0.01 0.5" type="box" />
                </body>
            </body>
            <body name="gripper0_rightfinger" pos="0 0 0.0524" quat="0.707107 0 0 0.707107">
                <inertial diaginertia="0.01 0.01 0.005" mass="0.1" pos="0 0 0.05" />
                <joint axis="0 1 0" damping="100" limited="true" name="gripper0_finger_joint2" pos="0 0 0" range="-0.04 0.0" type="slide" />
                <geom conaffinity="0" contype="0" group="1" material="gripper0_finger_mat" mesh="gripper0_finger_vis" name="gripper0_finger2_visual" quat="0 0 0 1" type="mesh" />
                <geom conaffinity="1" condim="4" contype="0" friction="1 0.005 0.0001" mesh="gripper0_finger" name="gripper0_finger2_collision" quat="0 0 0 1" solref="0.02 1" type="mesh" />
                <body name="gripper0_finger_joint2_tip" pos="0 -0.0085 0.056">
                    <inertial diaginertia="0.01 0.01 0.01" mass="0.01" pos="0 0 0" quat="0 0 0 1" />
                    <geom conaffinity="1" contype="1" friction="2 0.05 0.0001" name="gripper0_finger2_tip_collision" pos="0 0.005 -0.015" quat="0 0 0 1" size="0.008 0.004 0.008" solref="0.01 0.5" type="box" />
                </body>
            </body>
        </body>
    </body>
                                    </body>
                                </body>
                            </body>
                        </body>
                    </body>
                </body>
            </body>
        </body>
    <body name="Door" pos="-0.11807434694126376 -0.35614444625522773 1.1" quat="0.6870168545081947 0.0 0.0 -0.7266414808016852">
          <body name="frame" pos="0 0.22 0" quat="0.707388 0 0 -0.706825">
              <inertial diaginertia="0.923301 0.764585 0.168533" mass="7.85398" pos="0.3 0 0" quat="0.5 0.5 0.5 0.5" />
              <geom group="1" name="r_frame" pos="0.555 0 0" rgba="1 1 1 1" size="0.03 0.3" type="cylinder" />
              <geom group="1" name="l_frame" pos="0.045 0 0" rgba="1 1 1 1" size="0.03 0.3" type="cylinder" />
              <body name="door" pos="0.3 0 0">
                  <inertial diaginertia="0.0913751 0.0521615 0.043714" mass="2.43455" pos="0.0296816 -0.00152345 0" quat="0.701072 0 0 0.713091" />
                  <joint axis="0 0 1" damping="0.1" frictionloss="0.0" limited="true" name="door_hinge" pos="0.255 0 0" range="0.0 0.4" />
                  <geom friction="1 1 1" group="1" material="MatDarkWood" name="door_box" size="0.22 0.02 .29" type="box" />
                  <body name="latch" pos="-0.175 0 -0.025">
                      <inertial diaginertia="0.0483771 0.0410001 0.0111013" mass="0.1" pos="-0.017762 0.0138544 0" quat="0.365653 0.605347 -0.36522 0.605365" />
                      <joint axis="0 1 0" damping="0" frictionloss="0.1" limited="true" name="latch_joint" pos="0 0 0" range="-1.57 1.57" springref="0" stiffness="1" />
                      <geom fromto="0 0.0625 0 0 -0.125 0" group="1" material="MatMetal" name="handle_base" size="0.025" type="cylinder" />
                      <geom group="1" material="MatMetal" name="handle" pos="0.075 -0.10 0" size="0.075 0.015 0.02" type="box" />
                      <geom group="1" material="MatMetal" name="latch" pos="-0.03125 0.05 0" quat="0.707388 0 0.706825 0" size="0.025 0.0125 0.03125" type="box" />
                      <geom group="1" material="MatMetal" name="latch_tip" pos="-0.0625 0.05 0" quat="0.707388 0.706825 0 0" size="0.025 0.0125" type="cylinder" />
                      
                      <site name="door_handle" pos="0.125 -0.10 0" rgba="0 0 1 0" size="0.02" />
                  </body>
              </body>
          </body>
        <site name="Door" pos="0 0 0" rgba="1 0 0 0" size="0.002 0.002 0.002" type="sphere" /></body>
        </worldbody>

  <equality>
  </equality>
<sensor><force name="gripper0_force_ee" site="gripper0_ft_frame" />
        <torque name="gripper0_torque_ee" site="gripper0_ft_frame" />
    </sensor><tendon /><contact /><default /></mujoco>