# Progress of the running execution (a few per second).
uint16 VERSION=1
std_msgs/Header header
uint16 version
string request_id
uint32 sample_index
uint32 n_samples
float64 elapsed_s
float64 fraction
