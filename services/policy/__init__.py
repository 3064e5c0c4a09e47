"""The frozen policy: what a learner's snapshot holds and how to act with it.

The learner builds snapshots with these modules and the evaluator (as well as ``bench/`` and the
CLI) rebuilds and runs them, so the format and the network they share live here, in a package
that is no service: neither service imports the other's. It is not part of ``services.common``,
which every service process loads, the simulator too: a deep policy needs torch, and only the
processes that run a policy should pay for it. It may import ``protocol``, numpy, safetensors and
torch.

- ``observation``: :class:`Observation` and the two state encoders (deviation bins, frame stack).
- ``snapshot``: the snapshot's parts (:class:`PolicyData`) and its weights format.
- ``greedy``: :class:`GreedyPolicy`, a frozen policy rebuilt from a snapshot.
- ``network``: the deep learners' Q-network (imports torch).
"""
