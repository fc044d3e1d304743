<?xml version="1.0" encoding="UTF-8"?>
<!--
  facecap's default Fast DDS participant profile (loaded by facecap_common.dds.ensure_dds_profile).

  The built-in shared-memory transport has ~0.5 MB segments: 720x480 and 1080p bgr8 frames
  overflow them (best-effort loses most frames, reliable retries and stalls). This profile gives
  shared memory 64 MiB segments and a 16 MiB message size, and keeps UDPv4 so nodes on other
  hosts are still discovered and reached. See docs/transport.md for the measurements.

  Opt out: FACECAP_DDS_PROFILE=default (Fast DDS defaults), or point FACECAP_DDS_PROFILE /
  FASTRTPS_DEFAULT_PROFILES_FILE at your own file.
-->
<dds xmlns="http://www.eprosima.com/XMLSchemas/fastRTPS_Profiles">
  <profiles>
    <transport_descriptors>
      <transport_descriptor>
        <transport_id>facecap_shm</transport_id>
        <type>SHM</type>
        <segment_size>67108864</segment_size>
        <maxMessageSize>16777216</maxMessageSize>
      </transport_descriptor>
      <transport_descriptor>
        <transport_id>facecap_udp</transport_id>
        <type>UDPv4</type>
      </transport_descriptor>
    </transport_descriptors>

    <participant profile_name="facecap_participant" is_default_profile="true">
      <rtps>
        <userTransports>
          <transport_id>facecap_shm</transport_id>
          <transport_id>facecap_udp</transport_id>
        </userTransports>
        <useBuiltinTransports>false</useBuiltinTransports>
        <!-- A supervised graph restarts nodes: a participant that died (SIGKILL, crash) is
             dropped by the others after 5 s instead of Fast DDS's 20 s, and participants
             re-announce every second instead of every 3 s, so a restarted node (or one whose
             first announcements were lost on a busy machine) is matched within about a
             second. Costs one small discovery datagram per participant pair per second. -->
        <builtin>
          <discovery_config>
            <leaseDuration>
              <sec>5</sec>
            </leaseDuration>
            <leaseAnnouncement>
              <sec>1</sec>
            </leaseAnnouncement>
          </discovery_config>
        </builtin>
      </rtps>
    </participant>

    <!-- Writers heartbeat every 50 ms instead of every 3 s: reliable readers acknowledge
         small messages (camera_info, markers, small test frames) promptly, so a writer that
         waits for acknowledgements (frame_source at rate=max and at the end of a file, the
         player at the end of a bag) is not held for seconds. -->
    <data_writer profile_name="facecap_writer" is_default_profile="true">
      <times>
        <heartbeatPeriod>
          <sec>0</sec>
          <nanosec>50000000</nanosec>
        </heartbeatPeriod>
      </times>
    </data_writer>
  </profiles>
</dds>
