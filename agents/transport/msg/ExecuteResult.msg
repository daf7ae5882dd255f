# Exactly one per ExecuteRequest, published on robot/result, naming the request's id.
# STATUS_PLANNED: a plan-only request (a dry run) was planned and passed every check; nothing moved.
uint16 VERSION=2
uint8 STATUS_COMPLETED=0
uint8 STATUS_ABORTED=1
uint8 STATUS_REFUSED=2
uint8 STATUS_FAILED=3
uint8 STATUS_PLANNED=4
std_msgs/Header header
uint16 version
string request_id
uint8 status
uint8 refusal
string reason
string[] violations
uint32 samples_sent
uint32 n_samples
float64 duration_s
float64 planned_duration_s
float64 simulated_duration_s
float64 first_motion_delay_s
uint32 late_cycles
float64[] final_q
