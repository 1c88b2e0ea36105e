"""The enemies message: msgpack ``{"v": 1, "enemies": [{"x", "y", "heading", "aperture", "fov_range",
"ring_range", "vx", "vy"}, ...]}`` (only x, y, heading are required; see :func:`decode_enemies`), decoded into an
:class:`EnemyReport`. Bad messages raise :class:`common.wire.WireError`; the bridge drops and counts them."""

from __future__ import annotations

import dataclasses
import math
from collections.abc import Mapping
from typing import Any

import msgpack
import numpy as np

from actors.bridge.config import BridgeConfig
from common.config import WorldConfig
from common.geometry import EnemyState
from common.wire import PROTOCOL_VERSION, WireError

_WORLD = WorldConfig()
ENEMIES_MAX_BYTES = 1 << 16
"""Largest enemies payload accepted (about 500 enemies' worth); bigger ones are dropped as 'oversized'."""


@dataclasses.dataclass(frozen=True)
class EnemyReport:
    """One decoded enemies message."""

    state: EnemyState
    """Positions, headings, apertures and the (shared) FoV and ring ranges."""
    velocity: np.ndarray
    """(M, 2) velocities in m/s, for the controller's anticipation term."""
    widened: bool
    """The enemies gave different ranges; every enemy got the largest (EnemyState holds one of each, and
    overestimating what an enemy sees is the safe side)."""
    stamp: float | None = None
    """The message's 'stamp' (s, the clock of the clouds' header stamps), if it had one."""


def no_enemies(fov_range: float = _WORLD.fov_range, ring_range: float = _WORLD.ring_range) -> EnemyReport:
    """An empty report (nothing known about enemies)."""
    state = EnemyState(np.zeros((0, 2)), np.zeros(0), np.zeros(0), fov_range, ring_range)
    return EnemyReport(state, np.zeros((0, 2)), False)


def enemy_defaults(cfg: BridgeConfig) -> dict[str, Any]:
    """The :func:`decode_enemies` keyword arguments ``cfg`` implies (its defaults for omitted fields)."""
    return {
        "aperture_deg": cfg.enemy_aperture_deg,
        "fov_range": cfg.enemy_fov_range,
        "ring_range": cfg.enemy_ring_range,
        "speed": cfg.enemy_speed,
        "max_enemies": cfg.max_enemies,
    }


def _number(entry: Mapping[str, Any], key: str, index: int, default: float | None = None) -> float:
    if key not in entry:
        if default is None:
            raise WireError("missing_key", f"enemies[{index}] lacks {key!r}")
        return default
    value = entry[key]
    if isinstance(value, bool) or not isinstance(value, (int, float)):
        raise WireError("type", f"enemies[{index}].{key} must be a number, got {type(value).__name__}")
    if not math.isfinite(value):
        raise WireError("non_finite", f"enemies[{index}].{key} is {value}")
    return float(value)


