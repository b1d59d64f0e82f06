<!-- The paper's rig (section 4.1) for the MuJoCo back-end (slave/mujoco_hw.py).
     x is the contact axis (m, + into the environment). The arm's tool face is at x = qpos(arm_x); the block's
     contact face rests at x = 0.05 (qpos(block_x) = 0), against its mount stop (joint range starts at 0).
     Nominal values (the report's truth): arm 1.0 kg, 2.0 N·s/m; block 0.4 kg, 5.0 N·s/m, 500 N/m.
     The mapping that names the parts is rig.toml beside this file. -->
<mujoco model="teleop-rig">
  <compiler angle="radian" autolimits="true"/>
  <option timestep="0.00025" integrator="implicitfast" gravity="0 0 -9.81"/>
  <visual>
    <global offwidth="640" offheight="480"/>
    <quality shadowsize="0"/>
  </visual>
  <default>
    <geom contype="0" conaffinity="0"/>
  </default>
  <asset>
    <material name="wall" rgba="0.78 0.77 0.74 1"/>
    <material name="bench" rgba="0.41 0.44 0.46 1"/>
    <material name="arm" rgba="0.16 0.16 0.18 1"/>
    <material name="block" rgba="0.95 0.45 0.10 1"/>
    <material name="plate" rgba="1 1 1 1"/>
    <material name="dot" rgba="0 0 0 1"/>
    <material name="mount" rgba="0.30 0.30 0.32 1"/>
  </asset>
  <worldbody>
    <light pos="0.05 -0.6 0.5" dir="0 1 -0.6" diffuse="0.8 0.8 0.8"/>
    <light pos="0.05 -0.3 0.2" dir="0 1 0" diffuse="0.3 0.3 0.3" directional="true"/>
    <!-- a wall behind, a bench below -->
    <geom name="wall" type="box" pos="0.05 0.12 0" size="0.4 0.005 0.3" material="wall"/>
    <geom name="bench" type="box" pos="0.05 0 -0.11" size="0.4 0.12 0.005" material="bench"/>
    <!-- calibration target: a white plate in the plane y = -0.03 facing the camera, with two rows of dots at
         x = 0, 0.05, 0.10 m, 0.05 and 0.08 m below the axis (master/homography.py knows these positions) -->
    <geom name="target_plate" type="box" pos="0.05 -0.031 -0.065" size="0.08 0.001 0.03" material="plate"/>
    <geom name="dot_0_0" type="cylinder" pos="0.00 -0.0325 -0.05" zaxis="0 1 0" size="0.004 0.0005" material="dot"/>
    <geom name="dot_0_1" type="cylinder" pos="0.05 -0.0325 -0.05" zaxis="0 1 0" size="0.004 0.0005" material="dot"/>
    <geom name="dot_0_2" type="cylinder" pos="0.10 -0.0325 -0.05" zaxis="0 1 0" size="0.004 0.0005" material="dot"/>
    <geom name="dot_1_0" type="cylinder" pos="0.00 -0.0325 -0.08" zaxis="0 1 0" size="0.004 0.0005" material="dot"/>
    <geom name="dot_1_1" type="cylinder" pos="0.05 -0.0325 -0.08" zaxis="0 1 0" size="0.004 0.0005" material="dot"/>
    <geom name="dot_1_2" type="cylinder" pos="0.10 -0.0325 -0.08" zaxis="0 1 0" size="0.004 0.0005" material="dot"/>
    <!-- the motor-driven arm: a rod from the left ending in the tool pad, whose face is at x = qpos -->
    <body name="arm" pos="0 0 0">
      <joint name="arm_x" type="slide" axis="1 0 0" damping="2.0" range="-0.2 0.3" limited="false"/>
      <inertial pos="-0.05 0 0" mass="1.0" diaginertia="0.001 0.001 0.001"/>
      <geom name="rod" type="box" pos="-0.165 0 0" size="0.15 0.005 0.005" material="arm"/>
      <geom name="tool" type="box" pos="-0.0075 0 0" size="0.0075 0.015 0.015" material="arm"
            contype="2" conaffinity="0" solref="0.0008 1" solimp="0.95 0.95 0.001"/>
      <site name="tool_touch" type="box" pos="0 0 0" size="0.004 0.016 0.016" rgba="0 0 0 0"/>
    </body>
    <!-- the environment: a block on a slide joint with spring stiffness, damping and mass; it rests against
         its mount stop at qpos = 0 (face at x = 0.05) -->
    <body name="block" pos="0.05 0 0">
      <joint name="block_x" type="slide" axis="1 0 0" stiffness="500" damping="5.0" springref="0" range="0 0.1"/>
      <inertial pos="0.015 0 0" mass="0.4" diaginertia="0.0002 0.0002 0.0002"/>
      <geom name="block_face" type="box" pos="0.015 0 0" size="0.015 0.035 0.035" material="block"
            contype="0" conaffinity="2"/>
    </body>
    <geom name="mount" type="box" pos="0.136 0 0" size="0.006 0.03 0.045" material="mount"/>
    <camera name="side" pos="0.05 -0.42 0.05" xyaxes="1 0 0 0 0.12 1" fovy="30"/>
  </worldbody>
  <actuator>
    <motor name="motor" joint="arm_x" gear="1" ctrlrange="-40 40"/>
  </actuator>
  <sensor>
    <touch name="tool_force" site="tool_touch"/>
  </sensor>
</mujoco>
