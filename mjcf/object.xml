<!-- Template the scene builder starts the object from. The object is a free body with an explicit
     inertial, a visual mesh and convex collision hulls (added by anchorhoi_sim.model.object). -->
<mujoco model="object">
  <compiler angle="radian" meshdir="assets" autolimits="true"/>
  <default>
    <default class="object">
      <default class="object_visual">
        <geom type="mesh" contype="0" conaffinity="0" group="2" density="0" rgba="0.55 0.6 0.7 1"/>
      </default>
      <default class="object_collision">
        <geom type="mesh" contype="1" conaffinity="1" group="3" condim="3" friction="0.8 0.02 0.001"
              solref="0.01 1" solimp="0.95 0.99 0.001" rgba="0.9 0.5 0.2 0.5"/>
      </default>
    </default>
  </default>
</mujoco>
