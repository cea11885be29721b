from maxent_client._proto.maxent.v1 import common_pb2 as _common_pb2
from google.protobuf.internal import containers as _containers
from google.protobuf import descriptor as _descriptor
from google.protobuf import message as _message
from typing import ClassVar as _ClassVar, Iterable as _Iterable, Mapping as _Mapping, Optional as _Optional, Union as _Union

DESCRIPTOR: _descriptor.FileDescriptor

class CreateSessionRequest(_message.Message):
    __slots__ = ("env_id", "kwargs_json", "num_envs", "seed", "render")
    ENV_ID_FIELD_NUMBER: _ClassVar[int]
    KWARGS_JSON_FIELD_NUMBER: _ClassVar[int]
    NUM_ENVS_FIELD_NUMBER: _ClassVar[int]
    SEED_FIELD_NUMBER: _ClassVar[int]
    RENDER_FIELD_NUMBER: _ClassVar[int]
    env_id: str
    kwargs_json: str
    num_envs: int
    seed: int
    render: bool
    def __init__(self, env_id: _Optional[str] = ..., kwargs_json: _Optional[str] = ..., num_envs: _Optional[int] = ..., seed: _Optional[int] = ..., render: bool = ...) -> None: ...

class EnvSessionSpec(_message.Message):
    __slots__ = ("session_id", "env_id", "num_envs", "observation_space", "action_space", "max_episode_steps", "host")
    SESSION_ID_FIELD_NUMBER: _ClassVar[int]
    ENV_ID_FIELD_NUMBER: _ClassVar[int]
    NUM_ENVS_FIELD_NUMBER: _ClassVar[int]
    OBSERVATION_SPACE_FIELD_NUMBER: _ClassVar[int]
    ACTION_SPACE_FIELD_NUMBER: _ClassVar[int]
    MAX_EPISODE_STEPS_FIELD_NUMBER: _ClassVar[int]
    HOST_FIELD_NUMBER: _ClassVar[int]
    session_id: str
    env_id: str
    num_envs: int
    observation_space: _common_pb2.Space
    action_space: _common_pb2.Space
    max_episode_steps: int
    host: str
    def __init__(self, session_id: _Optional[str] = ..., env_id: _Optional[str] = ..., num_envs: _Optional[int] = ..., observation_space: _Optional[_Union[_common_pb2.Space, _Mapping]] = ..., action_space: _Optional[_Union[_common_pb2.Space, _Mapping]] = ..., max_episode_steps: _Optional[int] = ..., host: _Optional[str] = ...) -> None: ...

class EnvResetRequest(_message.Message):
    __slots__ = ("session_id", "seeds")
    SESSION_ID_FIELD_NUMBER: _ClassVar[int]
    SEEDS_FIELD_NUMBER: _ClassVar[int]
    session_id: str
    seeds: _containers.RepeatedScalarFieldContainer[int]
    def __init__(self, session_id: _Optional[str] = ..., seeds: _Optional[_Iterable[int]] = ...) -> None: ...

class EnvResetResponse(_message.Message):
    __slots__ = ("obs",)
    OBS_FIELD_NUMBER: _ClassVar[int]
    obs: bytes
    def __init__(self, obs: _Optional[bytes] = ...) -> None: ...

class EnvStepRequest(_message.Message):
    __slots__ = ("session_id", "actions")
    SESSION_ID_FIELD_NUMBER: _ClassVar[int]
    ACTIONS_FIELD_NUMBER: _ClassVar[int]
    session_id: str
    actions: bytes
    def __init__(self, session_id: _Optional[str] = ..., actions: _Optional[bytes] = ...) -> None: ...

class EnvStepResponse(_message.Message):
    __slots__ = ("obs", "rewards", "terminated", "truncated", "final_obs")
    OBS_FIELD_NUMBER: _ClassVar[int]
    REWARDS_FIELD_NUMBER: _ClassVar[int]
    TERMINATED_FIELD_NUMBER: _ClassVar[int]
    TRUNCATED_FIELD_NUMBER: _ClassVar[int]
    FINAL_OBS_FIELD_NUMBER: _ClassVar[int]
    obs: bytes
    rewards: bytes
    terminated: bytes
    truncated: bytes
    final_obs: bytes
    def __init__(self, obs: _Optional[bytes] = ..., rewards: _Optional[bytes] = ..., terminated: _Optional[bytes] = ..., truncated: _Optional[bytes] = ..., final_obs: _Optional[bytes] = ...) -> None: ...

class EnvStepReply(_message.Message):
    __slots__ = ("response", "code", "message")
    RESPONSE_FIELD_NUMBER: _ClassVar[int]
    CODE_FIELD_NUMBER: _ClassVar[int]
    MESSAGE_FIELD_NUMBER: _ClassVar[int]
    response: EnvStepResponse
    code: int
    message: str
    def __init__(self, response: _Optional[_Union[EnvStepResponse, _Mapping]] = ..., code: _Optional[int] = ..., message: _Optional[str] = ...) -> None: ...

class EnvRenderRequest(_message.Message):
    __slots__ = ("session_id", "index")
    SESSION_ID_FIELD_NUMBER: _ClassVar[int]
    INDEX_FIELD_NUMBER: _ClassVar[int]
    session_id: str
    index: int
    def __init__(self, session_id: _Optional[str] = ..., index: _Optional[int] = ...) -> None: ...

class EnvFrame(_message.Message):
    __slots__ = ("width", "height", "rgb")
    WIDTH_FIELD_NUMBER: _ClassVar[int]
    HEIGHT_FIELD_NUMBER: _ClassVar[int]
    RGB_FIELD_NUMBER: _ClassVar[int]
    width: int
    height: int
    rgb: bytes
    def __init__(self, width: _Optional[int] = ..., height: _Optional[int] = ..., rgb: _Optional[bytes] = ...) -> None: ...

class CloseSessionRequest(_message.Message):
    __slots__ = ("session_id",)
    SESSION_ID_FIELD_NUMBER: _ClassVar[int]
    session_id: str
    def __init__(self, session_id: _Optional[str] = ...) -> None: ...

class CloseSessionResponse(_message.Message):
    __slots__ = ()
    def __init__(self) -> None: ...
