from google.protobuf.internal import enum_type_wrapper as _enum_type_wrapper
from google.protobuf import descriptor as _descriptor
from google.protobuf import message as _message
from typing import ClassVar as _ClassVar, Optional as _Optional, Union as _Union

DESCRIPTOR: _descriptor.FileDescriptor

class LearnerState(int, metaclass=_enum_type_wrapper.EnumTypeWrapper):
    __slots__ = ()
    LEARNER_STATE_UNSPECIFIED: _ClassVar[LearnerState]
    LEARNER_STATE_STARTING: _ClassVar[LearnerState]
    LEARNER_STATE_WAITING_FOR_DATA: _ClassVar[LearnerState]
    LEARNER_STATE_WAITING_FOR_REWARD: _ClassVar[LearnerState]
    LEARNER_STATE_TRAINING: _ClassVar[LearnerState]
    LEARNER_STATE_EVALUATING: _ClassVar[LearnerState]
    LEARNER_STATE_DONE: _ClassVar[LearnerState]
    LEARNER_STATE_SERVING: _ClassVar[LearnerState]
LEARNER_STATE_UNSPECIFIED: LearnerState
LEARNER_STATE_STARTING: LearnerState
LEARNER_STATE_WAITING_FOR_DATA: LearnerState
LEARNER_STATE_WAITING_FOR_REWARD: LearnerState
LEARNER_STATE_TRAINING: LearnerState
LEARNER_STATE_EVALUATING: LearnerState
LEARNER_STATE_DONE: LearnerState
LEARNER_STATE_SERVING: LearnerState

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
    state: LearnerState
    updates: int
    target_updates: int
    updates_per_s: float
    policy_version: int
    last_eval_return: float
    policy_lag_mean: float
    env_steps_sampled: int
    uptime_s: float
    pid: int
    def __init__(self, env: _Optional[str] = ..., state: _Optional[_Union[LearnerState, str]] = ..., updates: _Optional[int] = ..., target_updates: _Optional[int] = ..., updates_per_s: _Optional[float] = ..., policy_version: _Optional[int] = ..., last_eval_return: _Optional[float] = ..., policy_lag_mean: _Optional[float] = ..., env_steps_sampled: _Optional[int] = ..., uptime_s: _Optional[float] = ..., pid: _Optional[int] = ...) -> None: ...
