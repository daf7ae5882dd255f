# A skill and its parameter vector Θ ∈ [-1, 1]^n (the names say which θ is which), and the digest of
# the sender's skill configuration and cell (celebi.skills.Skill.digest: what turns Θ into a path).
# In MODE_SKILL the robot plans its own skill and refuses a request whose non-empty digest is not
# its skill's; in MODE_WAYPOINTS the skill is the record of which Θ the waypoints are the path of.
string skill
string[] names
float64[] theta
string config_digest
