<?xml version="1.0" encoding="UTF-8" ?>
<!--
  Fast DDS profile of the rfgun_ros nodes, on one host and on several (docs/deployment.md).
  Every node loads it unless FASTRTPS_DEFAULT_PROFILES_FILE is already set (rfgun_ros.nodes.common.run;
  a facility's own profile wins): FASTRTPS_DEFAULT_PROFILES_FILE=<share>/rfgun_ros/config/fastdds.xml.

  Only the reliable writers' heartbeat period changes (Fast DDS default 3 s). A reader
  acknowledges only in answer to a heartbeat, so:
  - several hosts: after a link outage shorter than the participant lease (20 s), or a UDP
    datagram lost in a socket buffer, the reader learns about the gap at the next heartbeat, and
    an in-order reliable reader delivers nothing newer until the gap is repaired. With 3 s the
    controller resumed 0.6-4.7 s after a 5 s cut was restored (docs/faults.md, "Link cuts between
    hosts"); 0.2 s bounds the repair to a fraction of the 1 s control period;
  - every node at its exit waits until its readers acknowledged what it published (nothing
    published is lost); with 3 s that wait was up to 3 s (the plant at the end of every run: 1.7-1.9 s),
    with 0.2 s at most 0.2 s.
  The cost: one small heartbeat datagram per writer and matched reader every 0.2 s while the
  writer has unacknowledged samples (about 15 writers in the graph). Discovery is left to the
  ROS_AUTOMATIC_DISCOVERY_RANGE / ROS_STATIC_PEERS variables.
-->
<profiles xmlns="http://www.eprosima.com/XMLSchemas/fastRTPS_Profiles">
  <data_writer profile_name="rfgun_writer" is_default_profile="true">
    <times>
      <heartbeatPeriod>
        <sec>0</sec>
        <nanosec>200000000</nanosec>
      </heartbeatPeriod>
    </times>
  </data_writer>
</profiles>
