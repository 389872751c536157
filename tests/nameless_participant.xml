<?xml version="1.0" encoding="UTF-8" ?>
<!--
  A peer of tests/test_shared_graph.py: a participant whose ROS node names reach no one.
  rmw_fastrtps sends them on the topic ros_discovery_info and takes that writer's settings
  from the profile named after the topic; in another partition, it matches no reader of the
  fleet. Its other writers do, so to the fleet it is what a plain DDS application writing on a
  ROS topic is, and what a participant whose node names were lost is until they come again.
-->
<profiles xmlns="http://www.eprosima.com/XMLSchemas/fastRTPS_Profiles">
  <data_writer profile_name="ros_discovery_info">
    <qos>
      <partition>
        <names>
          <name>elsewhere</name>
        </names>
      </partition>
    </qos>
  </data_writer>
</profiles>