def decode_enemies(
    payload: bytes | bytearray | memoryview,
    *,
    aperture_deg: float = _WORLD.fov_aperture_deg,
    fov_range: float = _WORLD.fov_range,
    ring_range: float = _WORLD.ring_range,
    speed: float = _WORLD.enemy_speed,
    max_enemies: int = 64,
    max_bytes: int = ENEMIES_MAX_BYTES,
) -> EnemyReport:
    """Decode and validate an enemies message; any flaw raises :class:`common.wire.WireError` (``reason``).

    Layout (msgpack map, map frame, SI units, angles in rad)::

        {"v": 1, "stamp": 12.5, "enemies": [{"x": 3.0, "y": 4.0, "heading": 1.57,
                                             "aperture": 1.047, "fov_range": 5.0, "ring_range": 1.5,
                                             "vx": 0.0, "vy": 0.3, "id": "guard-1"}, ...]}

    ``stamp`` is optional (a finite number: the time of the clouds' header stamps the positions belong to).
    Per enemy, x, y and heading are required; ``aperture`` (full sector angle, (0, 2 pi]), ``fov_range`` and
    ``ring_range`` (>= 0) default to the keyword arguments; ``vx``/``vy`` (both or neither) default to
    ``speed`` along the heading. Unknown fields (``id``, ...) are ignored; an empty list means no
    enemy is present.
    """
    if not isinstance(payload, (bytes, bytearray, memoryview)):
        raise WireError("type", f"payload must be bytes, got {type(payload).__name__}")
    if len(payload) > max_bytes:
        raise WireError("oversized", f"enemies payload of {len(payload)} bytes exceeds {max_bytes}")
    try:
        message = msgpack.unpackb(payload, raw=False, strict_map_key=False)
    except Exception as exc:  # msgpack raises several unrelated types (ExtraData, FormatError, ...)
        raise WireError("not_msgpack", f"enemies payload does not unpack: {exc}") from None
    if not isinstance(message, dict):
        raise WireError("not_map", f"enemies message must be a map, got {type(message).__name__}")
    if message.get("v") != PROTOCOL_VERSION:
        raise WireError("version", f"enemies message version {message.get('v')!r}, expected {PROTOCOL_VERSION}")
    if "enemies" not in message:
        raise WireError("missing_key", "enemies message lacks 'enemies'")
    stamp = message.get("stamp")
    if stamp is not None and (isinstance(stamp, bool) or not isinstance(stamp, (int, float)) or not math.isfinite(stamp)):
        raise WireError("type", f"enemies 'stamp' must be a finite number, got {stamp!r}")
    entries = message["enemies"]
    if not isinstance(entries, list):
        raise WireError("type", f"'enemies' must be a list, got {type(entries).__name__}")
    if len(entries) > max_enemies:
        raise WireError("range", f"{len(entries)} enemies exceed the limit of {max_enemies}")
    m = len(entries)
    pos, heading, aperture = np.zeros((m, 2)), np.zeros(m), np.zeros(m)
    velocity, fov, ring = np.zeros((m, 2)), np.zeros(m), np.zeros(m)
    for i, entry in enumerate(entries):
        if not isinstance(entry, dict):
            raise WireError("type", f"enemies[{i}] must be a map, got {type(entry).__name__}")
        pos[i] = _number(entry, "x", i), _number(entry, "y", i)
        heading[i] = _number(entry, "heading", i)
        aperture[i] = _number(entry, "aperture", i, math.radians(aperture_deg))
        fov[i] = _number(entry, "fov_range", i, fov_range)
        ring[i] = _number(entry, "ring_range", i, ring_range)
        if not 0.0 < aperture[i] <= 2 * math.pi:
            raise WireError("range", f"enemies[{i}].aperture {aperture[i]} is outside (0, 2 pi]")
        if fov[i] < 0 or ring[i] < 0:
            raise WireError("range", f"enemies[{i}] has a negative range ({fov[i]}, {ring[i]})")
        if ("vx" in entry) != ("vy" in entry):
            raise WireError("missing_key", f"enemies[{i}] gives only one of 'vx' and 'vy'")
        if "vx" in entry:
            velocity[i] = _number(entry, "vx", i), _number(entry, "vy", i)
        else:
            velocity[i] = speed * math.cos(heading[i]), speed * math.sin(heading[i])
    shared_fov = float(fov.max()) if m else fov_range
    shared_ring = float(ring.max()) if m else ring_range
    widened = bool(m) and (bool(np.any(fov != shared_fov)) or bool(np.any(ring != shared_ring)))
    state = EnemyState(pos, heading, aperture, shared_fov, shared_ring)
    return EnemyReport(state, velocity, widened, None if stamp is None else float(stamp))


def encode_enemies(state: EnemyState, velocity: np.ndarray | None = None, stamp: float | None = None) -> bytes:
    """The enemies message of :func:`decode_enemies` for ``state`` (velocities optional)."""
    entries = []
    for i in range(state.count):
        entry = {
            "x": float(state.pos[i, 0]),
            "y": float(state.pos[i, 1]),
            "heading": float(state.heading[i]),
            "aperture": float(state.aperture[i]),
            "fov_range": float(state.fov_range),
            "ring_range": float(state.ring_range),
        }
        if velocity is not None:
            entry["vx"], entry["vy"] = float(velocity[i, 0]), float(velocity[i, 1])
        entries.append(entry)
    message: dict[str, Any] = {"v": PROTOCOL_VERSION, "enemies": entries}
    if stamp is not None:
        message["stamp"] = float(stamp)
    return msgpack.packb(message, use_bin_type=True)
