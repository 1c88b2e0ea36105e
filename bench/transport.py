"""Zenoh transport over loopback: transition throughput and weights-broadcast latency (SPEC section 4).

    python bench/transport.py [--batch 64] [--k 3] [--batches 1500] [--versions 60] [--layers 3]

1. Transitions: an actor-like publisher *process* puts pre-encoded batches (CongestionControl.BLOCK) to the
   learner-like session in this process, which decodes and fully validates every one. Reported as
   transitions/s (goal >= 20,000/s), against a baseline of decode + validate alone in this process.
2. Weights: publish a new version of the project's DTQN state dict (3 layers, ~100k float params) and time
   until a subscriber session has decoded it (encode + transport + torch.load); median and p95 (goal < 50 ms),
   against a baseline of encode + decode alone.
Figures only, no assertions; the whole run takes ~10-20 s.
"""

from __future__ import annotations

import argparse
import multiprocessing as mp
import statistics
import threading
import time
import uuid

import numpy as np
import torch
import zenoh

from common import wire
from common.config import ModelConfig, ZenohConfig
from common.model import DTQN, model_to_dict
from common.zenoh_session import free_tcp_endpoint, open_session, wait_for_peer

N_DISTINCT = 32  # distinct pre-encoded payloads, so the subscriber never decodes one cached object


def payloads(batch: int, k: int) -> list[bytes]:
    rng = np.random.default_rng(0)
    return [
        wire.encode_transitions(wire.synthetic_transitions(rng, batch=batch, history=k, actor="bench-0", seq=i))
        for i in range(N_DISTINCT)
    ]


def publisher_process(zcfg: ZenohConfig, key: str, batch: int, k: int, n_batches: int) -> None:
    """Child process: connect as an actor, wait for the subscriber, put ``n_batches`` payloads, report rate."""
    data = payloads(batch, k)
    session = open_session(zcfg, "actor")
    try:
        publisher = session.declare_publisher(key, congestion_control=zenoh.CongestionControl.BLOCK)
        deadline = time.monotonic() + 10.0
        while not publisher.matching_status.matching and time.monotonic() < deadline:
            time.sleep(0.005)
        start = time.perf_counter()
        for i in range(n_batches):
            publisher.put(data[i % N_DISTINCT])
        elapsed = time.perf_counter() - start
        print(f"  publisher: {n_batches} puts in {elapsed:.2f} s ({n_batches * batch / elapsed:,.0f} transitions/s)")
        time.sleep(0.5)  # let the last samples leave before the session closes
    finally:
        session.close()


def bench_codec(batch: int, k: int, seconds: float = 1.0) -> float:
    """Baseline: transitions/s of decode + validate alone."""
    data = payloads(batch, k)
    count, start = 0, time.perf_counter()
    while time.perf_counter() - start < seconds:
        wire.decode_transitions(data[count % N_DISTINCT], history=k)
        count += 1
    return count * batch / (time.perf_counter() - start)


def bench_transitions(batch: int, k: int, n_batches: int) -> tuple[float, int, int]:
    """Transitions/s decoded and validated at the subscriber; also returns (received, dropped) batches."""
    zcfg = ZenohConfig(namespace=f"bench/{uuid.uuid4().hex[:8]}", endpoint=free_tcp_endpoint())
    keys = wire.Keys(zcfg.namespace)
    learner = open_session(zcfg, "learner")
    try:
        subscriber = learner.declare_subscriber(keys.transitions_all, zenoh.handlers.FifoChannel(1024))
        child = mp.get_context("spawn").Process(
            target=publisher_process, args=(zcfg, keys.transitions("bench-0"), batch, k, n_batches)
        )
        child.start()
        received = dropped = 0
        first = last = 0.0
        waiting_since = time.perf_counter()
        while received + dropped < n_batches:
            sample = subscriber.try_recv()
            now = time.perf_counter()
            if sample is None:
                # Up to 30 s for the child's startup (imports, encoding); then 3 s of silence ends the run.
                if now - (last if received else waiting_since) > (3.0 if received else 30.0):
                    break
                time.sleep(0.0005)
                continue
            actor = keys.actor_from_key(sample.key_expr)
            try:
                wire.decode_transitions(sample.payload.to_bytes(), history=k, expected_actor=actor)
                received += 1
            except wire.WireError:
                dropped += 1
            last = time.perf_counter()
            if received == 1 and not first:
                first = last  # the rate is timed from the first arrival, excluding the child's startup
        child.join(timeout=10)
    finally:
        learner.close()
    rate = (received - 1) * batch / (last - first) if received > 1 else 0.0
    return rate, received, dropped


