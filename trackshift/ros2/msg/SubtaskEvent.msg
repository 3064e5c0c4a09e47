# A trackshift sub-task event (docs/PROTOCOL.md, section 4, SubtaskEvent).
string env               # the trackshift env id, e.g. "train"
string kind              # "start", "end" or "schedule_done"
uint32 index             # sub-task index (0-based); for schedule_done, the number run
string track             # the sub-task's track ("" for schedule_done)
uint64 steps             # the sub-task's length in training steps
string overrides_json    # the sub-task's world overrides, a JSON object
uint64 at_step           # the env's step counter when the event happened
uint32 count             # number of sub-tasks in the schedule
