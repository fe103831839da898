"""The wire format of ``pss serve``: msgpack with numpy arrays in openpi's encoding, never pickle.

An array travels as ``{b"__ndarray__": True, b"data": <bytes>, b"dtype": "<f4", b"shape": [...]}``
and a numpy scalar as ``{b"__npgeneric__": True, b"data": <value>, b"dtype": "<i8"}`` -- the
byte-string keys of openpi-client's ``msgpack_numpy``, so openpi clients and servers read PSS's
messages and PSS reads theirs (docs/remote-policies.md). Only boolean, integer and floating
dtypes are accepted in either direction; object, void, complex, string and time dtypes are
refused, so nothing ever falls back to pickle (the hole lerobot#3047 reported; msgpack-numpy
itself unpickles object arrays, which is why this small codec is ours). Unpacked arrays are
read-only views of the message: copy before changing.
"""

from __future__ import annotations

from typing import Any

import msgpack
import numpy as np

from pss.errors import PSSError

_KINDS = set("biuf")
_ND, _NG = b"__ndarray__", b"__npgeneric__"


class WireError(PSSError):
    """A message that is not valid wire format."""


def _check_dtype(dt: np.dtype, sending: bool) -> None:
    if dt.kind not in _KINDS:
        what = "cannot be sent" if sending else "refused"
        raise WireError(f"arrays of dtype {dt} {what} (numbers and booleans only)")


def _encode(obj: Any) -> Any:
    if isinstance(obj, np.ndarray):
        _check_dtype(obj.dtype, True)
        return {
            _ND: True,
            b"data": np.ascontiguousarray(obj).tobytes(),
            b"dtype": obj.dtype.str,
            b"shape": list(obj.shape),
        }
    if isinstance(obj, np.generic):
        _check_dtype(obj.dtype, True)
        return {_NG: True, b"data": obj.item(), b"dtype": obj.dtype.str}
    raise WireError(f"cannot send a {type(obj).__name__}")


def _get(obj: dict, key: bytes) -> Any:
    """openpi's byte-string key, or the same key as text (older PSS peers)."""
    if key in obj:
        return obj[key]
    return obj.get(key.decode())


def _dtype(obj: dict) -> np.dtype:
    raw = _get(obj, b"dtype")
    try:
        dt = np.dtype(raw.decode() if isinstance(raw, bytes) else raw)
    except TypeError as e:
        raise WireError(f"unknown array dtype {raw!r}") from e
    _check_dtype(dt, False)
    return dt


def _decode(obj: dict) -> Any:
    if _get(obj, _ND) is True:
        dt = _dtype(obj)
        try:
            shape = tuple(int(s) for s in _get(obj, b"shape"))
        except (TypeError, ValueError):
            raise WireError("array shape must be a list of integers") from None
        data = _get(obj, b"data")
        if not isinstance(data, (bytes, bytearray)):
            raise WireError("array data must be bytes")
        if len(data) % dt.itemsize:
            raise WireError(f"array data of {len(data)} bytes is not a whole number of {dt}")
        arr = np.frombuffer(data, dtype=dt)
        if arr.size != int(np.prod(shape)):
            raise WireError(
                f"array data holds {arr.size} values, shape {list(shape)} needs {int(np.prod(shape))}"
            )
        return arr.reshape(shape)
    if _get(obj, _NG) is True:
        dt = _dtype(obj)
        return dt.type(_get(obj, b"data"))
    return obj


def pack(obj: Any) -> bytes:
    return msgpack.packb(obj, default=_encode, use_bin_type=True)


def unpack(data: bytes, max_bytes: int = 64 << 20) -> Any:
    if not isinstance(data, (bytes, bytearray)):
        raise WireError("expected a binary frame")
    if len(data) > max_bytes:
        raise WireError(f"message of {len(data)} bytes exceeds the {max_bytes}-byte limit")
    try:
        return msgpack.unpackb(data, object_hook=_decode, raw=False, strict_map_key=False)
    except WireError:
        raise
    except Exception as e:  # noqa: BLE001 - malformed input of any kind: one line
        raise WireError(f"malformed message ({type(e).__name__}: {e})") from None
