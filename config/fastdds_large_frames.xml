<?xml version="1.0" encoding="UTF-8" ?>
<!--
  Fast DDS profile for cameras with large frames (640x480 and up) on the same machine as the nodes.

  Fast DDS gives each process a 0.5 MB shared-memory segment by default: smaller than one 640x480 bgr8
  frame (0.9 MB), so a best-effort frame that finds the segment still busy is lost (a best-effort reader
  cannot ask again). This profile gives every participant of the process a 16 MB segment (about 17
  such frames, 2.5 of 1920x1080) and keeps UDPv4 for other machines, as Fast DDS's built-in transports do.

  Use it in every process of the camera path (camera driver and place_node at least), before they start:
      export FASTRTPS_DEFAULT_PROFILES_FILE=$(ros2 pkg prefix place_recognition)/share/place_recognition/config/fastdds_large_frames.xml
      export FASTDDS_DEFAULT_PROFILES_FILE=$FASTRTPS_DEFAULT_PROFILES_FILE     # Fast DDS 3 (after Jazzy)
  or: ros2 launch place_recognition place_recognition.launch.py dds_profile:=true
  See docs/ros2.md ("Image QoS") for what it changes, measured.
-->
<dds xmlns="http://www.eprosima.com/XMLSchemas/fastRTPS_Profiles">
  <profiles>
    <transport_descriptors>
      <transport_descriptor>
        <transport_id>place_recognition_shm</transport_id>
        <type>SHM</type>
        <segment_size>16777216</segment_size>
      </transport_descriptor>
      <transport_descriptor>
        <transport_id>place_recognition_udp</transport_id>
        <type>UDPv4</type>
      </transport_descriptor>
    </transport_descriptors>
    <participant profile_name="place_recognition_large_frames" is_default_profile="true">
      <rtps>
        <userTransports>
          <transport_id>place_recognition_shm</transport_id>
          <transport_id>place_recognition_udp</transport_id>
        </userTransports>
        <useBuiltinTransports>false</useBuiltinTransports>
      </rtps>
    </participant>
  </profiles>
</dds>
