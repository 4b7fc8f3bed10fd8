"""Host batches on the wire (compatibility names for :mod:`contract.wire`'s batch types).

The types (:class:`~contract.messages.DaqAoBatch`, :class:`~contract.messages.DaqAiBatch`,
:class:`~contract.messages.SetpointBatch`) and keys (``device_ao_key``, ``device_ai_key``,
``host_setpoints_key``) live in the contract like every other message; this module keeps the
short helpers the host code uses: :func:`make` (build and validate), :func:`encode`,
:func:`decode_for_key`.
"""

from __future__ import annotations

from typing import Any

from contract import wire
from contract.keys import check_name, device_ai_key, device_ao_key, host_setpoints_key
from contract.messages import DaqAiBatch, DaqAoBatch, SetpointBatch

BatchError = wire.WireError
AO_SCHEMA = DaqAoBatch.schema_id()
AI_SCHEMA = DaqAiBatch.schema_id()
SETPOINT_SCHEMA = SetpointBatch.schema_id()

__all__ = [
    "AI_SCHEMA",
    "AO_SCHEMA",
    "SETPOINT_SCHEMA",
    "BatchError",
    "DaqAiBatch",
    "DaqAoBatch",
    "SetpointBatch",
    "check_name",
    "decode_for_key",
    "device_ai_key",
    "device_ao_key",
    "encode",
    "host_setpoints_key",
    "make",
]


def make(cls: type[wire.Message], **fields: Any) -> Any:
    """Build a batch message and validate it now (an out-of-contract value raises
    WireError here, never on the receiver)."""
    fields.pop("schema", None)
    try:
        msg = cls(**fields)
    except (TypeError, ValueError) as e:
        raise wire.WireError(cls.TYPE, str(e)) from None
    wire.encode(msg)
    return msg


def encode(msg: wire.Message) -> bytes:
    """Compact JSON, validated (:func:`contract.wire.encode`)."""
    return wire.encode(msg)


def decode_for_key(key: str, payload: bytes) -> Any:
    """Decode by key; fleet and device/host name must match the key's."""
    return wire.decode_for_key(key, payload)
