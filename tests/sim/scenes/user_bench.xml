<!-- A user's own scene, different from slave/scenes/rig.xml in every name, in its sizes, in its axis (world y)
     and in its values: arm 1.6 kg / 3 N·s/m, a sphere tool 0.02 m ahead of the carriage, a 0.7 kg probe
     sample of 800 N/m and 8 N·s/m whose face rests 0.065 m along the axis. Mapping: user_bench.toml. -->
<mujoco model="user-bench">
  <option timestep="0.0002" integrator="implicitfast"/>
  <worldbody>
    <light pos="0 -0.5 0.5" dir="0 1 -1"/>
    <body name="carriage" pos="0 -0.02 0.1">
      <joint name="linear_stage" type="slide" axis="0 1 0" damping="3.0"/>
      <inertial pos="0 0 0" mass="1.6" diaginertia="0.002 0.002 0.002"/>
      <geom name="stage_plate" type="box" size="0.03 0.03 0.005" contype="0" conaffinity="0"/>
      <geom name="probe_tip" type="sphere" pos="0 0.01 0" size="0.01" contype="1" conaffinity="0"
            solref="0.0008 1" solimp="0.95 0.95 0.001"/>
      <site name="tip_zone" type="sphere" pos="0 0.02 0" size="0.004"/>
    </body>
    <body name="sample" pos="0 0.065 0.1">
      <joint name="sample_slide" type="slide" axis="0 1 0" stiffness="800" damping="8.0" range="0 0.08"/>
      <inertial pos="0 0.02 0" mass="0.7" diaginertia="0.0005 0.0005 0.0005"/>
      <geom name="sample_surface" type="box" pos="0 0.02 0" size="0.04 0.02 0.04" contype="0" conaffinity="1"/>
    </body>
    <camera name="overview" pos="0.5 0.05 0.1" xyaxes="0 1 0 0 0 1"/>
  </worldbody>
  <actuator>
    <motor name="stage_motor" joint="linear_stage" ctrlrange="-50 50"/>
  </actuator>
  <sensor>
    <touch name="tip_touch" site="tip_zone"/>
  </sensor>
</mujoco>
