# Reply of robot/reserve and camera/reserve: which client holds the agent (empty: none) and for how
# long its reservation lasts unless renewed.
uint16 VERSION=1
std_msgs/Header header
uint16 version
string agent
string owner
float64 owner_lease_left_s
