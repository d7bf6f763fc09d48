<!-- Template the scene builder starts the human from: compiler settings and default classes.
     Bodies, joints, geoms, sites and actuators are added by anchorhoi_sim.model.human. -->
<mujoco model="human">
  <compiler angle="radian" meshdir="assets" autolimits="true"/>
  <default>
    <default class="human">
      <joint type="hinge" limited="true" armature="0.02" damping="2" frictionloss="0"/>
      <position ctrllimited="true" forcelimited="true"/>
      <default class="visual">
        <geom type="mesh" contype="0" conaffinity="0" group="2" density="0" rgba="0.82 0.68 0.58 1"/>
      </default>
      <default class="collision">
        <geom type="capsule" contype="1" conaffinity="1" group="3" condim="3" friction="1.0 0.02 0.001"
              solref="0.01 1" solimp="0.95 0.99 0.001" rgba="0.25 0.55 0.85 0.5"/>
      </default>
      <default class="keypoint">
        <site type="sphere" size="0.012" group="4" rgba="1 0.35 0 1"/>
      </default>
      <default class="contact_region">
        <site type="sphere" size="0.03" group="5" rgba="0.1 0.9 0.3 0.4"/>
      </default>
    </default>
  </default>
</mujoco>
