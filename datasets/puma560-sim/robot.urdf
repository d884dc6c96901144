<?xml version="1.0"?>
<robot name="puma560">
  <material name="link"><color rgba="0.85 0.55 0.15 1"/></material>
  <material name="joint"><color rgba="0.3 0.3 0.35 1"/></material>
  <link name="world"/>
  <joint name="base_joint" type="fixed"><parent link="world"/><child link="base_link"/><origin xyz="1.0 1.0 0.0" rpy="0.0 -0.0 0.0"/></joint>
  <link name="base_link">
  </link>
  <link name="link1">
    <visual name="joint"><origin xyz="0.0 0.0 0.0" rpy="0.0 -0.0 1.5707963267948966"/><geometry><cylinder radius="0.0604572937919643" length="0.16276963713221157"/></geometry><material name="joint"/></visual>
    <visual name="bone"><origin xyz="0.0 0.0 0.22" rpy="0.0 -0.0 1.5707963267948966"/><geometry><cylinder radius="0.04650561060920331" length="0.44"/></geometry><material name="link"/></visual>
    <collision name="bone"><origin xyz="0.0 0.0 0.22" rpy="0.0 -0.0 1.5707963267948966"/><geometry><cylinder radius="0.04650561060920331" length="0.44"/></geometry></collision>
  </link>
  <link name="link2">
    <visual name="joint"><origin xyz="0.0 0.0 0.0" rpy="0.0 -0.0 1.5707963267948966"/><geometry><cylinder radius="0.0604572937919643" length="0.16276963713221157"/></geometry><material name="joint"/></visual>
    <visual name="bone"><origin xyz="0.21591 0.0 0.0" rpy="0.0 -1.5707963267948966 -3.141592653589793"/><geometry><cylinder radius="0.04650561060920331" length="0.43182"/></geometry><material name="link"/></visual>
    <collision name="bone"><origin xyz="0.21591 0.0 0.0" rpy="0.0 -1.5707963267948966 -3.141592653589793"/><geometry><cylinder radius="0.04650561060920331" length="0.43182"/></geometry></collision>
  </link>
  <link name="link3">
    <visual name="joint"><origin xyz="0.0 0.0 0.0" rpy="0.0 -0.0 1.5707963267948966"/><geometry><cylinder radius="0.0604572937919643" length="0.16276963713221157"/></geometry><material name="joint"/></visual>
    <visual name="bone"><origin xyz="-0.010154999999999999 0.0 0.074545" rpy="-0.13539302014541563 0.0 1.5707963267948966"/><geometry><cylinder radius="0.04650561060920331" length="0.15046702030677686"/></geometry><material name="link"/></visual>
    <collision name="bone"><origin xyz="-0.010154999999999999 0.0 0.074545" rpy="-0.13539302014541563 0.0 1.5707963267948966"/><geometry><cylinder radius="0.04650561060920331" length="0.15046702030677686"/></geometry></collision>
  </link>
  <link name="link4">
    <visual name="joint"><origin xyz="0.0 0.0 0.0" rpy="0.0 -0.0 1.5707963267948966"/><geometry><cylinder radius="0.0604572937919643" length="0.16276963713221157"/></geometry><material name="joint"/></visual>
    <visual name="bone"><origin xyz="0.0 0.0 0.21652500000000002" rpy="0.0 -0.0 1.5707963267948966"/><geometry><cylinder radius="0.04650561060920331" length="0.43305000000000005"/></geometry><material name="link"/></visual>
    <collision name="bone"><origin xyz="0.0 0.0 0.21652500000000002" rpy="0.0 -0.0 1.5707963267948966"/><geometry><cylinder radius="0.04650561060920331" length="0.43305000000000005"/></geometry></collision>
  </link>
  <link name="link5">
    <visual name="joint"><origin xyz="0.0 0.0 0.0" rpy="0.0 -0.0 1.5707963267948966"/><geometry><cylinder radius="0.0604572937919643" length="0.16276963713221157"/></geometry><material name="joint"/></visual>
  </link>
  <link name="flange">
    <visual name="joint"><origin xyz="0.0 0.0 0.0" rpy="0.0 -0.0 1.5707963267948966"/><geometry><cylinder radius="0.0604572937919643" length="0.16276963713221157"/></geometry><material name="joint"/></visual>
  </link>
  <joint name="q1" type="revolute"><parent link="base_link"/><child link="link1"/><origin xyz="0.0 0.0 0.0" rpy="0.0 -0.0 0.0"/><axis xyz="0.0 0.0 1.0"/><limit lower="-2.792526803190927" upper="2.792526803190927" effort="100" velocity="1"/></joint>
  <joint name="q2" type="revolute"><parent link="link1"/><child link="link2"/><origin xyz="0.0 0.0 0.44" rpy="-1.5707963267948966 -0.0 0.0"/><axis xyz="0.0 0.0 1.0"/><limit lower="-3.9269908169872414" upper="0.7853981633974483" effort="100" velocity="1"/></joint>
  <joint name="q3" type="revolute"><parent link="link2"/><child link="link3"/><origin xyz="0.43182 0.0 0.0" rpy="0.0 -0.0 0.0"/><axis xyz="0.0 0.0 1.0"/><limit lower="-0.7853981633974483" upper="3.9269908169872414" effort="100" velocity="1"/></joint>
  <joint name="q4" type="revolute"><parent link="link3"/><child link="link4"/><origin xyz="-0.020309999999999998 0.0 0.14909" rpy="1.5707963267948966 -0.0 0.0"/><axis xyz="0.0 0.0 1.0"/><limit lower="-1.9198621771937625" upper="2.9670597283903604" effort="100" velocity="1"/></joint>
  <joint name="q5" type="revolute"><parent link="link4"/><child link="link5"/><origin xyz="0.0 0.0 0.43305000000000005" rpy="-1.5707963267948966 -0.0 0.0"/><axis xyz="0.0 0.0 1.0"/><limit lower="-1.7453292519943295" upper="1.7453292519943295" effort="100" velocity="1"/></joint>
  <joint name="q6" type="revolute"><parent link="link5"/><child link="flange"/><origin xyz="0.0 0.0 0.0" rpy="1.5707963267948966 -0.0 0.0"/><axis xyz="0.0 0.0 1.0"/><limit lower="-4.642575810304916" upper="4.642575810304916" effort="100" velocity="1"/></joint>
  <link name="tool0">
    <visual name="tool"><origin xyz="0 0 0" rpy="0 0 0"/><geometry><box size="0.04650561060920331 0.04650561060920331 0.04650561060920331"/></geometry><material name="joint"/></visual>
  </link>
  <joint name="tool_joint" type="fixed"><parent link="flange"/><child link="tool0"/><origin xyz="0.0 0.0 0.09484999999999999" rpy="0.0 -0.0 0.0"/></joint>
</robot>
