# Reply of robot/status (and robot/stop): a snapshot of the robot agent.
uint16 VERSION=3
std_msgs/Header header
uint16 version
string agent
bool connected
bool ready
bool executing
bool protective_stop
bool emergency_stop
string request_id
float64[] q
string detail
# The client that holds the robot for a sequence of requests (robot/reserve), empty if none, and how
# long its reservation lasts unless renewed.
string owner
float64 owner_lease_left_s
# The joint-state publisher's own account since the agent started: messages published, deadlines
# missed (it was more than a period late, so those samples were skipped, not sent late in a burst),
# and the largest lateness of a message against its deadline.
uint64 joint_states_published
uint64 joint_states_missed
float64 joint_states_max_late_s
