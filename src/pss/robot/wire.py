"""The wire format of ``pss serve``: msgpack with numpy arrays tagged explicitly, never pickle.

An array travels as ``{"__ndarray__": True, "dtype": "<f4", "shape": [...], "data": <bytes>}``
(openpi's convention). Only boolean, integer and floating dtypes are accepted in either
direction; object, void and other dtypes are refused, so nothing ever falls back to pickle (the
hole lerobot#3047 reported; msgpack-numpy itself unpickles object arrays, which is why this
small codec is ours). Unpacked arrays are read-only views of the message: copy before changing.
"""

from __future__ import annotations

from typing import Any

import msgpack
import numpy as np

from pss.errors import PSSError

_KINDS = set("biuf")


class WireError(PSSError):
    """A message that is not valid PSS wire format."""


def _encode(obj: Any) -> Any:
    if isinstance(obj, np.ndarray):
        if obj.dtype.kind not in _KINDS:
            raise WireError(
                f"arrays of dtype {obj.dtype} cannot be sent (numbers and booleans only)"
            )
        return {
            "__ndarray__": True,
            "dtype": obj.dtype.str,
            "shape": list(obj.shape),
            "data": np.ascontiguousarray(obj).tobytes(),
        }
    if isinstance(obj, np.generic):
        return obj.item()
    raise WireError(f"cannot send a {type(obj).__name__}")


def _decode(obj: dict) -> Any:
    if obj.get("__ndarray__") is True:
        try:
            dt = np.dtype(obj["dtype"])
        except TypeError as e:
            raise WireError(f"unknown array dtype {obj.get('dtype')!r}") from e
        if dt.kind not in _KINDS:
            raise WireError(f"refused an array of dtype {dt} (numbers and booleans only)")
        shape = tuple(int(s) for s in obj["shape"])
        arr = np.frombuffer(obj["data"], dtype=dt)
        if arr.size != int(np.prod(shape)):
            raise WireError(
                f"array data holds {arr.size} values, shape {list(shape)} needs {int(np.prod(shape))}"
            )
        return arr.reshape(shape)
    return obj


def pack(obj: Any) -> bytes:
    return msgpack.packb(obj, default=_encode, use_bin_type=True)


def unpack(data: bytes, max_bytes: int = 64 << 20) -> Any:
    if not isinstance(data, (bytes, bytearray)):
        raise WireError("expected a binary frame")
    if len(data) > max_bytes:
        raise WireError(f"message of {len(data)} bytes exceeds the {max_bytes}-byte limit")
    try:
        return msgpack.unpackb(data, object_hook=_decode, raw=False, strict_map_key=True)
    except WireError:
        raise
    except Exception as e:  # noqa: BLE001 - malformed input of any kind: one line
        raise WireError(f"malformed message ({type(e).__name__}: {e})") from None
