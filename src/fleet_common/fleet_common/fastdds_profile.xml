<?xml version="1.0" encoding="UTF-8" ?>
<!--
  Fast DDS settings of the fleet's processes: every node, `fleet run` and `fleet bag play`
  (dds_profile.use_fleet_dds_profile sets FASTRTPS_DEFAULT_PROFILES_FILE to this file unless it is
  set already; FLEET_DDS_PROFILE=fastdds leaves Fast DDS on its own defaults). rmw_fastrtps still sets every ROS QoS (reliability,
  history, depth, durability) from the node's code; only what ROS QoS does not cover is here.

  heartbeatPeriod: Fast DDS's default is 3 s. A reliable reader asks for a sample it missed only
  when a heartbeat of the writer tells it what there is to have (a writer whose history is full
  sends one with every sample; the fleet's KEEP_LAST histories never count as full), so a lost
  sample arrives up to a heartbeat period late. Samples are lost when a reader's shared-memory queue overflows while its
  process waits for a core: the bag recorder, which reads every topic of the fleet in one process,
  lost one every ten seconds or so in `make demo`, and the fleet, which may run only 100 ticks
  ahead of its observers, then stood still for 0.4-2.5 s until the sample came
  (docs/performance.md). With 50 ms the sample comes back while the fleet is still within that lag.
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
</profiles>
