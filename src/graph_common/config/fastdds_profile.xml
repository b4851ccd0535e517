<?xml version="1.0" encoding="UTF-8" ?>
<!--
  Fast DDS participant profile for this project, loaded by every node through
  FASTRTPS_DEFAULT_PROFILES_FILE (tools/with_env sets it).

  Why: with the defaults, a 640×480 RGB image (900 KB) on a best-effort
  (sensor-data) topic between two processes on one host lost three frames in
  four here: the shared-memory segment (512 KB) cannot hold one frame, so the
  frame goes out as UDP fragments, and one lost fragment loses the frame.
  A larger segment lets whole frames travel through shared memory.
-->
<profiles xmlns="http://www.eprosima.com/XMLSchemas/fastRTPS_Profiles">
  <transport_descriptors>
    <transport_descriptor>
      <transport_id>shm_large_frames</transport_id>
      <type>SHM</type>
      <segment_size>16777216</segment_size>
    </transport_descriptor>
    <transport_descriptor>
      <transport_id>udp_default</transport_id>
      <type>UDPv4</type>
    </transport_descriptor>
  </transport_descriptors>
  <participant profile_name="rlrobot_participant" is_default_profile="true">
    <rtps>
      <userTransports>
        <transport_id>shm_large_frames</transport_id>
        <transport_id>udp_default</transport_id>
      </userTransports>
      <useBuiltinTransports>false</useBuiltinTransports>
    </rtps>
  </participant>
</profiles>
