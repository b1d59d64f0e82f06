<!-- The paper's rig (section 4.1) for the MuJoCo back-end (slave/mujoco_hw.py).
     x is the contact axis (m, + into the environment), z is up, the camera looks along +y.
     The arm's tool face is at x = qpos(arm_x); the block's contact face rests at x = 0.05 (qpos(block_x) = 0),
     against its mount stop (the joint's range starts at 0).
     Nominal values (the report's truth): arm 1.0 kg, 2.0 N·s/m; block 0.4 kg, 5.0 N·s/m, 500 N/m.
     Contact: the tool's solref/solimp make MuJoCo's soft contact stiff (≈ 4e5 N/m at 5 N), in series with the
     block's spring: a static press measures 499.4 N/m (tests/sim/test_mujoco.py).
     Physics geoms are in group 3 (not rendered); what the camera sees are thin plates (0.5 mm) in the front plane
     y = -0.035 of the calibration target, sized as master.vision.SceneGeometry: one homography from the target
     maps all of them (a part standing out of that plane would show its side faces in perspective).
     The mapping that names the parts is rig.toml beside this file. -->
<!-- tests/sim/scenes: the shipped rig with Coulomb friction on the block's slide joint (frictionloss 0.8 N) -->
<mujoco model="teleop-rig-friction">
  <compiler angle="radian" autolimits="true"/>
  <option timestep="0.00025" integrator="implicitfast" gravity="0 0 -9.81"/>
  <visual>
    <global offwidth="640" offheight="480"/>
    <quality shadowsize="0"/>
    <headlight ambient="0.35 0.35 0.35" diffuse="0.5 0.5 0.5"/>
  </visual>
  <default>
    <geom contype="0" conaffinity="0"/>
    <default class="phys">
      <geom group="3" rgba="0.5 0.5 0.5 1"/>
    </default>
    <default class="plate">
      <geom type="box" group="0"/>
    </default>
  </default>
  <asset>
    <material name="wall" rgba="0.80 0.79 0.76 1"/>
    <material name="bench" rgba="0.62 0.64 0.66 1"/>
    <material name="arm" rgba="0.12 0.12 0.14 1"/>
    <material name="block" rgba="0.95 0.50 0.08 1"/>
    <material name="white" rgba="1 1 1 1"/>
    <material name="dot" rgba="0 0 0 1"/>
    <material name="mount" rgba="0.33 0.33 0.35 1"/>
  </asset>
  <worldbody>
    <light pos="0.05 -0.5 0.4" dir="0 1 -0.8" diffuse="0.5 0.5 0.5" directional="true"/>
    <geom name="wall" class="plate" pos="0.05 0.15 0.05" size="0.5 0.005 0.4" material="wall"/>
    <!-- the bench: its top carries the block (z = -0.035), its front face is the target's plane -->
    <geom name="bench" class="plate" pos="0.05 0.06 -0.12" size="0.5 0.095 0.085" material="bench"/>
    <!-- calibration target on the bench's front: a white plate with two rows of black dots at x = 0, 0.05,
         0.10 m, 0.05 m and 0.08 m below the axis (master.homography.GRID_TARGET knows them) -->
    <geom name="target_plate" class="plate" pos="0.05 -0.03525 -0.066" size="0.08 0.00025 0.027" material="white"/>
    <geom name="dot_0_0" type="cylinder" pos="0.00 -0.0355 -0.05" zaxis="0 1 0" size="0.004 0.0001" material="dot"/>
    <geom name="dot_0_1" type="cylinder" pos="0.05 -0.0355 -0.05" zaxis="0 1 0" size="0.004 0.0001" material="dot"/>
    <geom name="dot_0_2" type="cylinder" pos="0.10 -0.0355 -0.05" zaxis="0 1 0" size="0.004 0.0001" material="dot"/>
    <geom name="dot_1_0" type="cylinder" pos="0.00 -0.0355 -0.08" zaxis="0 1 0" size="0.004 0.0001" material="dot"/>
    <geom name="dot_1_1" type="cylinder" pos="0.05 -0.0355 -0.08" zaxis="0 1 0" size="0.004 0.0001" material="dot"/>
    <geom name="dot_1_2" type="cylinder" pos="0.10 -0.0355 -0.08" zaxis="0 1 0" size="0.004 0.0001" material="dot"/>
    <!-- the motor-driven arm: a rod from the left ending in the tool pad, whose face is at x = qpos -->
    <body name="arm" pos="0 0 0">
      <joint name="arm_x" type="slide" axis="1 0 0" damping="2.0"/>
      <inertial pos="-0.05 0 0" mass="1.0" diaginertia="0.001 0.001 0.001"/>
      <geom name="tool" class="phys" type="box" pos="-0.0075 0 0" size="0.0075 0.015 0.015"
            contype="2" conaffinity="0" solref="0.0008 1" solimp="0.95 0.95 0.001"/>
      <site name="tool_touch" type="box" pos="0 0 0" size="0.004 0.016 0.016" rgba="0 0 0 0"/>
      <geom name="rod_plate" class="plate" pos="-0.265 -0.03475 0" size="0.25 0.00025 0.005" material="arm"/>
      <geom name="pad_plate" class="plate" pos="-0.0075 -0.03475 0" size="0.0075 0.00025 0.015" material="arm"/>
    </body>
    <!-- the environment: a block on a slide joint with spring stiffness, damping and mass; it rests against its
         mount stop at qpos = 0 (face at x = 0.05) -->
    <body name="block" pos="0.05 0 0">
      <joint name="block_x" type="slide" axis="1 0 0" stiffness="500" damping="5.0" springref="0" range="0 0.1" frictionloss="0.8"/>
      <inertial pos="0.015 0 0" mass="0.4" diaginertia="0.0002 0.0002 0.0002"/>
      <geom name="block_face" class="phys" type="box" pos="0.015 0 0" size="0.015 0.03 0.035"
            contype="0" conaffinity="2"/>
      <geom name="block_plate" class="plate" pos="0.015 -0.03475 0" size="0.015 0.00025 0.035" material="block"/>
    </body>
    <geom name="spring_plate" class="plate" pos="0.105 -0.03475 0" size="0.025 0.00025 0.002" material="mount"/>
    <geom name="mount_plate" class="plate" pos="0.136 -0.03475 0.01" size="0.006 0.00025 0.045" material="mount"/>
    <camera name="side" pos="0.02 -0.45 0.06" xyaxes="0.9954 -0.0959 0 0.0181 0.1876 0.9821" fovy="28"/>
  </worldbody>
  <actuator>
    <motor name="motor" joint="arm_x" gear="1" ctrlrange="-40 40"/>
  </actuator>
  <sensor>
    <touch name="tool_force" site="tool_touch"/>
  </sensor>
</mujoco>
