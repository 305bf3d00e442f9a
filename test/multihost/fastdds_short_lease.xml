<?xml version="1.0" encoding="UTF-8" ?>
<!--
  Test-only Fast DDS profile of the link-cut test (test/multihost/test_multihost_faults.py); not
  for deployments, which use config/fastdds.xml.

  = config/fastdds.xml (the reliable writers' heartbeat 0.2 s; test_multihost_units.py
  checks that the two data_writer profiles agree) plus a default participant profile with a short
  participant lease: 6 s instead of Fast DDS's 20 s, announced every 1 s instead of 3 s. A link cut
  longer than the lease makes the hosts forget each other (and rediscover each other after the
  restore) after 6 s instead of 20 s, so the test's long cuts can be 8 s instead of 23 s and 60 s.
  Any message received from a participant renews its lease (measured: the hosts forget each
  other 5.95-5.98 s after the cut, a 5.5 s cut is survived), so a cut shorter than the lease loses
  nothing. The lease must stay above the short controller-host cut (4 s), which must outlast
  command_hold_s (3 wall s at rate 10) to reach the safe valve.

  Only the lease is set here: locators, transports and initial peers stay rmw_fastrtps's, which
  applies ROS_AUTOMATIC_DISCOVERY_RANGE=LOCALHOST and ROS_STATIC_PEERS on top of this default
  participant profile (the test sniffs the links: unicast to the lab's hosts only).
-->
<profiles xmlns="http://www.eprosima.com/XMLSchemas/fastRTPS_Profiles">
  <participant profile_name="rfgun_test_short_lease" is_default_profile="true">
    <rtps>
      <builtin>
        <discovery_config>
          <leaseDuration>
            <sec>6</sec>
            <nanosec>0</nanosec>
          </leaseDuration>
          <leaseAnnouncement>
            <sec>1</sec>
            <nanosec>0</nanosec>
          </leaseAnnouncement>
        </discovery_config>
      </builtin>
    </rtps>
  </participant>
  <data_writer profile_name="rfgun_writer" is_default_profile="true">
    <times>
      <heartbeatPeriod>
        <sec>0</sec>
        <nanosec>200000000</nanosec>
      </heartbeatPeriod>
    </times>
  </data_writer>
</profiles>
