<?xml version="1.0" encoding="UTF-8"?>
<!--
  Fast DDS profile that keeps a ROS 2 process on this machine: shared memory, and UDPv4 on
  127.0.0.1 only (an interface allow-list holding loopback alone); no builtin transports, which
  would open UDP on every interface; discovery by unicast to 127.0.0.1 (participants 0-31 of the
  domain on this host), no multicast. Use it with
      export FASTRTPS_DEFAULT_PROFILES_FILE=<this file>
      export ROS_AUTOMATIC_DISCOVERY_RANGE=LOCALHOST
  With LOCALHOST, Jazzy's rmw_fastrtps adds a UDPv4 transport of its own for sending, whose sockets
  bind 0.0.0.0 and each interface on kernel-chosen ports; it sends only to localhost peers, and every
  port peers are told to send to is on 127.0.0.1 (this profile's). scripts/netns-run sets both.
-->
<dds xmlns="http://www.eprosima.com/XMLSchemas/fastRTPS_Profiles">
  <profiles>
    <transport_descriptors>
      <transport_descriptor>
        <transport_id>ledyn_shm</transport_id>
        <type>SHM</type>
      </transport_descriptor>
      <transport_descriptor>
        <transport_id>ledyn_udp_loopback</transport_id>
        <type>UDPv4</type>
        <interfaceWhiteList>
          <address>127.0.0.1</address>
        </interfaceWhiteList>
        <maxInitialPeersRange>32</maxInitialPeersRange>
      </transport_descriptor>
    </transport_descriptors>
    <participant profile_name="ledyn_loopback" is_default_profile="true">
      <rtps>
        <builtin>
          <initialPeersList>
            <locator><udpv4><address>127.0.0.1</address></udpv4></locator>
          </initialPeersList>
          <metatrafficUnicastLocatorList>
            <locator><udpv4><address>127.0.0.1</address></udpv4></locator>
          </metatrafficUnicastLocatorList>
        </builtin>
        <useBuiltinTransports>false</useBuiltinTransports>
        <userTransports>
          <transport_id>ledyn_shm</transport_id>
          <transport_id>ledyn_udp_loopback</transport_id>
        </userTransports>
      </rtps>
    </participant>
  </profiles>
</dds>
