<?xml version="1.0" encoding="UTF-8" ?>
<!--
  Fast DDS settings of `fleet run`'s own process, whose monitor watches the graph for publishers
  the fleet did not start (graph_guard): the nodes' settings (fastdds_profile.xml, whose
  data_writer profile this repeats; test_dds_profile.py holds the two equal), and a participant
  announcement every 0.1 s instead of Fast DDS's 3 s. A new process sends its endpoints only to
  participants it knows of, and it learns of one that was there before it from that one's
  announcements: with 3 s, a new process's publisher was named by the monitor 0.05-2.47 s after
  it was created; with 0.1 s, 0.00-0.38 s (docs/failure-behaviour.md). The node processes keep
  the 3 s: only the watcher needs to be known at once, and each announcement goes to 32 ports.
-->
<profiles xmlns="http://www.eprosima.com/XMLSchemas/fastRTPS_Profiles">
  <data_writer profile_name="fleet_data_writer" is_default_profile="true">
    <times>
      <heartbeatPeriod>
        <sec>0</sec>
        <nanosec>50000000</nanosec>
      </heartbeatPeriod>
    </times>
  </data_writer>
  <participant profile_name="fleet_monitor_participant" is_default_profile="true">
    <rtps>
      <builtin>
        <discovery_config>
          <leaseAnnouncement>
            <sec>0</sec>
            <nanosec>100000000</nanosec>
          </leaseAnnouncement>
        </discovery_config>
      </builtin>
    </rtps>
  </participant>
</profiles>
