from maxent_client._proto.maxent.v1 import common_pb2 as _common_pb2
from google.protobuf.internal import containers as _containers
from google.protobuf import descriptor as _descriptor
from google.protobuf import message as _message
from typing import ClassVar as _ClassVar, Iterable as _Iterable, Mapping as _Mapping, Optional as _Optional, Union as _Union

DESCRIPTOR: _descriptor.FileDescriptor

class InsertRequest(_message.Message):
    __slots__ = ("table", "batch", "request_id", "timeout_ms", "producer", "epoch", "producer_seq")
    TABLE_FIELD_NUMBER: _ClassVar[int]
    BATCH_FIELD_NUMBER: _ClassVar[int]
    REQUEST_ID_FIELD_NUMBER: _ClassVar[int]
    TIMEOUT_MS_FIELD_NUMBER: _ClassVar[int]
    PRODUCER_FIELD_NUMBER: _ClassVar[int]
    EPOCH_FIELD_NUMBER: _ClassVar[int]
    PRODUCER_SEQ_FIELD_NUMBER: _ClassVar[int]
    table: str
    batch: _common_pb2.TransitionBatch
    request_id: int
    timeout_ms: int
    producer: str
    epoch: int
    producer_seq: int
    def __init__(self, table: _Optional[str] = ..., batch: _Optional[_Union[_common_pb2.TransitionBatch, _Mapping]] = ..., request_id: _Optional[int] = ..., timeout_ms: _Optional[int] = ..., producer: _Optional[str] = ..., epoch: _Optional[int] = ..., producer_seq: _Optional[int] = ...) -> None: ...

class InsertResponse(_message.Message):
    __slots__ = ("request_id", "seq", "inserted", "duplicate")
    REQUEST_ID_FIELD_NUMBER: _ClassVar[int]
    SEQ_FIELD_NUMBER: _ClassVar[int]
    INSERTED_FIELD_NUMBER: _ClassVar[int]
    DUPLICATE_FIELD_NUMBER: _ClassVar[int]
    request_id: int
    seq: int
    inserted: int
    duplicate: bool
    def __init__(self, request_id: _Optional[int] = ..., seq: _Optional[int] = ..., inserted: _Optional[int] = ..., duplicate: bool = ...) -> None: ...

class SampleRequest(_message.Message):
    __slots__ = ("table", "batch_size", "timeout_ms", "newest")
    TABLE_FIELD_NUMBER: _ClassVar[int]
    BATCH_SIZE_FIELD_NUMBER: _ClassVar[int]
    TIMEOUT_MS_FIELD_NUMBER: _ClassVar[int]
    NEWEST_FIELD_NUMBER: _ClassVar[int]
    table: str
    batch_size: int
    timeout_ms: int
    newest: int
    def __init__(self, table: _Optional[str] = ..., batch_size: _Optional[int] = ..., timeout_ms: _Optional[int] = ..., newest: _Optional[int] = ...) -> None: ...

class SampleStreamRequest(_message.Message):
    __slots__ = ("table", "batch_size", "prefetch", "max_batches")
    TABLE_FIELD_NUMBER: _ClassVar[int]
    BATCH_SIZE_FIELD_NUMBER: _ClassVar[int]
    PREFETCH_FIELD_NUMBER: _ClassVar[int]
    MAX_BATCHES_FIELD_NUMBER: _ClassVar[int]
    table: str
    batch_size: int
    prefetch: int
    max_batches: int
    def __init__(self, table: _Optional[str] = ..., batch_size: _Optional[int] = ..., prefetch: _Optional[int] = ..., max_batches: _Optional[int] = ...) -> None: ...

class SampleResponse(_message.Message):
    __slots__ = ("batch", "keys", "probabilities", "weights")
    BATCH_FIELD_NUMBER: _ClassVar[int]
    KEYS_FIELD_NUMBER: _ClassVar[int]
    PROBABILITIES_FIELD_NUMBER: _ClassVar[int]
    WEIGHTS_FIELD_NUMBER: _ClassVar[int]
    batch: _common_pb2.TransitionBatch
    keys: _containers.RepeatedScalarFieldContainer[int]
    probabilities: _containers.RepeatedScalarFieldContainer[float]
    weights: bytes
    def __init__(self, batch: _Optional[_Union[_common_pb2.TransitionBatch, _Mapping]] = ..., keys: _Optional[_Iterable[int]] = ..., probabilities: _Optional[_Iterable[float]] = ..., weights: _Optional[bytes] = ...) -> None: ...

