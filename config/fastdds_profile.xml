<?xml version="1.0" encoding="UTF-8"?>
<!--
  Fast DDS participant profile for hill_rig_ros (loaded through
  FASTDDS_DEFAULT_PROFILES_FILE, which scripts/env.sh points at the installed copy,
  <prefix>/share/hill_rig_ros/config/fastdds_profile.xml).

  Why: with Fast DDS defaults (5 initial announcements at 100 ms, then one every 3 s)
  discovery between two processes stalls ~3 s in 20-40 % of starts when an early
  announcement is missed. 20 initial announcements at 100 ms cover the first 2 s of a
  process, and a 0.5 s lease announcement bounds a later miss to 0.5 s; measured: a
  match within 0.25 s in 12/12 starts (shared/NOTES.md). Cost: one small discovery
  packet per participant every 0.5 s, on localhost only.

  Only discovery timing is set here. Which interfaces are used (localhost only by
  default) is ROS_AUTOMATIC_DISCOVERY_RANGE's job, so this profile changes no transport.
-->
<dds xmlns="http://www.eprosima.com">
  <profiles>
    <participant profile_name="hill_rig_ros_participant" is_default_profile="true">
      <rtps>
        <builtin>
          <discovery_config>
            <initialAnnouncements>
              <count>20</count>
              <period>
                <sec>0</sec>
                <nanosec>100000000</nanosec>
              </period>
            </initialAnnouncements>
            <leaseAnnouncement>
              <sec>0</sec>
              <nanosec>500000000</nanosec>
            </leaseAnnouncement>
          </discovery_config>
        </builtin>
      </rtps>
    </participant>
  </profiles>
</dds>
