<?xml version="1.0"?>
<robot name="scara">
  <material name="link"><color rgba="0.85 0.55 0.15 1"/></material>
  <material name="joint"><color rgba="0.3 0.3 0.35 1"/></material>
  <link name="world"/>
  <joint name="base_joint" type="fixed"><parent link="world"/><child link="base_link"/><origin xyz="-0.295 -0.5820000000000001 -0.16999999999999993" rpy="3.141592653589793 -0.0 0.0"/></joint>
  <link name="base_link">
  </link>
  <link name="link1">
    <visual name="joint"><origin xyz="0.0 0.0 0.0" rpy="0.0 -0.0 1.5707963267948966"/><geometry><cylinder radius="0.029717999999999998" length="0.08001"/></geometry><material name="joint"/></visual>
    <visual name="bone"><origin xyz="0.1524 0.0 0.0" rpy="0.0 -1.5707963267948966 -3.141592653589793"/><geometry><cylinder radius="0.02286" length="0.3048"/></geometry><material name="link"/></visual>
    <collision name="bone"><origin xyz="0.1524 0.0 0.0" rpy="0.0 -1.5707963267948966 -3.141592653589793"/><geometry><cylinder radius="0.02286" length="0.3048"/></geometry></collision>
  </link>
  <link name="link2">
    <visual name="joint"><origin xyz="0.0 0.0 0.0" rpy="0.0 -0.0 1.5707963267948966"/><geometry><cylinder radius="0.029717999999999998" length="0.08001"/></geometry><material name="joint"/></visual>
    <visual name="bone"><origin xyz="0.2286 0.0 0.0" rpy="0.0 -1.5707963267948966 -3.141592653589793"/><geometry><cylinder radius="0.02286" length="0.4572"/></geometry><material name="link"/></visual>
    <collision name="bone"><origin xyz="0.2286 0.0 0.0" rpy="0.0 -1.5707963267948966 -3.141592653589793"/><geometry><cylinder radius="0.02286" length="0.4572"/></geometry></collision>
  </link>
  <link name="flange">
    <visual name="joint"><origin xyz="0.0 0.0 0.0" rpy="0.0 -0.0 1.5707963267948966"/><geometry><cylinder radius="0.029717999999999998" length="0.08001"/></geometry><material name="joint"/></visual>
  </link>
  <joint name="q1" type="revolute"><parent link="base_link"/><child link="link1"/><origin xyz="0.0 0.0 0.0" rpy="0.0 -0.0 0.0"/><axis xyz="0.0 0.0 1.0"/><limit lower="-2.6179938779914944" upper="2.6179938779914944" effort="100" velocity="1"/></joint>
  <joint name="q2" type="revolute"><parent link="link1"/><child link="link2"/><origin xyz="0.3048 0.0 0.0" rpy="0.0 -0.0 0.0"/><axis xyz="0.0 0.0 1.0"/><limit lower="-2.530727415391778" upper="2.530727415391778" effort="100" velocity="1"/></joint>
  <joint name="q3" type="prismatic"><parent link="link2"/><child link="flange"/><origin xyz="0.4572 0.0 0.0" rpy="3.141592653589793 -0.0 0.0"/><axis xyz="0.0 0.0 1.0"/><limit lower="-0.1" upper="0.1" effort="100" velocity="1"/></joint>
  <link name="tool0">
    <visual name="tool"><origin xyz="0 0 0" rpy="0 0 0"/><geometry><box size="0.02286 0.02286 0.02286"/></geometry><material name="joint"/></visual>
  </link>
  <joint name="tool_joint" type="fixed"><parent link="flange"/><child link="tool0"/><origin xyz="0.0 0.0 0.0" rpy="0.0 -0.0 1.5707963267948966"/></joint>
</robot>
