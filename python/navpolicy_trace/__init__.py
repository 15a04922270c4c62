"""Record a navpolicy trace from a trainer's evaluation loop (weights/README.md, section 4).

    from navpolicy_trace import TraceRecorder

    recorder = TraceRecorder(config)          # the agent's config.json, as a dict
    ...                                       # in the loop, where the agent steps:
    recorder.step(features=..., odometry=..., goal=..., prev_action=..., episode_start=...,
                  reset=..., odom_input=..., goal_input=..., logits=..., aux_goal=...,
                  hidden=..., value=...)
    recorder.save("trace.safetensors")        # then: policy-tools verify BLOB trace.safetensors
"""

from .recorder import FIELDS, TraceError, TraceRecorder

__all__ = ["FIELDS", "TraceError", "TraceRecorder"]
