# One step of a trackshift env: what its camera image (sensor_msgs/Image, same stamp) does not carry.
# The fields are those of trackshift's Frame message (docs/PROTOCOL.md, section 4).
std_msgs/Header header   # stamp: the env's time since it opened; frame_id: "camera"
string env               # the trackshift env id, e.g. "train"
uint64 seq               # frame number in this env, +1 per new frame
uint64 step              # actions executed in this env so far
uint32 subtask           # index of the current sub-task (0-based)
uint64 episode           # episode index in this env (0-based)
uint64 episode_step      # actions executed in this episode so far
float64 reward           # reward of the action that led to this frame, in [-1, 0.5]
bool line_found          # whether the line's left edge was found in the image
float64 deviation        # the line's left edge column in [0, 100]; NaN when line_found is false
bool terminated          # the line was lost (terminal state)
bool truncated           # the episode was cut (end of an open track, end of a sub-task)
bool first               # first frame of an episode (after a reset)
bool subtask_end         # last frame of a sub-task
int8 applied_action      # the action (0..8) the step applied; -1 on a first frame or when unknown
float64 x                # ground-truth pose of the robot (m, m, rad), for logging only
float64 y
float64 heading
float64 progress         # distance along the track's centre line, m
