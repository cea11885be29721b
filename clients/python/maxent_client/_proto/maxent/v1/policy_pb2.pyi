from maxent_client._proto.maxent.v1 import common_pb2 as _common_pb2
from google.protobuf.internal import containers as _containers
from google.protobuf import descriptor as _descriptor
from google.protobuf import message as _message
from typing import ClassVar as _ClassVar, Iterable as _Iterable, Mapping as _Mapping, Optional as _Optional, Union as _Union

DESCRIPTOR: _descriptor.FileDescriptor

class ActStreamRequest(_message.Message):
    __slots__ = ("id", "request")
    ID_FIELD_NUMBER: _ClassVar[int]
    REQUEST_FIELD_NUMBER: _ClassVar[int]
    id: int
    request: ActRequest
    def __init__(self, id: _Optional[int] = ..., request: _Optional[_Union[ActRequest, _Mapping]] = ...) -> None: ...

class ActStreamResponse(_message.Message):
    __slots__ = ("id", "response", "code", "message")
    ID_FIELD_NUMBER: _ClassVar[int]
    RESPONSE_FIELD_NUMBER: _ClassVar[int]
    CODE_FIELD_NUMBER: _ClassVar[int]
    MESSAGE_FIELD_NUMBER: _ClassVar[int]
    id: int
    response: ActResponse
    code: int
    message: str
    def __init__(self, id: _Optional[int] = ..., response: _Optional[_Union[ActResponse, _Mapping]] = ..., code: _Optional[int] = ..., message: _Optional[str] = ...) -> None: ...

class ActRequest(_message.Message):
    __slots__ = ("observations", "batch_size", "deterministic")
    OBSERVATIONS_FIELD_NUMBER: _ClassVar[int]
    BATCH_SIZE_FIELD_NUMBER: _ClassVar[int]
    DETERMINISTIC_FIELD_NUMBER: _ClassVar[int]
    observations: _containers.RepeatedScalarFieldContainer[float]
    batch_size: int
    deterministic: bool
    def __init__(self, observations: _Optional[_Iterable[float]] = ..., batch_size: _Optional[int] = ..., deterministic: bool = ...) -> None: ...

class ActResponse(_message.Message):
    __slots__ = ("actions", "log_probs", "policy_version", "action_dim")
    ACTIONS_FIELD_NUMBER: _ClassVar[int]
    LOG_PROBS_FIELD_NUMBER: _ClassVar[int]
    POLICY_VERSION_FIELD_NUMBER: _ClassVar[int]
    ACTION_DIM_FIELD_NUMBER: _ClassVar[int]
    actions: _containers.RepeatedScalarFieldContainer[float]
    log_probs: _containers.RepeatedScalarFieldContainer[float]
    policy_version: int
    action_dim: int
    def __init__(self, actions: _Optional[_Iterable[float]] = ..., log_probs: _Optional[_Iterable[float]] = ..., policy_version: _Optional[int] = ..., action_dim: _Optional[int] = ...) -> None: ...

class GetSpecRequest(_message.Message):
    __slots__ = ()
    def __init__(self) -> None: ...

class PolicySpec(_message.Message):
    __slots__ = ("env_id", "observation_space", "action_space", "policy_version")
    ENV_ID_FIELD_NUMBER: _ClassVar[int]
    OBSERVATION_SPACE_FIELD_NUMBER: _ClassVar[int]
    ACTION_SPACE_FIELD_NUMBER: _ClassVar[int]
    POLICY_VERSION_FIELD_NUMBER: _ClassVar[int]
    env_id: str
    observation_space: _common_pb2.Space
    action_space: _common_pb2.Space
    policy_version: int
    def __init__(self, env_id: _Optional[str] = ..., observation_space: _Optional[_Union[_common_pb2.Space, _Mapping]] = ..., action_space: _Optional[_Union[_common_pb2.Space, _Mapping]] = ..., policy_version: _Optional[int] = ...) -> None: ...

class StreamWeightsRequest(_message.Message):
    __slots__ = ("from_version", "from_epoch")
    FROM_VERSION_FIELD_NUMBER: _ClassVar[int]
    FROM_EPOCH_FIELD_NUMBER: _ClassVar[int]
    from_version: int
    from_epoch: int
    def __init__(self, from_version: _Optional[int] = ..., from_epoch: _Optional[int] = ...) -> None: ...

class PolicyWeights(_message.Message):
    __slots__ = ("version", "safetensors", "epoch")
    VERSION_FIELD_NUMBER: _ClassVar[int]
    SAFETENSORS_FIELD_NUMBER: _ClassVar[int]
    EPOCH_FIELD_NUMBER: _ClassVar[int]
    version: int
    safetensors: bytes
    epoch: int
    def __init__(self, version: _Optional[int] = ..., safetensors: _Optional[bytes] = ..., epoch: _Optional[int] = ...) -> None: ...
