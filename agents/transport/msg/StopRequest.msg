# Stop the running execution (any, if request_id is empty). The reply is a RobotStatus.
uint16 VERSION=1
std_msgs/Header header
uint16 version
string request_id
string reason
