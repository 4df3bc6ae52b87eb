# One range-bearing measurement of a landmark, as pcsa-link's robot reports it
# (protocols.messages.Observation).

# The landmark's id when the sensor knows it (a barcode, a fiducial); -1 when it does not.
int32 landmark_id

# Metres from the robot's base to the landmark.
float64 range

# Radians from the robot's heading to the landmark, counter-clockwise positive, in (-pi, pi].
float64 bearing