class UpdatePrioritiesRequest(_message.Message):
    __slots__ = ("table", "keys", "priorities", "beta")
    TABLE_FIELD_NUMBER: _ClassVar[int]
    KEYS_FIELD_NUMBER: _ClassVar[int]
    PRIORITIES_FIELD_NUMBER: _ClassVar[int]
    BETA_FIELD_NUMBER: _ClassVar[int]
    table: str
    keys: _containers.RepeatedScalarFieldContainer[int]
    priorities: _containers.RepeatedScalarFieldContainer[float]
    beta: float
    def __init__(self, table: _Optional[str] = ..., keys: _Optional[_Iterable[int]] = ..., priorities: _Optional[_Iterable[float]] = ..., beta: _Optional[float] = ...) -> None: ...

class UpdatePrioritiesResponse(_message.Message):
    __slots__ = ("updated",)
    UPDATED_FIELD_NUMBER: _ClassVar[int]
    updated: int
    def __init__(self, updated: _Optional[int] = ...) -> None: ...

class InfoRequest(_message.Message):
    __slots__ = ()
    def __init__(self) -> None: ...

class RateLimiterInfo(_message.Message):
    __slots__ = ("min_size_to_sample", "samples_per_insert", "min_diff", "max_diff", "current_diff", "insert_waits", "sample_waits", "timeouts")
    MIN_SIZE_TO_SAMPLE_FIELD_NUMBER: _ClassVar[int]
    SAMPLES_PER_INSERT_FIELD_NUMBER: _ClassVar[int]
    MIN_DIFF_FIELD_NUMBER: _ClassVar[int]
    MAX_DIFF_FIELD_NUMBER: _ClassVar[int]
    CURRENT_DIFF_FIELD_NUMBER: _ClassVar[int]
    INSERT_WAITS_FIELD_NUMBER: _ClassVar[int]
    SAMPLE_WAITS_FIELD_NUMBER: _ClassVar[int]
    TIMEOUTS_FIELD_NUMBER: _ClassVar[int]
    min_size_to_sample: int
    samples_per_insert: float
    min_diff: float
    max_diff: float
    current_diff: float
    insert_waits: int
    sample_waits: int
    timeouts: int
    def __init__(self, min_size_to_sample: _Optional[int] = ..., samples_per_insert: _Optional[float] = ..., min_diff: _Optional[float] = ..., max_diff: _Optional[float] = ..., current_diff: _Optional[float] = ..., insert_waits: _Optional[int] = ..., sample_waits: _Optional[int] = ..., timeouts: _Optional[int] = ...) -> None: ...

class TableInfo(_message.Message):
    __slots__ = ("name", "obs_dim", "act_dim", "capacity", "size", "inserted", "sampled", "sampler", "limiter", "episodes", "episode_return_mean", "episode_length_mean", "insert_policy_lag_mean")
    NAME_FIELD_NUMBER: _ClassVar[int]
    OBS_DIM_FIELD_NUMBER: _ClassVar[int]
    ACT_DIM_FIELD_NUMBER: _ClassVar[int]
    CAPACITY_FIELD_NUMBER: _ClassVar[int]
    SIZE_FIELD_NUMBER: _ClassVar[int]
    INSERTED_FIELD_NUMBER: _ClassVar[int]
    SAMPLED_FIELD_NUMBER: _ClassVar[int]
    SAMPLER_FIELD_NUMBER: _ClassVar[int]
    LIMITER_FIELD_NUMBER: _ClassVar[int]
    EPISODES_FIELD_NUMBER: _ClassVar[int]
    EPISODE_RETURN_MEAN_FIELD_NUMBER: _ClassVar[int]
    EPISODE_LENGTH_MEAN_FIELD_NUMBER: _ClassVar[int]
    INSERT_POLICY_LAG_MEAN_FIELD_NUMBER: _ClassVar[int]
    name: str
    obs_dim: int
    act_dim: int
    capacity: int
    size: int
    inserted: int
    sampled: int
    sampler: str
    limiter: RateLimiterInfo
    episodes: int
    episode_return_mean: float
    episode_length_mean: float
    insert_policy_lag_mean: float
    def __init__(self, name: _Optional[str] = ..., obs_dim: _Optional[int] = ..., act_dim: _Optional[int] = ..., capacity: _Optional[int] = ..., size: _Optional[int] = ..., inserted: _Optional[int] = ..., sampled: _Optional[int] = ..., sampler: _Optional[str] = ..., limiter: _Optional[_Union[RateLimiterInfo, _Mapping]] = ..., episodes: _Optional[int] = ..., episode_return_mean: _Optional[float] = ..., episode_length_mean: _Optional[float] = ..., insert_policy_lag_mean: _Optional[float] = ...) -> None: ...

class InfoResponse(_message.Message):
    __slots__ = ("tables", "wal_seq", "last_snapshot_seq")
    TABLES_FIELD_NUMBER: _ClassVar[int]
    WAL_SEQ_FIELD_NUMBER: _ClassVar[int]
    LAST_SNAPSHOT_SEQ_FIELD_NUMBER: _ClassVar[int]
    tables: _containers.RepeatedCompositeFieldContainer[TableInfo]
    wal_seq: int
    last_snapshot_seq: int
    def __init__(self, tables: _Optional[_Iterable[_Union[TableInfo, _Mapping]]] = ..., wal_seq: _Optional[int] = ..., last_snapshot_seq: _Optional[int] = ...) -> None: ...

