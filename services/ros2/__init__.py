"""ROS 2 mode: our services speaking ROS 2's messages on ``rmw_zenoh``'s keys.

wire.py     CDR by ``rosbags``, ``rmw_zenoh``'s attachment by ``zenoh.ext``, entity GIDs
convert.py  our messages as ROS 2 messages (Twist, Odometry, …) and back

The key expressions, the liveliness tokens and the type table are the wire contract's
(``protocols.ros2``).
"""
