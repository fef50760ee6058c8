<?xml version="1.0"?>
<!-- Test arm for mnn_torch.kinematics.chain: 7 movable joints with non-unit and tilted
     axes (one continuous), a fixed joint mid-chain, a fixed base mount, a tool
     offset, and two side branches off the chain (the chain walk must skip them). -->
<robot name="mixed_axes">
  <link name="world"/>
  <link name="base"/>
  <link name="l1"/>
  <link name="sensor"/>
  <link name="l2"/>
  <link name="side_link"/>
  <link name="l3"/>
  <link name="l3b"/>
  <link name="l4"/>
  <link name="l5"/>
  <link name="l6"/>
  <link name="l7"/>
  <link name="tool"/>
  <joint name="mount" type="fixed">
    <parent link="world"/><child link="base"/>
    <origin xyz="0.1 -0.2 0.05" rpy="0.1 0.2 -0.3"/>
  </joint>
  <joint name="j1" type="revolute">
    <parent link="base"/><child link="l1"/>
    <origin xyz="0 0 0.3" rpy="0 0 0.2"/>
    <axis xyz="0 0 2"/>
    <limit lower="-2.5" upper="2.5" effort="10" velocity="1"/>
  </joint>
  <joint name="sensor_mount" type="fixed">
    <parent link="l1"/><child link="sensor"/>
    <origin xyz="0.05 0.05 0" rpy="0 0 0"/>
  </joint>
  <joint name="j2" type="revolute">
    <parent link="l1"/><child link="l2"/>
    <origin xyz="0.05 0 0.2" rpy="0.3 -0.1 0"/>
    <axis xyz="0 1 1"/>
    <limit lower="-1.8" upper="1.6" effort="10" velocity="1"/>
  </joint>
  <joint name="side_joint" type="revolute">
    <parent link="l2"/><child link="side_link"/>
    <origin xyz="0 0.2 0" rpy="0 0 0"/>
    <axis xyz="1 0 0"/>
    <limit lower="-1" upper="1" effort="10" velocity="1"/>
  </joint>
  <joint name="j3" type="continuous">
    <parent link="l2"/><child link="l3"/>
    <origin xyz="0 0.1 0.25" rpy="-0.2 0 0.4"/>
    <axis xyz="1 0.2 -0.3"/>
  </joint>
  <joint name="mid_fixed" type="fixed">
    <parent link="l3"/><child link="l3b"/>
    <origin xyz="0.02 0.03 0.15" rpy="0.5 0.1 -0.2"/>
  </joint>
  <joint name="j4" type="revolute">
    <parent link="l3b"/><child link="l4"/>
    <origin xyz="0.1 0 0.1" rpy="0 0.3 0"/>
    <axis xyz="0.3 -1 0.1"/>
    <limit lower="-2.9" upper="-0.1" effort="10" velocity="1"/>
  </joint>
  <joint name="j5" type="revolute">
    <parent link="l4"/><child link="l5"/>
    <origin xyz="0 -0.05 0.2" rpy="0.1 0 0.1"/>
    <axis xyz="0 0 -1"/>
    <limit lower="-2.8" upper="2.8" effort="10" velocity="1"/>
  </joint>
  <joint name="j6" type="revolute">
    <parent link="l5"/><child link="l6"/>
    <origin xyz="0.08 0 0" rpy="0 -0.4 0.2"/>
    <axis xyz="1 1 1"/>
    <limit lower="-0.5" upper="3.5" effort="10" velocity="1"/>
  </joint>
  <joint name="j7" type="revolute">
    <parent link="l6"/><child link="l7"/>
    <origin xyz="0 0 0.12" rpy="0.2 0.2 0.2"/>
    <axis xyz="-0.2 0.1 1"/>
    <limit lower="-2.8" upper="2.8" effort="10" velocity="1"/>
  </joint>
  <joint name="tool_offset" type="fixed">
    <parent link="l7"/><child link="tool"/>
    <origin xyz="0.03 -0.02 0.15" rpy="0.3 -0.5 0.7"/>
  </joint>
</robot>
