"""What the MCAP recorder costs: encoding per transition, caller-side cost, sustained rate, bytes on disk.

    python bench/log_throughput.py [--batches N]

Batch 64, k = 3. Two kinds of data: "shaped" mimics real features (the 7 agent features repeat over the
candidates, history steps repeat earlier chosen candidates, a third of the candidates are padding) and so
compresses like a real log; "random" is i.i.d. normal floats, the worst case for compression. The stdlib
json encoder of the same message layout is the baseline the recorder's orjson encoder is compared with.
"""

from __future__ import annotations

import argparse
import json
import tempfile
import time
from pathlib import Path
from typing import Any

import numpy as np

from learner.log import TRANSITION_FIELDS, McapRecorder, iter_transitions, transition_rows

BATCH, K, C, F = 64, 3, 9, 16


def shaped_obs(rng: np.random.Generator) -> np.ndarray:
    agent = rng.uniform(-5, 15, size=(BATCH, 1, 1, 7))
    candidates = rng.uniform(-5, 15, size=(BATCH, C, 9))
    obs = np.empty((BATCH, C, K, F))
    obs[..., :7] = agent
    obs[:, :, -1, 7:] = candidates
    for j in range(K - 1):  # earlier steps: the candidate chosen then, the same for every candidate row
        chosen = candidates[np.arange(BATCH), rng.integers(0, C, BATCH)]
        obs[:, :, j, 7:] = chosen[:, None, :]
    obs[:, C * 2 // 3:] = 0.0  # padded candidates
    return obs.astype(np.float32)


def make_batch(rng: np.random.Generator, seq: int, shaped: bool) -> dict[str, Any]:
    def obs() -> np.ndarray:
        return shaped_obs(rng) if shaped else rng.normal(size=(BATCH, C, K, F)).astype(np.float32)

    mask = np.ones((BATCH, C), np.uint8)
    mask[:, C * 2 // 3:] = 0
    return {
        "obs": obs(), "obs_mask": mask, "pad_mask": np.zeros((BATCH, K), np.uint8),
        "action": rng.integers(0, 6, BATCH), "reward": rng.normal(size=BATCH).astype(np.float32),
        "discount": np.full(BATCH, 0.99**5, np.float32), "next_obs": obs(), "next_obs_mask": mask,
        "next_pad_mask": np.zeros((BATCH, K), np.uint8), "terminal": np.zeros(BATCH, np.uint8),
        "truncated": np.zeros(BATCH, np.uint8), "priority": rng.uniform(0, 10, BATCH).astype(np.float32),
        "actor": "actor-0", "incarnation": "bench", "seq": seq, "policy_version": 1,
    }


def stdlib_encode(batch: dict[str, Any]) -> list[bytes]:
    """The recorder's message layout through the standard library's json (the baseline)."""

    def nest(value: Any, levels: tuple[str, ...]) -> Any:
        return value if not levels else [{levels[0]: nest(v, levels[1:])} for v in value]

    lists = {name: batch[name].tolist() for name in TRANSITION_FIELDS}
    meta = {k: batch[k] for k in ("actor", "incarnation", "seq", "policy_version")}
    return [json.dumps({**meta, "batch_row": i, "batch_size": BATCH,
                        **{n: nest(lists[n][i], f.levels) for n, f in TRANSITION_FIELDS.items()}},
                       separators=(",", ":")).encode() for i in range(BATCH)]


def per_transition_us(fn: Any, batches: list[dict[str, Any]]) -> float:
    fn(batches[0])
    start = time.perf_counter()
    for batch in batches:
        fn(batch)
    return (time.perf_counter() - start) / (len(batches) * BATCH) * 1e6


def run(kind: str, n_batches: int) -> None:
    rng = np.random.default_rng(0)
    batches = [make_batch(rng, i, shaped=kind == "shaped") for i in range(n_batches)]
    baseline = per_transition_us(stdlib_encode, batches[:20])
    fast = per_transition_us(transition_rows, batches[:20])
    print(f"[{kind}] JSON encoding per transition: stdlib json {baseline:7.1f} us, orjson {fast:6.1f} us "
          f"({baseline / fast:.1f}x faster)")

    with tempfile.TemporaryDirectory() as tmp:
        start = time.perf_counter()
        caller = 0.0
        with McapRecorder(tmp) as recorder:
            for batch in batches:
                t0 = time.perf_counter()
                recorder.write_transitions(batch)
                caller += time.perf_counter() - t0
        total = time.perf_counter() - start
        n = n_batches * BATCH
        size = sum(p.stat().st_size for p in Path(tmp).glob("*.mcap"))
        print(f"[{kind}] write_transitions on the caller's thread: {caller / n_batches * 1e3:6.2f} ms per batch "
              f"of {BATCH} ({caller / n * 1e6:5.1f} us per transition; blocked {recorder.stats.blocked_writes} "
              f"times, {recorder.stats.blocked_seconds:.2f} s)")
        print(f"[{kind}] sustained: {n / total:8.0f} transitions/s ({n} in {total:.2f} s, close included); "
              f"{size / n:6.0f} bytes per transition on disk ({recorder.stats.chunks} chunks)")
        start = time.perf_counter()
        read = sum(len(b["action"]) for b in iter_transitions(tmp))
        elapsed = time.perf_counter() - start
        print(f"[{kind}] read back: {read / elapsed:8.0f} transitions/s")


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--batches", type=int, default=200, help="batches of 64 per data kind")
    args = parser.parse_args()
    for kind in ("shaped", "random"):
        run(kind, args.batches)


if __name__ == "__main__":
    main()
