cmake_minimum_required(VERSION 3.8)
project(fleet_msgs)
find_package(ament_cmake REQUIRED)
find_package(builtin_interfaces REQUIRED)
find_package(std_msgs REQUIRED)
find_package(geometry_msgs REQUIRED)
find_package(action_msgs REQUIRED)
find_package(rosidl_default_generators REQUIRED)
rosidl_generate_interfaces(${PROJECT_NAME} "msg/ControllerState.msg" "msg/ControllerStateBatch.msg" "msg/ObserverAck.msg"
  "srv/Takeoff.srv" "srv/Land.srv" "action/GoTo.action"
  DEPENDENCIES builtin_interfaces std_msgs geometry_msgs action_msgs)
ament_export_dependencies(rosidl_default_runtime)
ament_package()