class CheckpointRequest(_message.Message):
    __slots__ = ()
    def __init__(self) -> None: ...

class CheckpointResponse(_message.Message):
    __slots__ = ("covered_seq", "path")
    COVERED_SEQ_FIELD_NUMBER: _ClassVar[int]
    PATH_FIELD_NUMBER: _ClassVar[int]
    covered_seq: int
    path: str
    def __init__(self, covered_seq: _Optional[int] = ..., path: _Optional[str] = ...) -> None: ...

class SetLimitsRequest(_message.Message):
    __slots__ = ("table", "min_size_to_sample", "samples_per_insert", "error_buffer")
    TABLE_FIELD_NUMBER: _ClassVar[int]
    MIN_SIZE_TO_SAMPLE_FIELD_NUMBER: _ClassVar[int]
    SAMPLES_PER_INSERT_FIELD_NUMBER: _ClassVar[int]
    ERROR_BUFFER_FIELD_NUMBER: _ClassVar[int]
    table: str
    min_size_to_sample: int
    samples_per_insert: float
    error_buffer: float
    def __init__(self, table: _Optional[str] = ..., min_size_to_sample: _Optional[int] = ..., samples_per_insert: _Optional[float] = ..., error_buffer: _Optional[float] = ...) -> None: ...

class SetLimitsResponse(_message.Message):
    __slots__ = ()
    def __init__(self) -> None: ...

class ShmRequest(_message.Message):
    __slots__ = ("insert", "sample", "update_priorities", "info", "checkpoint", "set_limits")
    INSERT_FIELD_NUMBER: _ClassVar[int]
    SAMPLE_FIELD_NUMBER: _ClassVar[int]
    UPDATE_PRIORITIES_FIELD_NUMBER: _ClassVar[int]
    INFO_FIELD_NUMBER: _ClassVar[int]
    CHECKPOINT_FIELD_NUMBER: _ClassVar[int]
    SET_LIMITS_FIELD_NUMBER: _ClassVar[int]
    insert: InsertRequest
    sample: SampleRequest
    update_priorities: UpdatePrioritiesRequest
    info: InfoRequest
    checkpoint: CheckpointRequest
    set_limits: SetLimitsRequest
    def __init__(self, insert: _Optional[_Union[InsertRequest, _Mapping]] = ..., sample: _Optional[_Union[SampleRequest, _Mapping]] = ..., update_priorities: _Optional[_Union[UpdatePrioritiesRequest, _Mapping]] = ..., info: _Optional[_Union[InfoRequest, _Mapping]] = ..., checkpoint: _Optional[_Union[CheckpointRequest, _Mapping]] = ..., set_limits: _Optional[_Union[SetLimitsRequest, _Mapping]] = ...) -> None: ...

class ShmError(_message.Message):
    __slots__ = ("code", "message")
    CODE_FIELD_NUMBER: _ClassVar[int]
    MESSAGE_FIELD_NUMBER: _ClassVar[int]
    code: int
    message: str
    def __init__(self, code: _Optional[int] = ..., message: _Optional[str] = ...) -> None: ...

class ShmResponse(_message.Message):
    __slots__ = ("insert", "sample", "update_priorities", "info", "checkpoint", "set_limits", "error")
    INSERT_FIELD_NUMBER: _ClassVar[int]
    SAMPLE_FIELD_NUMBER: _ClassVar[int]
    UPDATE_PRIORITIES_FIELD_NUMBER: _ClassVar[int]
    INFO_FIELD_NUMBER: _ClassVar[int]
    CHECKPOINT_FIELD_NUMBER: _ClassVar[int]
    SET_LIMITS_FIELD_NUMBER: _ClassVar[int]
    ERROR_FIELD_NUMBER: _ClassVar[int]
    insert: InsertResponse
    sample: SampleResponse
    update_priorities: UpdatePrioritiesResponse
    info: InfoResponse
    checkpoint: CheckpointResponse
    set_limits: SetLimitsResponse
    error: ShmError
    def __init__(self, insert: _Optional[_Union[InsertResponse, _Mapping]] = ..., sample: _Optional[_Union[SampleResponse, _Mapping]] = ..., update_priorities: _Optional[_Union[UpdatePrioritiesResponse, _Mapping]] = ..., info: _Optional[_Union[InfoResponse, _Mapping]] = ..., checkpoint: _Optional[_Union[CheckpointResponse, _Mapping]] = ..., set_limits: _Optional[_Union[SetLimitsResponse, _Mapping]] = ..., error: _Optional[_Union[ShmError, _Mapping]] = ...) -> None: ...
