<?xml version="1.0" encoding="UTF-8" ?>
<!--
  umd_rpm's Fast DDS profile (Fast DDS 2.14, ROS 2 Jazzy's rmw_fastrtps). Every entry point
  loads it unless FASTRTPS_DEFAULT_PROFILES_FILE or FASTDDS_DEFAULT_PROFILES_FILE is set
  (msg_defs/dds.py; UMD_DDS_PROFILE=none opts out). docs/deployment.md explains each value.

  Transports: Fast DDS's built-in ones, but user data (the topics) goes over UDPv4, also
  between processes of one host; discovery may still use shared memory. With shared memory for
  the topics, a node restarted after a crash waited 2-6.7 s for its first data in 2-10 of 40
  restarts per run (most likely the dead process's shared-memory port, which the restarted one
  reuses); over UDP every measured restart resumed within 1.41 s (docs/deployment.md, section 3).
-->
<dds xmlns="http://www.eprosima.com/XMLSchemas/fastRTPS_Profiles">
  <profiles>
    <participant profile_name="umd_rpm_participant" is_default_profile="true">
      <rtps>
        <!-- User data over UDPv4 on any address: Fast DDS expands 0.0.0.0 to the host's
             non-loopback IPv4 addresses (127.0.0.1 when it has none), as for its own default
             UDP locators. No shared-memory ports for the topics (see the header). -->
        <defaultUnicastLocatorList>
          <locator>
            <udpv4>
              <address>0.0.0.0</address>
            </udpv4>
          </locator>
        </defaultUnicastLocatorList>
        <builtin>
          <discovery_config>
            <!-- A restarted process learns of its running peers from their periodic
                 announcements (the Fast DDS default period is 3 s, which made restarted
                 nodes wait up to ~3.5 s for their first message); 0.5 s bounds that wait. -->
            <leaseAnnouncement>
              <sec>0</sec>
              <nanosec>500000000</nanosec>
            </leaseAnnouncement>
            <!-- A participant that stops announcing (SIGKILL, a dead host) is dropped after
                 5 s instead of 20 s. Longer than any link cut the graph is meant to ride
                 through without rediscovery (2 s in the tests). -->
            <leaseDuration>
              <sec>5</sec>
              <nanosec>0</nanosec>
            </leaseDuration>
            <!-- A new participant announces itself 10 times, 50 ms apart (default 5 x 100 ms). -->
            <initialAnnouncements>
              <count>10</count>
              <period>
                <sec>0</sec>
                <nanosec>50000000</nanosec>
              </period>
            </initialAnnouncements>
          </discovery_config>
        </builtin>
      </rtps>
    </participant>
  </profiles>
</dds>
