"""Python client for maxent's gRPC services.

- :class:`PolicyClient` asks a PolicyService (``maxent serve`` or a learner) for actions.
- :class:`ReplayWriter` ships transitions to a ReplayService (``maxent replay``) in batches.
- :func:`maxent_eval_starts` gives the start states of maxent's in-process evaluation, so a
  Gymnasium rollout can start its episodes exactly where ``maxent train`` evaluated.

The protobuf and gRPC stubs generated from ``proto/proto/maxent/v1/*.proto`` are in
``maxent_client._proto.maxent.v1`` (``common_pb2``, ``policy_pb2``, ``policy_pb2_grpc``, ...).
"""

from maxent_client.policy import ActResult, PolicyClient, PolicySpec, SpaceInfo
from maxent_client.replay import ReplayWriter, TableInfo, replay_info
from maxent_client.rng import Xoshiro256pp, maxent_eval_starts, EVAL_SEED_OFFSET
from maxent_client.channel import target_of

__all__ = [
    "ActResult",
    "PolicyClient",
    "PolicySpec",
    "SpaceInfo",
    "ReplayWriter",
    "TableInfo",
    "replay_info",
    "Xoshiro256pp",
    "maxent_eval_starts",
    "EVAL_SEED_OFFSET",
    "target_of",
]

__version__ = "0.1.0"
