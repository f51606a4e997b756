<?xml version="1.0"?>
<package format="2">
  <name>dexdrake</name>
  <version>0.1.0</version>
  <description>Robot, hand, table and object models of dexdrake (Kuka iiwa 14, Robotiq 3-finger hand).</description>
  <maintainer email="dexdrake@example.com">dexdrake developers</maintainer>
  <license>BSD-3-Clause</license>
</package>
