"""The robot's ROS 2 face: ROS 2 topics published on Zenoh the way rmw_zenoh (ROS 2 Jazzy) does.

`rmw` holds rmw_zenoh's wire contract (key expressions, liveliness tokens, attachments, GIDs) and
`messages` the ROS 2 messages in CDR; both are pure (strings and bytes), so they are tested without
a network or a ROS 2 installation. The Zenoh session lives in the bridge process, not here.
"""
