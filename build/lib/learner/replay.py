"""Prioritized experience replay (SPEC section 3), independent of the learner: numpy only.

* :class:`SumTree` -- an array sum tree (plus a min tree) with vectorized batch update and batch search.
* :class:`PrioritizedReplay` -- a ring buffer of fixed-schema items with proportional prioritized sampling
  (Schaul et al. 2016), importance-sampling weights, generation stamps that make priority updates for
  overwritten slots harmless (Ape-X: actors send initial priorities, the learner's updates arrive later), and
  atomic save/load for the learner's ``--save-replay``.
* :class:`SamplesPerInsertLimiter` -- a Reverb-style samples-per-insert rate limiter.

Priorities are stored as ``(|p| + eps) ** alpha``; sampling draws slot i with probability P(i) = p_i / sum p,
and weighs it by ``(N P(i)) ** -beta / max_j (N P(j)) ** -beta`` = ``(p_i / p_min) ** -beta``, so every weight is
in (0, 1]. ``beta`` anneals linearly from ``beta_start`` to ``beta_end`` over ``beta_updates`` calls of
:meth:`PrioritizedReplay.sample` (the learner samples once per update, so calls = updates).
"""

from __future__ import annotations

import dataclasses
import functools
import json
import threading
import zipfile
from collections.abc import Callable, Mapping
from pathlib import Path
from typing import Any, TypeVar

import numpy as np

from common.config import ReplayConfig
from common.files import atomic_write

FieldSpec = Mapping[str, tuple[tuple[int, ...], Any]]
"""Per-item schema: field name -> (shape of one item, dtype or anything ``np.dtype`` accepts)."""

_R = TypeVar("_R")

_FORMAT = "haven-replay"
_FORMAT_VERSION = 1


class ReplayFileError(ValueError):
    """A replay file that is truncated, corrupt, or does not match the config/schema it is loaded with."""


class SumTree:
    """Binary sum tree (and min tree) over ``capacity`` leaves, stored in flat arrays.

    Leaves are padded to the next power of two; padding leaves stay zero and are never found. Node ``n`` has
    children ``2n`` and ``2n + 1``; the root is node 1 and leaf ``i`` is node ``leaves + i``. Parents are
    recomputed from their children (never adjusted by deltas), so sums do not drift over millions of updates.
    """

    def __init__(self, capacity: int) -> None:
        if capacity < 1:
            raise ValueError(f"SumTree capacity must be >= 1, got {capacity}")
        self.capacity = int(capacity)
        self._leaves = 1 << (self.capacity - 1).bit_length()
        self._depth = self._leaves.bit_length() - 1
        self._sum = np.zeros(2 * self._leaves, dtype=np.float64)
        # Min over positive leaves; zero (empty) leaves count as +inf so they never set the minimum.
        self._min = np.full(2 * self._leaves, np.inf, dtype=np.float64)

    @property
    def total(self) -> float:
        """Sum of all leaves."""
        return float(self._sum[1])

    @property
    def min(self) -> float:
        """Smallest positive leaf (``inf`` when every leaf is zero)."""
        return float(self._min[1])

    @property
    def values(self) -> np.ndarray:
        """Read-only view of the ``capacity`` leaf values."""
        view = self._sum[self._leaves : self._leaves + self.capacity]
        view.flags.writeable = False
        return view

    def __getitem__(self, indices: np.ndarray) -> np.ndarray:
        """Leaf values at ``indices`` (a copy)."""
        return self._sum[self._leaves + np.asarray(indices, dtype=np.int64)]

    def update(self, indices: np.ndarray, values: np.ndarray) -> None:
        """Set leaves ``indices`` to ``values`` (finite, >= 0); for a repeated index the last value wins."""
        indices = np.asarray(indices, dtype=np.int64).reshape(-1)
        values = np.asarray(values, dtype=np.float64).reshape(-1)
        if indices.shape != values.shape:
            raise ValueError(f"{indices.size} indices but {values.size} values")
        if indices.size == 0:
            return
        if indices.min() < 0 or indices.max() >= self.capacity:
            raise ValueError(f"leaf index out of range [0, {self.capacity})")
        if not np.all(np.isfinite(values)) or values.min() < 0:
            raise ValueError("sum-tree values must be finite and >= 0")
        # numpy leaves the winner of duplicate fancy assignments unspecified: keep each index's last value.
        unique, last_from_end = np.unique(indices[::-1], return_index=True)
        values = values[::-1][last_from_end]
        nodes = unique + self._leaves
        self._sum[nodes] = values
        self._min[nodes] = np.where(values > 0, values, np.inf)
        for _ in range(self._depth):
            nodes = nodes >> 1  # siblings give repeated parents; they just recompute the same value
            left, right = 2 * nodes, 2 * nodes + 1
            self._sum[nodes] = self._sum[left] + self._sum[right]
            self._min[nodes] = np.minimum(self._min[left], self._min[right])

    def find(self, prefix_sums: np.ndarray) -> np.ndarray:
        """For each ``s`` in ``[0, total)``, the leaf ``i`` with ``sum(leaves[:i]) <= s < sum(leaves[:i+1])``.

        Zero leaves are never returned: an ``s`` at or beyond ``total`` (rounding) yields the last positive
        leaf, and a negative one the first. Raises ValueError when the tree is empty (total 0).
        """
        if not self._sum[1] > 0:
            raise ValueError("cannot search an empty sum tree (total is 0)")
        remaining = np.array(prefix_sums, dtype=np.float64).reshape(-1)
        nodes = np.ones(remaining.shape, dtype=np.int64)
        for _ in range(self._depth):
            left = 2 * nodes
            left_sum = self._sum[left]
            right_sum = self._sum[left + 1]
            # Go right past the left mass, unless the right is empty; always go right of an empty left.
            go_right = (left_sum <= 0) | ((remaining >= left_sum) & (right_sum > 0))
            remaining = np.where(go_right, remaining - left_sum, remaining)
            nodes = left + go_right
        return nodes - self._leaves


