# Every landmark a robot's sensor saw at one instant (protocols.messages.LandmarkScan), on the
# robot's `landmarks` topic in ROS 2 mode.

# stamp: when the scan was taken, on the robot's clock; frame_id: the robot's base frame.
std_msgs/Header header

# The robot's count of scans since it started, from 0: a gap is a scan lost on the way.
uint32 seq

pcsa_link_msgs/LandmarkObservation[] observations
