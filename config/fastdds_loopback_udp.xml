<?xml version="1.0" encoding="UTF-8"?>
<!--
  kinova_torque_ctrl's default Fast DDS profile: UDPv4 on 127.0.0.1 only; no shared memory,
  no multicast, no other interface.

  Why: a SIGKILLed peer can leave Fast DDS's shared-memory port locked, and other processes'
  publish() then blocks for up to 1 s (measured: 12 stalls > 50 ms in 60 kills with shared
  memory, none with this profile); rmw_fastrtps with ROS_AUTOMATIC_DISCOVERY_RANGE=LOCALHOST
  adds shared memory and a UDP transport bound to every interface on top of any profile.
  So the nodes load this file (FASTRTPS_DEFAULT_PROFILES_FILE, the variable Fast DDS 2.14
  reads) and run with the range SYSTEM_DEFAULT, which leaves the profile as it is: the
  confinement to loopback is this file's. README, "DDS transport", says how to choose another.
-->
<dds xmlns="http://www.eprosima.com/XMLSchemas/fastRTPS_Profiles">
  <profiles>
    <transport_descriptors>
      <transport_descriptor>
        <transport_id>udpv4_loopback</transport_id>
        <type>UDPv4</type>
        <interfaceWhiteList>
          <address>127.0.0.1</address>
        </interfaceWhiteList>
        <!-- participants one host can find through the initial announcements -->
        <maxInitialPeersRange>32</maxInitialPeersRange>
      </transport_descriptor>
    </transport_descriptors>

    <participant profile_name="ktc_udpv4_loopback" is_default_profile="true">
      <rtps>
        <useBuiltinTransports>false</useBuiltinTransports>
        <userTransports>
          <transport_id>udpv4_loopback</transport_id>
        </userTransports>
        <defaultUnicastLocatorList>
          <locator><udpv4><address>127.0.0.1</address></udpv4></locator>
        </defaultUnicastLocatorList>
        <builtin>
          <metatrafficUnicastLocatorList>
            <locator><udpv4><address>127.0.0.1</address></udpv4></locator>
          </metatrafficUnicastLocatorList>
          <initialPeersList>
            <locator><udpv4><address>127.0.0.1</address></udpv4></locator>
          </initialPeersList>
        </builtin>
      </rtps>
    </participant>
  </profiles>
</dds>
