# Hold the robot for a sequence of requests (a skill, the move to the camera-clear pose and the
# capture; a calibration's pose plan): while it is reserved, execute requests of other clients are
# refused with the owner named; a stop from anyone still stops it. The reservation lasts lease_s
# from now and is renewed by each request of its owner (and by reserving again); it ends when its
# owner releases it (release = true), when the lease runs out, or when the owner's token goes.
# The reply is a RobotStatus (owner, owner_lease_left_s); a robot reserved by another client
# answers with an error naming it.
uint16 VERSION=1
std_msgs/Header header
uint16 version
string client_key
float64 lease_s
bool release
