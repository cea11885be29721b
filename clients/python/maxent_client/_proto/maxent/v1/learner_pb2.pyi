from google.protobuf import descriptor as _descriptor
from google.protobuf import message as _message
from typing import ClassVar as _ClassVar, Optional as _Optional

DESCRIPTOR: _descriptor.FileDescriptor

class LearnerInfoRequest(_message.Message):
    __slots__ = ()
    def __init__(self) -> None: ...

class LearnerInfo(_message.Message):
    __slots__ = ("env", "state", "updates", "target_updates", "updates_per_s", "policy_version", "last_eval_return", "policy_lag_mean", "env_steps_sampled", "uptime_s", "pid")
    ENV_FIELD_NUMBER: _ClassVar[int]
    STATE_FIELD_NUMBER: _ClassVar[int]
    UPDATES_FIELD_NUMBER: _ClassVar[int]
    TARGET_UPDATES_FIELD_NUMBER: _ClassVar[int]
    UPDATES_PER_S_FIELD_NUMBER: _ClassVar[int]
    POLICY_VERSION_FIELD_NUMBER: _ClassVar[int]
    LAST_EVAL_RETURN_FIELD_NUMBER: _ClassVar[int]
    POLICY_LAG_MEAN_FIELD_NUMBER: _ClassVar[int]
    ENV_STEPS_SAMPLED_FIELD_NUMBER: _ClassVar[int]
    UPTIME_S_FIELD_NUMBER: _ClassVar[int]
    PID_FIELD_NUMBER: _ClassVar[int]
    env: str
    state: str
    updates: int
    target_updates: int
    updates_per_s: float
    policy_version: int
    last_eval_return: float
    policy_lag_mean: float
    env_steps_sampled: int
    uptime_s: float
    pid: int
    def __init__(self, env: _Optional[str] = ..., state: _Optional[str] = ..., updates: _Optional[int] = ..., target_updates: _Optional[int] = ..., updates_per_s: _Optional[float] = ..., policy_version: _Optional[int] = ..., last_eval_return: _Optional[float] = ..., policy_lag_mean: _Optional[float] = ..., env_steps_sampled: _Optional[int] = ..., uptime_s: _Optional[float] = ..., pid: _Optional[int] = ...) -> None: ...