def _locked(method: Callable[..., _R]) -> Callable[..., _R]:
    """Run a PrioritizedReplay method under the buffer's lock (the inbox thread adds while the learner samples)."""

    @functools.wraps(method)
    def wrapper(self: PrioritizedReplay, *args: Any, **kwargs: Any) -> _R:
        with self._lock:
            return method(self, *args, **kwargs)

    return wrapper


@dataclasses.dataclass
class Sample:
    """One sampled batch: item copies stacked on axis 0, where they came from, and their IS weights."""

    items: dict[str, np.ndarray]
    """Field name -> (batch, *shape) array (a copy, safe to keep)."""
    indices: np.ndarray
    """(batch,) int64 slots, for :meth:`PrioritizedReplay.update_priorities`."""
    generations: np.ndarray
    """(batch,) int64 generation stamps of those slots at sampling time."""
    weights: np.ndarray
    """(batch,) float32 importance-sampling weights in (0, 1]."""


class PrioritizedReplay:
    """Proportional prioritized replay over a ring buffer of ``cfg.capacity`` fixed-schema items.

    ``fields`` gives each item's shape and dtype (the learner passes the transition schema of SPEC section 4
    without the batch axis). Every random draw comes from ``np.random.default_rng(seed)``, whose state is
    saved with the buffer. Sampling never returns an empty slot: empty slots have zero priority. ``add``,
    ``sample``, ``update_priorities`` and ``save`` take an internal lock, so an inbox thread may add while the
    update loop samples.
    """

    def __init__(self, cfg: ReplayConfig, fields: FieldSpec, seed: int) -> None:
        if cfg.capacity < 1:
            raise ValueError(f"replay capacity must be >= 1, got {cfg.capacity}")
        if not cfg.priority_eps > 0:
            raise ValueError(f"priority_eps must be > 0 so no item gets zero priority, got {cfg.priority_eps}")
        if not cfg.alpha >= 0:
            raise ValueError(f"alpha must be >= 0, got {cfg.alpha}")
        if cfg.beta_updates < 0:
            raise ValueError(f"beta_updates must be >= 0, got {cfg.beta_updates}")
        if not fields:
            raise ValueError("a replay needs at least one field")
        self.cfg = cfg
        self.fields: dict[str, tuple[tuple[int, ...], np.dtype]] = {
            name: (tuple(int(d) for d in shape), np.dtype(dtype)) for name, (shape, dtype) in fields.items()
        }
        # np.zeros maps pages lazily, so a large, mostly empty buffer costs little memory until it fills.
        self._storage = {
            name: np.zeros((cfg.capacity, *shape), dtype=dtype) for name, (shape, dtype) in self.fields.items()
        }
        self._tree = SumTree(cfg.capacity)
        self._generations = np.zeros(cfg.capacity, dtype=np.int64)
        self._rng = np.random.default_rng(seed)
        self._lock = threading.Lock()
        self._cursor = 0
        self._size = 0
        self._max_priority = 1.0
        self.inserted = 0
        """Items ever added (including ones a larger-than-capacity batch skipped)."""
        self.sampled = 0
        """Items ever sampled (batch size times calls)."""
        self.sample_calls = 0
        """Calls of :meth:`sample`; drives beta."""
        self.stale_updates = 0
        """Priority updates ignored because their slot was overwritten after sampling."""
        self.nonfinite_updates = 0
        """Priority updates ignored because the TD error was NaN or infinite."""

    def __len__(self) -> int:
        return self._size

    @property
    def cursor(self) -> int:
        """Slot the next added item goes to."""
        return self._cursor

    @property
    def max_priority(self) -> float:
        """Largest raw priority seen so far (1.0 before any); :meth:`add` uses it when none is given."""
        return self._max_priority

    @property
    def beta(self) -> float:
        """The IS exponent the next :meth:`sample` call uses (linear in :attr:`sample_calls`)."""
        cfg = self.cfg
        progress = 1.0 if cfg.beta_updates == 0 else min(1.0, self.sample_calls / cfg.beta_updates)
        return cfg.beta_start + (cfg.beta_end - cfg.beta_start) * progress

    @property
    def generations(self) -> np.ndarray:
        """Read-only view of the per-slot generation stamps (0 = never written, +1 per write)."""
        view = self._generations.view()
        view.flags.writeable = False
        return view

    @property
    def priorities(self) -> np.ndarray:
        """Read-only view of the per-slot sampling priorities ``(|p| + eps) ** alpha`` (0 = empty)."""
        return self._tree.values

    def _transform(self, raw: np.ndarray) -> np.ndarray:
        with np.errstate(over="ignore", invalid="ignore"):  # callers check isfinite on the result
            return (np.abs(raw) + self.cfg.priority_eps) ** self.cfg.alpha

    @_locked
    def add(self, items: Mapping[str, np.ndarray], priorities: np.ndarray | None = None) -> np.ndarray:
        """Add a stacked batch, overwriting the oldest items; returns the slots written, in row order.

        ``items`` must hold exactly the schema's fields, each shaped (batch, *shape) with the schema's dtype.
        ``priorities`` are raw |TD|-like values (absolute value taken), one per row; None gives every row
        :attr:`max_priority`. A batch larger than the capacity keeps its newest rows (the slots returned are
        theirs). Bad input raises ValueError and leaves the buffer unchanged.
        """
        batch = self._validate_items(items)
        if priorities is None:
            raw = np.full(batch, self._max_priority, dtype=np.float64)
        else:
            try:
                raw = np.asarray(priorities, dtype=np.float64)
            except (TypeError, ValueError) as exc:
                raise ValueError(f"priorities are not numeric: {exc}") from None
            if raw.shape != (batch,):
                raise ValueError(f"priorities have shape {raw.shape}, expected ({batch},)")
            if not np.all(np.isfinite(raw)):
                raise ValueError("priorities must be finite")
        if batch == 0:
            return np.zeros(0, dtype=np.int64)
        stored = self._transform(raw)
        if not np.all(np.isfinite(stored)):
            raise ValueError("priorities overflow once raised to alpha")

        capacity = self.cfg.capacity
        kept = min(batch, capacity)
        start = (self._cursor + batch - kept) % capacity
        slots = (start + np.arange(kept)) % capacity
        # Copy with at most two slice assignments (before and after the wrap): much cheaper than scattering.
        head = min(kept, capacity - start)
        for name, array in items.items():
            newest = array[batch - kept :]
            self._storage[name][start : start + head] = newest[:head]
            self._storage[name][: kept - head] = newest[head:]
        self._generations[slots] += 1
        self._tree.update(slots, stored[batch - kept :])
        self._max_priority = max(self._max_priority, float(np.abs(raw).max()))
        self._cursor = int((self._cursor + batch) % capacity)
        self._size = min(self._size + batch, capacity)
        self.inserted += batch
        return slots

    def _validate_items(self, items: Mapping[str, np.ndarray]) -> int:
        if set(items) != set(self.fields):
            missing = sorted(set(self.fields) - set(items))
            extra = sorted(set(items) - set(self.fields))
            raise ValueError(f"item fields do not match the schema: missing {missing}, unexpected {extra}")
        batch: int | None = None
        for name, (shape, dtype) in self.fields.items():
            array = items[name]
            if not isinstance(array, np.ndarray):
                raise ValueError(f"field {name!r} is a {type(array).__name__}, not an ndarray")
            if array.dtype != dtype:
                raise ValueError(f"field {name!r} has dtype {array.dtype}, expected {dtype}")
            if array.ndim != len(shape) + 1 or array.shape[1:] != shape:
                raise ValueError(f"field {name!r} has shape {array.shape}, expected {('batch', *shape)}")
            if batch is None:
                batch = array.shape[0]
            elif array.shape[0] != batch:
                raise ValueError(f"field {name!r} has {array.shape[0]} rows, other fields {batch}")
        assert batch is not None
        return batch

    @_locked
    def sample(self, batch_size: int) -> Sample:
        """Stratified proportional sample: one uniform draw in each of ``batch_size`` equal slices of the total.

        Draws with replacement, so ``batch_size`` may exceed ``len(self)``.
        Raises ValueError on an empty buffer. Advances :attr:`sample_calls` (and so :attr:`beta`).
        """
        if batch_size < 1:
            raise ValueError(f"batch_size must be >= 1, got {batch_size}")
        if self._size == 0:
            raise ValueError("cannot sample from an empty replay")
        total = self._tree.total
        segment = total / batch_size
        targets = (np.arange(batch_size) + self._rng.random(batch_size)) * segment
        indices = self._tree.find(targets)
        # (N P(i))^-beta / max_j (N P(j))^-beta: N and the total cancel, leaving (p_i / p_min)^-beta.
        weights = (self._tree[indices] / self._tree.min) ** -self.beta
        items = {name: store[indices] for name, store in self._storage.items()}
        self.sample_calls += 1
        self.sampled += batch_size
        return Sample(
            items=items,
            indices=indices,
            generations=self._generations[indices],
            weights=weights.astype(np.float32),
        )

    @_locked
    def update_priorities(self, indices: np.ndarray, generations: np.ndarray, td_errors: np.ndarray) -> int:
        """Set sampled slots' priorities to ``(|td| + eps) ** alpha``; returns how many were applied.

        Entries whose slot was overwritten since sampling (generation changed) are ignored and counted in
        :attr:`stale_updates`; non-finite TD errors are ignored and counted in :attr:`nonfinite_updates`. For a
        slot that appears twice, the last entry wins. Mismatched lengths or out-of-range slots raise ValueError.
        """
        indices = np.asarray(indices)
        generations = np.asarray(generations)
        td = np.asarray(td_errors, dtype=np.float64)
        if indices.ndim != 1 or indices.shape != generations.shape or indices.shape != td.shape:
            raise ValueError(
                f"indices {indices.shape}, generations {generations.shape} and td_errors {td.shape}"
                " must be 1-D and equally long"
            )
        if indices.size == 0:
            return 0
        if not np.issubdtype(indices.dtype, np.integer):
            raise ValueError(f"indices must be integers, got {indices.dtype}")
        if indices.min() < 0 or indices.max() >= self.cfg.capacity:
            raise ValueError(f"slot index out of range [0, {self.cfg.capacity})")
        fresh = self._generations[indices] == generations
        stored = self._transform(td)
        finite = np.isfinite(stored)
        self.stale_updates += int(np.count_nonzero(~fresh))
        self.nonfinite_updates += int(np.count_nonzero(fresh & ~finite))
        keep = fresh & finite
        if not keep.any():
            return 0
        self._tree.update(indices[keep], stored[keep])
        self._max_priority = max(self._max_priority, float(np.abs(td[keep]).max()))
        return int(np.count_nonzero(keep))

    @_locked
    def save(self, path: str | Path) -> None:
        """Write contents, priorities, generations, cursor, counters and RNG state to ``path`` (.npz).

        Atomic: written to a temporary file in the same directory and renamed over ``path``, so a failed or
        interrupted save leaves any previous file intact.
        """
        path = Path(path)
        size = self._size
        meta = {
            "format": _FORMAT,
            "version": _FORMAT_VERSION,
            "capacity": self.cfg.capacity,
            "alpha": self.cfg.alpha,
            "priority_eps": self.cfg.priority_eps,
            "fields": {name: [list(shape), dtype.str] for name, (shape, dtype) in self.fields.items()},
            "size": size,
            "cursor": self._cursor,
            "max_priority": self._max_priority,
            "inserted": self.inserted,
            "sampled": self.sampled,
            "sample_calls": self.sample_calls,
            "stale_updates": self.stale_updates,
            "nonfinite_updates": self.nonfinite_updates,
            "rng": self._rng.bit_generator.state,
        }
        arrays = {
            "meta": np.array(json.dumps(meta)),
            "priorities": np.array(self._tree.values[:size]),
            "generations": self._generations,
        }
        # Only the filled prefix is stored: slots fill in order from 0 and never empty again.
        for name, store in self._storage.items():
            arrays[f"item/{name}"] = store[:size]
        with atomic_write(path) as file:
            np.savez(file, **arrays)

    @classmethod
    def load(cls, path: str | Path, cfg: ReplayConfig, fields: FieldSpec) -> PrioritizedReplay:
        """Rebuild a buffer saved by :meth:`save`; sampling then continues exactly as it would have.

        ``cfg`` must have the saved capacity, alpha and priority_eps and ``fields`` the saved schema (the
        other settings, e.g. beta, may change). Raises ReplayFileError for a truncated, corrupt or mismatched
        file and FileNotFoundError for a missing one.
        """
        path = Path(path)
        replay = cls(cfg, fields, seed=0)
        try:
            archive = np.load(path, allow_pickle=False)
            if not isinstance(archive, np.lib.npyio.NpzFile):
                raise ValueError("a single .npy array, not an .npz archive")
            # Arrays are read (and CRC-checked) one at a time straight into the buffer: no second full copy.
            with archive as npz:
                replay._restore(json.loads(str(npz["meta"][()])), npz)
        except FileNotFoundError:
            raise
        except ReplayFileError as exc:
            raise ReplayFileError(f"{path}: {exc}") from None
        except KeyError as exc:
            raise ReplayFileError(f"{path}: missing entry {exc}") from None
        except (OSError, EOFError, zipfile.BadZipFile, AttributeError, TypeError, ValueError) as exc:
            raise ReplayFileError(f"{path}: not a valid replay file ({type(exc).__name__}: {exc})") from None
        return replay

    def _restore(self, meta: dict[str, Any], arrays: Mapping[str, np.ndarray]) -> None:
        if meta.get("format") != _FORMAT or meta.get("version") != _FORMAT_VERSION:
            found = f"{meta.get('format')!r} v{meta.get('version')!r}"
            raise ReplayFileError(f"not a {_FORMAT} v{_FORMAT_VERSION} file (found {found})")
        for key in ("capacity", "alpha", "priority_eps"):
            if meta[key] != getattr(self.cfg, key):
                raise ReplayFileError(f"saved with {key}={meta[key]!r}, but the config has {getattr(self.cfg, key)!r}")
        schema = {name: [list(shape), dtype.str] for name, (shape, dtype) in self.fields.items()}
        if meta["fields"] != schema:
            raise ReplayFileError(f"saved item schema {meta['fields']} differs from {schema}")
        capacity = self.cfg.capacity
        size, cursor = int(meta["size"]), int(meta["cursor"])
        if not (0 <= size <= capacity and 0 <= cursor < capacity and (size == capacity or cursor == size)):
            raise ReplayFileError(f"inconsistent size {size} / cursor {cursor} for capacity {capacity}")
        priorities = arrays["priorities"]
        generations = arrays["generations"]
        if priorities.shape != (size,) or priorities.dtype != np.float64:
            raise ReplayFileError(f"priorities are {priorities.dtype}{priorities.shape}, expected float64({size},)")
        if not np.all(np.isfinite(priorities)) or (size and priorities.min() <= 0):
            raise ReplayFileError("priorities must be finite and > 0")
        if generations.shape != (capacity,) or generations.dtype != np.int64:
            found = f"{generations.dtype}{generations.shape}"
            raise ReplayFileError(f"generations are {found}, expected int64({capacity},)")
        if np.any(generations[:size] < 1) or np.any(generations[size:] != 0):
            raise ReplayFileError("generation stamps do not match the filled slots")
        for name, (shape, dtype) in self.fields.items():
            stored = arrays[f"item/{name}"]
            if stored.shape != (size, *shape) or stored.dtype != dtype:
                found = f"{stored.dtype}{stored.shape}"
                raise ReplayFileError(f"field {name!r} is {found}, expected {dtype}{(size, *shape)}")
            self._storage[name][:size] = stored
        state = meta["rng"]
        if state.get("bit_generator") != type(self._rng.bit_generator).__name__:
            raise ReplayFileError(f"RNG state is for {state.get('bit_generator')!r}")
        self._rng.bit_generator.state = state
        self._tree.update(np.arange(size), priorities)
        self._generations[:] = generations
        self._size, self._cursor = size, cursor
        max_priority = float(meta["max_priority"])
        if not (np.isfinite(max_priority) and max_priority >= 0):
            raise ReplayFileError(f"max_priority {max_priority} is not finite and >= 0")
        self._max_priority = max_priority
        for counter in ("inserted", "sampled", "sample_calls", "stale_updates", "nonfinite_updates"):
            setattr(self, counter, int(meta[counter]))


