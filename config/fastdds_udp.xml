<?xml version="1.0" encoding="UTF-8" ?>
<!--
  umd_rpm's Fast DDS profile, UDPv4 only (Fast DDS 2.14, ROS 2 Jazzy's rmw_fastrtps). Selected with
  UMD_DDS_PROFILE=udp (msg_defs/dds.py) or by pointing FASTRTPS_DEFAULT_PROFILES_FILE at it. docs/deployment.md explains each value.

  Transports: UDPv4 only, shared memory off. Use it where the data must cross the network
  path even between processes of one machine (the two-host test's network namespaces share
  /dev/shm, so Fast DDS would otherwise use shared memory between them). Not with
  ROS_AUTOMATIC_DISCOVERY_RANGE=LOCALHOST: there rmw_fastrtps adds its own shared-memory and
  UDPv4 transports to the profile's.
-->
<dds xmlns="http://www.eprosima.com/XMLSchemas/fastRTPS_Profiles">
  <profiles>
    <transport_descriptors>
      <transport_descriptor>
        <transport_id>umd_udpv4</transport_id>
        <type>UDPv4</type>
      </transport_descriptor>
    </transport_descriptors>
    <participant profile_name="umd_rpm_participant_udp" is_default_profile="true">
      <rtps>
        <userTransports>
          <transport_id>umd_udpv4</transport_id>
        </userTransports>
        <useBuiltinTransports>false</useBuiltinTransports>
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
