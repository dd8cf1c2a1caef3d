<!--
  qpmp elbow6: the Murray-Li-Sastry elbow manipulator with the report's Table 1.1 dimensions
  (l0 = 0.8 m, l1 = 0.8 m, l2 = 0.5 m, T = 0.2 m).

  Joint axes (world frame, theta = 0), as in docs/conventions.md:
    j1  +z  through (0, 0, l0)            j4  +z  through (0, l1+l2, l0)
    j2  -x  through (0, 0, l0)            j5  -x  through (0, l1+l2, l0)
    j3  -x  through (0, l1, l0)           j6  +y  through (0, l1+l2, l0)
  Tool frame (site "tool"): (0, l1+l2+T, l0), identity orientation at theta = 0; its y axis is the
  approach axis.

  Collision geoms (group 3): capsules on the base column and on every moving link. The column is
  two static bodies: its top (column_top, z 0.5-0.8 with the radius), which the upper arm touches
  at its hinge in every configuration (an allowed collision), and the column below (world), which
  the upper arm may not enter: the arm cannot point down through its own column.
  Radii: base column 0.10, shoulder housing 0.08, upper arm 0.06, forearm 0.05, wrist 0.045,
  tool flange 0.04 (its end cap ends at the tool point).

  Limits (the report gives none; values of an industrial arm of ~1.5 m reach, UR10/KUKA KR-class):
    position: j1, j4, j6 +-170 deg; j2 +-135 deg; j3 +-150 deg; j5 +-120 deg.
    velocity (custom numeric "velocity_limit", rad/s): 2.0 for j1-j3, 3.0 for j4-j6.
    acceleration (custom numeric "acceleration_limit", rad/s^2; the retiming's default): twice
    the velocity limit, full speed in 0.5 s: 4.0 for j1-j3, 6.0 for j4-j6.
    effort (custom numeric "effort_limit", N m; for physics execution): a UR10's rated joint
    torques, 330 for j1-j2, 150 for j3, 56 for j4-j6.
  Masses and inertias: MuJoCo's, from the collision capsules at 500 kg/m^3 (an average density of
  a hollow aluminium arm): shoulder housing 3.1 kg, upper arm 5.0 kg, forearm 2.2 kg, wrist and
  flange 1.6 kg.
-->
<mujoco model="elbow6">
  <compiler angle="radian" autolimits="true"/>
  <option gravity="0 0 0"/>

  <custom>
    <numeric name="velocity_limit" data="2.0 2.0 2.0 3.0 3.0 3.0"/>
    <numeric name="acceleration_limit" data="4.0 4.0 4.0 6.0 6.0 6.0"/>
    <numeric name="effort_limit" data="330 330 150 56 56 56"/>
  </custom>

  <default>
    <joint type="hinge" damping="0" armature="0.01"/>
    <geom group="3" contype="0" conaffinity="0" density="500"/>
  </default>

  <worldbody>
    <geom name="base_column" type="capsule" fromto="0 0 0 0 0 0.6" size="0.10" rgba="0.35 0.35 0.4 1"/>
    <body name="column_top">
      <geom name="column_top" type="capsule" fromto="0 0 0.6 0 0 0.7" size="0.10" rgba="0.35 0.35 0.4 1"/>
    </body>
    <body name="link1" pos="0 0 0.8">
      <joint name="j1" axis="0 0 1" range="-2.96705972839 2.96705972839"/>
      <geom name="shoulder" type="capsule" fromto="-0.1 0 0 0.1 0 0" size="0.08" rgba="0.9 0.5 0.1 1"/>
      <body name="link2">
        <joint name="j2" axis="-1 0 0" range="-2.35619449019 2.35619449019"/>
        <geom name="upper_arm" type="capsule" fromto="0 0 0 0 0.8 0" size="0.06" rgba="0.9 0.6 0.2 1"/>
        <body name="link3" pos="0 0.8 0">
          <joint name="j3" axis="-1 0 0" range="-2.61799387799 2.61799387799"/>
          <geom name="forearm" type="capsule" fromto="0 0 0 0 0.5 0" size="0.05" rgba="0.9 0.7 0.3 1"/>
          <body name="link4" pos="0 0.5 0">
            <joint name="j4" axis="0 0 1" range="-2.96705972839 2.96705972839"/>
            <geom name="wrist1" type="capsule" fromto="0 0 -0.05 0 0 0.05" size="0.045" rgba="0.5 0.5 0.6 1"/>
            <body name="link5">
              <joint name="j5" axis="-1 0 0" range="-2.09439510239 2.09439510239"/>
              <geom name="wrist2" type="capsule" fromto="-0.05 0 0 0.05 0 0" size="0.045" rgba="0.5 0.5 0.7 1"/>
              <body name="link6">
                <joint name="j6" axis="0 1 0" range="-2.96705972839 2.96705972839"/>
                <geom name="flange" type="capsule" fromto="0 0 0 0 0.16 0" size="0.04" rgba="0.3 0.3 0.3 1"/>
                <site name="tool" pos="0 0.2 0" size="0.01"/>
              </body>
            </body>
          </body>
        </body>
      </body>
    </body>
  </worldbody>
  <contact>
    <!-- adjacent bodies -->
    <exclude body1="world" body2="column_top"/>
    <exclude body1="world" body2="link1"/>
    <exclude body1="column_top" body2="link1"/>
    <exclude body1="link1" body2="link2"/>
    <exclude body1="link2" body2="link3"/>
    <exclude body1="link3" body2="link4"/>
    <exclude body1="link4" body2="link5"/>
    <exclude body1="link5" body2="link6"/>
    <!-- in contact in all 1000 sampled configurations (seed 0) -->
    <exclude body1="column_top" body2="link2"/>
    <exclude body1="link3" body2="link5"/>
    <exclude body1="link3" body2="link6"/>
    <exclude body1="link4" body2="link6"/>
  </contact>
</mujoco>
