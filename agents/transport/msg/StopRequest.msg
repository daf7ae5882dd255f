# Stop the running execution (any, if request_id is empty). The reply is a RobotStatus. Any client may
# stop the robot, owner or not (a stop is safety); client_key says who asked, for the agent's log.
uint16 VERSION=2
std_msgs/Header header
uint16 version
string request_id
string reason
string client_key
