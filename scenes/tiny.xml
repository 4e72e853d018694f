<!-- Generated from scenes/tiny.txt by `python scenes/to_mjcf.py scenes/tiny.txt`; do not edit. -->
<mujoco model="tiny">
  <compiler angle="radian" autolimits="true"/>
  <option timestep="0.125" integrator="Euler" solver="Newton" cone="pyramidal" iterations="2" ls_iterations="4"/>
  <asset>
    <material name="floor" rgba="0.85 0.85 0.8 1"/>
    <material name="wall" rgba="0.25 0.25 0.3 1"/>
    <material name="object" rgba="0.85 0.45 0.1 1"/>
    <material name="robot" rgba="0.1 0.4 0.85 1"/>
  </asset>
  <default>
    <geom contype="1" conaffinity="1" condim="1" friction="0 0 0"/>
  </default>
  <worldbody>
    <light pos="6 5 12" dir="0 0 -1" directional="true"/>
    <geom name="floor" type="plane" pos="6 5 0" size="7 6 0.1" material="floor" group="2" contype="0" conaffinity="0"/>
    <geom name="border0" type="box" pos="-0.5 5 0.5" size="0.5 6 0.5" material="wall"/>
    <geom name="border1" type="box" pos="12.5 5 0.5" size="0.5 6 0.5" material="wall"/>
    <geom name="border2" type="box" pos="6 -0.5 0.5" size="7 0.5 0.5" material="wall"/>
    <geom name="border3" type="box" pos="6 10.5 0.5" size="7 0.5 0.5" material="wall"/>
    <geom name="box0" type="box" pos="6 0.5 0.5" size="6 0.5 0.5" material="wall"/>
    <geom name="box1" type="box" pos="0.5 5.5 0.5" size="0.5 4.5 0.5" material="wall"/>
    <geom name="box2" type="box" pos="11.5 5.5 0.5" size="0.5 4.5 0.5" material="wall"/>
    <geom name="box3" type="box" pos="5.5 6.5 0.5" size="0.5 3.5 0.5" material="wall"/>
    <geom name="box4" type="box" pos="3 9.5 0.5" size="2 0.5 0.5" material="wall"/>
    <geom name="box5" type="box" pos="8.5 9.5 0.5" size="2.5 0.5 0.5" material="wall"/>
    <body name="robot" pos="2.5 5.5 0.5" quat="1 0 0 0">
      <joint name="x" type="slide" axis="1 0 0"/>
      <joint name="y" type="slide" axis="0 1 0"/>
      <joint name="yaw" type="hinge" axis="0 0 1"/>
      <inertial pos="0 0 0" mass="20" diaginertia="2 2 2"/>
      <geom name="robot" type="sphere" size="0.5" material="robot"/>
      <site name="ir0" pos="0.5 0 0" zaxis="1 0 0" size="0.025"/>
      <site name="ir1" pos="0.383022222 0.321393805 0" zaxis="0.766044443 0.64278761 0" size="0.025"/>
      <site name="ir2" pos="0.0868240888 0.492403877 0" zaxis="0.173648178 0.984807753 0" size="0.025"/>
      <site name="ir3" pos="-0.25 0.433012702 0" zaxis="-0.5 0.866025404 0" size="0.025"/>
      <site name="ir4" pos="-0.46984631 0.171010072 0" zaxis="-0.939692621 0.342020143 0" size="0.025"/>
      <site name="ir5" pos="-0.46984631 -0.171010072 0" zaxis="-0.939692621 -0.342020143 0" size="0.025"/>
      <site name="ir6" pos="-0.25 -0.433012702 0" zaxis="-0.5 -0.866025404 0" size="0.025"/>
      <site name="ir7" pos="0.0868240888 -0.492403877 0" zaxis="0.173648178 -0.984807753 0" size="0.025"/>
      <site name="ir8" pos="0.383022222 -0.321393805 0" zaxis="0.766044443 -0.64278761 0" size="0.025"/>
    </body>
  </worldbody>
  <sensor>
    <rangefinder name="ir0" site="ir0" cutoff="6"/>
    <rangefinder name="ir1" site="ir1" cutoff="6"/>
    <rangefinder name="ir2" site="ir2" cutoff="6"/>
    <rangefinder name="ir3" site="ir3" cutoff="6"/>
    <rangefinder name="ir4" site="ir4" cutoff="6"/>
    <rangefinder name="ir5" site="ir5" cutoff="6"/>
    <rangefinder name="ir6" site="ir6" cutoff="6"/>
    <rangefinder name="ir7" site="ir7" cutoff="6"/>
    <rangefinder name="ir8" site="ir8" cutoff="6"/>
  </sensor>
</mujoco>
