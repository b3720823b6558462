<?xml version="1.0" encoding="UTF-8"?>
<!-- Fast DDS profile for the cbha nodes (env.sh sets FASTRTPS_DEFAULT_PROFILES_FILE to this file).
     Participant lease 3 s, announced every 0.5 s (Fast DDS defaults: 20 s / 3 s): a killed node's
     publishers leave the graph within 3 s, so driver_node's one-commander rule (DUPLICATE_COMMANDER)
     holds a respawned ik_node back for at most that long. Everything else stays at the defaults. -->
<profiles xmlns="http://www.eprosima.com/XMLSchemas/fastRTPS_Profiles">
  <participant profile_name="cbha_participant" is_default_profile="true">
    <rtps>
      <builtin>
        <discovery_config>
          <leaseDuration><sec>3</sec></leaseDuration>
          <leaseAnnouncement><sec>0</sec><nanosec>500000000</nanosec></leaseAnnouncement>
        </discovery_config>
      </builtin>
    </rtps>
  </participant>
</profiles>
