# What one execute-and-measure (or one loop round) measured, against the task's target.
uint16 VERSION=1
std_msgs/Header header
uint16 version
string request_id
string task
uint32 round
float64 loss_m
celebi_msgs/Features features
celebi_msgs/Features target_features
string[] names
float64[] values