class SamplesPerInsertLimiter:
    """Reverb-style rate limiter keeping sampled items near ``ratio`` times inserted items.

    As in Reverb's ``SampleToInsertRatio``: sampling waits until ``min_size`` items have been inserted, and then
    ``diff = ratio * inserts - samples`` must stay within ``ratio * min_size +/- error_buffer``, i.e. samples
    track ``ratio * (inserts - min_size)`` within ``error_buffer``. The relative ``tolerance`` sets
    ``error_buffer = tolerance * ratio * min_size`` (as Acme does), raised to at least ``max(1, ratio)`` (Reverb's
    minimum) so one insert always buys ``ratio`` samples. With batches, both sides can only be blocked at once if
    ``2 * error_buffer < n_samples + ratio * n_inserts``; the learner never blocks inserts, so it never stalls.

    The learner keeps draining Zenoh whatever the limiter says (it never blocks the network thread, and drops
    nothing): it always calls :meth:`on_insert`, and pauses *updates* while :meth:`can_sample` is false.
    :meth:`can_insert` is advisory there (reported in stats; a serial or local actor loop may wait on it).
    """

    def __init__(self, ratio: float, min_size: int, tolerance: float) -> None:
        if not (np.isfinite(ratio) and ratio > 0):
            raise ValueError(f"samples-per-insert ratio must be finite and > 0, got {ratio}")
        if min_size < 0:
            raise ValueError(f"min_size must be >= 0, got {min_size}")
        if not (np.isfinite(tolerance) and tolerance >= 0):
            raise ValueError(f"tolerance must be finite and >= 0, got {tolerance}")
        self.ratio = float(ratio)
        self.min_size = int(min_size)
        self.error_buffer = max(tolerance * self.ratio * self.min_size, self.ratio, 1.0)
        self._min_diff = self.ratio * self.min_size - self.error_buffer
        self._max_diff = self.ratio * self.min_size + self.error_buffer
        self.inserts = 0
        """Items inserted so far."""
        self.samples = 0
        """Items sampled so far."""

    @classmethod
    def from_config(cls, cfg: ReplayConfig) -> SamplesPerInsertLimiter:
        """The limiter ``cfg`` describes (samples_per_insert, min_size, spi_tolerance)."""
        return cls(cfg.samples_per_insert, cfg.min_size, cfg.spi_tolerance)

    def _diff(self) -> float:
        return self.ratio * self.inserts - self.samples

    def can_sample(self, n_samples: int) -> bool:
        """Whether sampling ``n_samples`` items now keeps learning within the allowed lead over acting."""
        return self.inserts >= self.min_size and self._diff() - n_samples >= self._min_diff

    def can_insert(self, n: int) -> bool:
        """Whether inserting ``n`` items now keeps acting within the allowed lead over learning."""
        return self.inserts + n <= self.min_size or self._diff() + self.ratio * n <= self._max_diff

    def on_insert(self, n: int) -> None:
        """Record ``n`` inserted items."""
        if n < 0:
            raise ValueError(f"cannot insert {n} items")
        self.inserts += int(n)

    def on_sample(self, n: int) -> None:
        """Record ``n`` sampled items."""
        if n < 0:
            raise ValueError(f"cannot sample {n} items")
        self.samples += int(n)

    @property
    def samples_per_insert(self) -> float:
        """Observed samples per insert since learning could start: ``samples / (inserts - min_size)``.

        That is the quantity the limiter holds near ``ratio``; 0.0 until more than ``min_size`` inserts.
        """
        after_warmup = self.inserts - self.min_size
        return self.samples / after_warmup if after_warmup > 0 else 0.0