def percentile(values: list[float], q: float) -> float:
    return float(np.percentile(np.array(values), q))


def bench_weights(n_versions: int, n_layers: int) -> tuple[int, list[float], list[float]]:
    """Seconds from publishing version v to a subscriber holding the decoded state dict, and the codec alone."""
    cfg = ModelConfig(n_layers=n_layers)
    torch.manual_seed(0)
    model = DTQN(cfg)
    n_params = sum(t.numel() for t in model.state_dict().values())
    meta = model_to_dict(cfg)

    codec: list[float] = []
    for version in range(n_versions):
        start = time.perf_counter()
        wire.decode_weights(wire.encode_weights(version, meta, model.state_dict()))
        codec.append(time.perf_counter() - start)

    zcfg = ZenohConfig(namespace=f"bench/{uuid.uuid4().hex[:8]}", endpoint=free_tcp_endpoint())
    keys = wire.Keys(zcfg.namespace)
    learner = open_session(zcfg, "learner")
    actor = open_session(zcfg, "actor")
    seen: dict[int, float] = {}
    arrived = threading.Event()

    def on_weights(sample: zenoh.Sample) -> None:
        version, _, _ = wire.decode_weights(sample.payload.to_bytes())
        seen[version] = time.perf_counter()
        arrived.set()

    try:
        wait_for_peer(actor)
        subscriber = actor.declare_subscriber(keys.weights, on_weights)
        publisher = learner.declare_publisher(keys.weights, congestion_control=zenoh.CongestionControl.BLOCK)
        while not publisher.matching_status.matching:
            time.sleep(0.005)
        latencies: list[float] = []
        for version in range(n_versions):
            arrived.clear()
            with torch.no_grad():  # a new version: the learner has just stepped
                model.head.bias.add_(1e-3)
            start = time.perf_counter()
            publisher.put(wire.encode_weights(version, meta, model.state_dict()))
            if arrived.wait(timeout=5.0) and version in seen:
                latencies.append(seen[version] - start)
            time.sleep(0.01)  # versions arrive seconds apart in training, not back to back
        subscriber.undeclare()
    finally:
        actor.close()
        learner.close()
    return n_params, latencies, codec


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    parser.add_argument("--batch", type=int, default=64, help="transitions per batch")
    parser.add_argument("--k", type=int, default=3, help="history length")
    parser.add_argument("--batches", type=int, default=1500, help="batches the publisher sends")
    parser.add_argument("--versions", type=int, default=60, help="weights versions to time")
    parser.add_argument("--layers", type=int, default=3, help="DTQN layers (3 gives ~100k parameters)")
    args = parser.parse_args()

    payload_kib = len(payloads(args.batch, args.k)[0]) / 1024
    print(f"transitions: batch {args.batch}, k {args.k}, {payload_kib:.0f} KiB per payload, {args.batches} batches")
    baseline = bench_codec(args.batch, args.k)
    print(f"  baseline decode + validate, no transport: {baseline:,.0f} transitions/s")
    rate, received, dropped = bench_transitions(args.batch, args.k, args.batches)
    print(f"  over Zenoh, decoded + validated: {rate:,.0f} transitions/s  (goal >= 20,000; "
          f"{rate / baseline:.2f} x baseline; {rate * payload_kib / 1024 / args.batch:,.0f} MiB/s)")
    print(f"  batches received {received} of {args.batches}, dropped as invalid {dropped}")

    n_params, latencies, codec = bench_weights(args.versions, args.layers)
    print(f"weights: DTQN {args.layers} layers, {n_params:,} params, {len(latencies)} of {args.versions} versions seen")
    print(f"  baseline encode + decode, no transport: median {statistics.median(codec) * 1e3:.2f} ms, "
          f"p95 {percentile(codec, 95) * 1e3:.2f} ms")
    if latencies:
        median = statistics.median(latencies)
        print(f"  publish -> decoded at subscriber: median {median * 1e3:.2f} ms, "
              f"p95 {percentile(latencies, 95) * 1e3:.2f} ms  (goal < 50 ms; "
              f"{median / statistics.median(codec):.2f} x baseline)")


if __name__ == "__main__":
    main()
