"""Prioritized-replay throughput at the learner's real scale: per-op microseconds for add and sample+update.

    python bench/replay.py [--capacity 200000] [--batch 64] [--k 3] [--iters 3000]

Baselines run in the same process: a plain ring-buffer copy for add (no tree, no validation) and uniform
sampling (random slots, the same gather) for sample, so the ratios show what the priority machinery costs.
"""

from __future__ import annotations

import argparse
import dataclasses
import time
from collections.abc import Callable

import numpy as np

from common.config import ReplayConfig
from learner.replay import PrioritizedReplay


def transition_fields(k: int) -> dict[str, tuple[tuple[int, ...], np.dtype]]:
    """The transition schema of SPEC section 4 without the batch axis."""
    obs = ((9, k, 16), np.dtype("<f4"))
    return {
        "obs": obs,
        "obs_mask": ((9,), np.dtype("u1")),
        "pad_mask": ((k,), np.dtype("u1")),
        "action": ((), np.dtype("<i8")),
        "reward": ((), np.dtype("<f4")),
        "discount": ((), np.dtype("<f4")),
        "next_obs": obs,
        "next_obs_mask": ((9,), np.dtype("u1")),
        "next_pad_mask": ((k,), np.dtype("u1")),
        "terminal": ((), np.dtype("u1")),
        "truncated": ((), np.dtype("u1")),
    }


def random_batch(fields: dict, batch: int, rng: np.random.Generator) -> dict[str, np.ndarray]:
    return {
        name: (rng.standard_normal((batch, *shape)) if dtype.kind == "f" else rng.integers(0, 2, (batch, *shape)))
        .astype(dtype)
        for name, (shape, dtype) in fields.items()
    }


def per_op_us(op: Callable[[int], object], iters: int) -> float:
    """Mean microseconds per call of ``op(i)`` over ``iters`` calls (after a short warm-up)."""
    for i in range(min(50, iters)):
        op(i)
    start = time.perf_counter()
    for i in range(iters):
        op(i)
    return (time.perf_counter() - start) / iters * 1e6


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--capacity", type=int, default=200_000)
    parser.add_argument("--batch", type=int, default=64)
    parser.add_argument("--k", type=int, default=3)
    parser.add_argument("--iters", type=int, default=3000)
    args = parser.parse_args()

    fields = transition_fields(args.k)
    cfg = dataclasses.replace(ReplayConfig(), capacity=args.capacity)
    rng = np.random.default_rng(0)
    batches = [random_batch(fields, args.batch, rng) for _ in range(16)]
    priorities = [rng.exponential(1.0, args.batch) for _ in range(16)]
    replay = PrioritizedReplay(cfg, fields, seed=0)
    item_bytes = sum(int(np.prod(shape)) * dtype.itemsize for shape, dtype in fields.values())

    # Fill to capacity first so every timed add overwrites (the steady state of a long run).
    fill_start = time.perf_counter()
    while replay.inserted < args.capacity:
        replay.add(batches[replay.inserted // args.batch % 16], priorities[0])
    fill_s = time.perf_counter() - fill_start

    add_us = per_op_us(lambda i: replay.add(batches[i % 16], priorities[i % 16]), args.iters)

    # Filled (not np.zeros) so the baseline, like the full replay, pays no first-touch page faults.
    storage = {name: np.ones((args.capacity, *shape), dtype) for name, (shape, dtype) in fields.items()}

    def plain_add(i: int) -> None:
        start = i * args.batch % (args.capacity - args.batch)
        for name, array in batches[i % 16].items():
            storage[name][start : start + args.batch] = array

    plain_add_us = per_op_us(plain_add, args.iters)

    sample_us = per_op_us(lambda i: replay.sample(args.batch), args.iters)
    samples = [replay.sample(args.batch) for _ in range(16)]
    td = rng.standard_normal((16, args.batch))
    update_us = per_op_us(
        lambda i: replay.update_priorities(samples[i % 16].indices, samples[i % 16].generations, td[i % 16]),
        args.iters,
    )

    def sample_and_update(i: int) -> None:
        sample = replay.sample(args.batch)
        replay.update_priorities(sample.indices, sample.generations, td[i % 16])

    sample_update_us = per_op_us(sample_and_update, args.iters)

    def uniform_sample(i: int) -> None:
        slots = rng.integers(0, args.capacity, args.batch)
        {name: store[slots] for name, store in storage.items()}

    uniform_us = per_op_us(uniform_sample, args.iters)

    print(f"replay bench: capacity {args.capacity}, batch {args.batch}, k {args.k}, {item_bytes} B/item, "
          f"{args.iters} iters")
    print(f"  fill to capacity           {fill_s:8.2f} s   ({args.capacity / fill_s:,.0f} items/s)")
    print(f"  add (batch {args.batch})              {add_us:8.1f} us  "
          f"({add_us / plain_add_us:.2f}x plain ring copy {plain_add_us:.1f} us)")
    print(f"  sample (batch {args.batch})           {sample_us:8.1f} us  "
          f"({sample_us / uniform_us:.2f}x uniform gather {uniform_us:.1f} us)")
    print(f"  update_priorities ({args.batch})     {update_us:8.1f} us")
    print(f"  sample + update (batch {args.batch})  {sample_update_us:8.1f} us  "
          f"({1e6 / sample_update_us:,.0f} updates/s of replay work)")


if __name__ == "__main__":
    main()
