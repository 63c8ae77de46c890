<?xml version="1.0"?>
<package format="2">
  <name>maples_drake_models</name>
  <version>0.1.0</version>
  <description>
    Robot and scene models for maples-drake: a UR5 (ur5/ur5.urdf) and a Franka Emika Panda arm
    (panda/panda.urdf), a Robotiq 2F-85 parallel gripper (gripper/robotiq_2f85.sdf), each written
    from its published parameters, the pick scene of the MAPLES paper (scene/pick_scene.sdf) and
    its free block (scene/block.sdf). Primitive shapes only, so everything loads offline.
  </description>
  <maintainer email="maples-drake@example.com">maples-drake</maintainer>
  <license>BSD-3-Clause</license>
</package>
