<?xml version="1.0" encoding="UTF-8" ?>
<!-- Fast DDS transports for best-effort sensor streams on one machine (a LiDAR driver, cameras and the nodes).
     Use it for every process of the vehicle stack, the drivers included:
         export FASTRTPS_DEFAULT_PROFILES_FILE=$PWD/config/fastdds/sensor_transport.xml
     Why (bench/bench_sensor_transport.py, docs/benchmarks.md): with Fast DDS's defaults a best-effort reader loses
     about a third of 0.56 MB sweeps at 20 Hz. A shared-memory segment of 512 KB cannot hold one sweep, so each goes
     over UDP in 64 KB fragments into a socket buffer of the OS default size (~208 KB), and a sample that loses one
     fragment is lost whole. A 64 MB segment carries every sweep and camera frame through shared memory; the UDP
     buffers (capped by net.core.rmem_max / wmem_max) are for readers on other hosts. -->
<profiles xmlns="http://www.eprosima.com/XMLSchemas/fastRTPS_Profiles">
  <transport_descriptors>
    <transport_descriptor>
      <transport_id>sensor_shm</transport_id>
      <type>SHM</type>
      <segment_size>67108864</segment_size>
      <port_queue_capacity>1024</port_queue_capacity>
    </transport_descriptor>
    <transport_descriptor>
      <transport_id>sensor_udp</transport_id>
      <type>UDPv4</type>
      <sendBufferSize>4194304</sendBufferSize>
      <receiveBufferSize>4194304</receiveBufferSize>
    </transport_descriptor>
  </transport_descriptors>
  <participant profile_name="sensor_transport" is_default_profile="true">
    <rtps>
      <userTransports>
        <transport_id>sensor_shm</transport_id>
        <transport_id>sensor_udp</transport_id>
      </userTransports>
      <useBuiltinTransports>false</useBuiltinTransports>
    </rtps>
  </participant>
</profiles>
