<mujoco model="shapes_arm">
  <!-- A test arm with every collision shape qpmp reads: a box pedestal, a sphere shoulder and
       elbow, capsule links and a box hand. Its allowed-collision list is generated
       (qpmp.allowed_collisions.with_contact_section). -->
  <compiler angle="radian"/>
  <custom>
    <numeric name="velocity_limit" data="2 2 2 3 3 3"/>
    <numeric name="acceleration_limit" data="4 4 4 6 6 6"/>
    <numeric name="effort_limit" data="200 200 100 30 30 30"/>
  </custom>
  <default>
    <joint type="hinge" armature="0.01" damping="1"/>
    <geom type="capsule" group="3"/>
  </default>
  <worldbody>
    <geom name="pedestal" type="box" pos="0 0 0.12" size="0.1 0.1 0.12"/>
    <body name="shoulder" pos="0 0 0.35">
      <joint name="j1" axis="0 0 1" range="-3 3"/>
      <geom name="shoulder" type="sphere" size="0.07"/>
      <body name="upper_arm">
        <joint name="j2" axis="0 1 0" range="-2 2"/>
        <geom name="upper_arm" fromto="0.08 0 0 0.33 0 0" size="0.05"/>
        <body name="forearm" pos="0.4 0 0">
          <joint name="j3" axis="0 1 0" range="-2.5 2.5"/>
          <geom name="elbow" type="sphere" size="0.055"/>
          <geom name="forearm" fromto="0.07 0 0 0.35 0 0" size="0.04"/>
          <body name="wrist" pos="0.35 0 0">
            <joint name="j4" axis="1 0 0" range="-3 3"/>
            <joint name="j5" axis="0 1 0" range="-2 2"/>
            <joint name="j6" axis="1 0 0" range="-3 3"/>
            <geom name="hand" type="box" pos="0.075 0 0" size="0.025 0.04 0.02"/>
            <site name="tool" pos="0.12 0 0" xyaxes="0 -1 0 1 0 0"/>
          </body>
        </body>
      </body>
    </body>
  </worldbody>
  <contact>
    <!-- adjacent bodies -->
    <exclude body1="world" body2="shoulder"/>
    <exclude body1="shoulder" body2="upper_arm"/>
    <exclude body1="upper_arm" body2="forearm"/>
    <exclude body1="forearm" body2="wrist"/>
  </contact>
</mujoco>
