<?xml version="1.0"?>
<package format="3">
  <name>fleet_msgs</name>
  <version>0.1.0</version>
  <description>The fleet's own interfaces: ControllerState (one controller step of a vehicle), ObserverAck (how far an observer holds the run), the Takeoff and Land services and the GoTo action.</description>
  <maintainer email="fleet@example.org">fleet</maintainer>
  <license>Apache-2.0</license>
  <buildtool_depend>ament_cmake</buildtool_depend>
  <buildtool_depend>rosidl_default_generators</buildtool_depend>
  <depend>builtin_interfaces</depend>
  <depend>std_msgs</depend>
  <depend>geometry_msgs</depend>
  <depend>action_msgs</depend>
  <exec_depend>rosidl_default_runtime</exec_depend>
  <member_of_group>rosidl_interface_packages</member_of_group>
  <export><build_type>ament_cmake</build_type></export>
</package>
