<!-- Planar 2-link arm for the acnet_jax testbed (envs/testbed.py).
     The arm lies in the horizontal plane (hinge axes along z), so gravity exerts no joint torque.
     No collisions at all: the goal and the obstacle are handled in JAX; geoms here only carry mass
     and give a picture. The obstacle site's pos/size are read by the env (single source of truth). -->
<mujoco model="testbed_arm">
  <compiler angle="radian"/>
  <!-- implicitfast: the velocity servos' damping is integrated implicitly, so stiff gains stay stable -->
  <option timestep="0.01" integrator="implicitfast">
    <flag contact="disable"/>
  </option>
  <default>
    <geom contype="0" conaffinity="0"/>
    <joint type="hinge" axis="0 0 1" damping="0.05" armature="0.005"/>
  </default>
  <worldbody>
    <geom name="base" type="cylinder" size="0.04 0.02" rgba="0.3 0.3 0.3 1"/>
    <site name="obstacle" pos="0 0.3 0" size="0.05" type="sphere" rgba="0.8 0.2 0.2 0.6"/>
    <body name="link1" pos="0 0 0">
      <joint name="shoulder"/>
      <geom name="link1" type="capsule" fromto="0 0 0 0.3 0 0" size="0.02" mass="0.6" rgba="0.2 0.4 0.8 1"/>
      <body name="link2" pos="0.3 0 0">
        <joint name="elbow"/>
        <geom name="link2" type="capsule" fromto="0 0 0 0.3 0 0" size="0.015" mass="0.4" rgba="0.2 0.6 0.8 1"/>
        <site name="ee" pos="0.3 0 0" size="0.01" rgba="1 1 0 1"/>
      </body>
    </body>
    <!-- the moving goal, for pictures only: the env writes mocap_pos every step -->
    <body name="target" mocap="true" pos="0 0.45 0">
      <geom name="target" type="sphere" size="0.02" mass="0.001" rgba="0.1 0.8 0.1 0.5"/>
    </body>
  </worldbody>
  <actuator>
    <!-- velocity servos with torque limits: ctrl = desired joint velocity (rad/s) -->
    <velocity name="shoulder" joint="shoulder" kv="4" ctrlrange="-8 8" forcerange="-6 6"/>
    <velocity name="elbow" joint="elbow" kv="2" ctrlrange="-8 8" forcerange="-3 3"/>
  </actuator>
</mujoco>
