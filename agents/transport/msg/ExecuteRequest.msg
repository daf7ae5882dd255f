# Ask the robot agent to execute a skill at Θ (MODE_SKILL), explicit waypoints (MODE_WAYPOINTS: the
# path of a client's own skill at Θ, as `CelebiClient.skill_request` sends it), or
# to move the tool to its configured camera-clear pose (MODE_CLEAR: out of the camera's view, before
# a capture). The agent validates (version, Θ length and range, finite numbers), plans through hw
# and checks hw safety before anything moves; the reply is an ExecuteAck, the outcome one ExecuteResult.
# plan_only (a dry run): planned, checked and published on robot/trajectory exactly as for a motion,
# then not executed (its result says so, with samples_sent 0).
uint16 VERSION=3
uint8 MODE_SKILL=0
uint8 MODE_WAYPOINTS=1
uint8 MODE_CLEAR=2
std_msgs/Header header
uint16 version
string request_id
string client_key
uint8 mode
celebi_msgs/SkillParams skill
geometry_msgs/PoseArray waypoints
string[] waypoint_stages
float64 translational_speed_mps
float64 rotational_speed_radps
float64 dt_s
bool plan_only
