"""What the fair oracle chooses, by kind of candidate, and what each kind costs it.

    python bench/oracle_choices.py --maps 0 6 --episodes 1 [--wait] [--lookahead 20] [--w-time 0.1] [--continuation 0]

Runs the fair oracle (SPEC section 8; the evaluation tables' lookahead of 20 steps) in the default pipeline,
with `--wait` offering the wait candidate (`CandidateConfig.wait`), and prints how many of its decisions
chose the goal, an obstacle or the wait, and for each kind the quantiles of its lookahead cost above the
cheapest other valid candidate's, over the decisions where it was valid. It then says how many decisions
had every candidate seen in the lookahead (exposure the oracle could not avoid by its choice, in that draw of
the enemies' noise) and what share of the oracle's real exposure those decisions hold. docs/method.md reads
the figures.
"""

from __future__ import annotations

import argparse
import dataclasses
from collections import Counter, defaultdict

import numpy as np

from actors.env import HavenNavEnv
from actors.policies.oracle import OraclePolicy
from common.candidates import GOAL_ID, WAIT_ID
from common.config import EnvConfig


def kind(candidate_id: int) -> str:
    return "goal" if candidate_id == GOAL_ID else "wait" if candidate_id == WAIT_ID else "obstacle"


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    parser.add_argument("--maps", type=int, nargs=2, default=[0, 6], help="map seeds [start, stop)")
    parser.add_argument("--episodes", type=int, default=1, help="episodes per map (seeds 0..N-1)")
    parser.add_argument("--wait", action="store_true", help="offer the wait candidate")
    parser.add_argument("--lookahead", type=int, default=20, help="the oracle's lookahead in low-level steps")
    parser.add_argument("--w-time", type=float, default=0.1, help="the oracle's time weight")
    parser.add_argument("--continuation", type=int, default=0, help="steps the oracle's clones then track the goal")
    args = parser.parse_args()
    base = EnvConfig()
    cfg = dataclasses.replace(base, candidates=dataclasses.replace(base.candidates, wait=args.wait))
    chosen: Counter[str] = Counter()
    valid: Counter[str] = Counter()
    above: defaultdict[str, list[float]] = defaultdict(list)
    cornered = exposed = exposed_cornered = 0.0
    env = HavenNavEnv(cfg)
    for map_seed in range(*args.maps):
        for episode_seed in range(args.episodes):
            obs, _ = env.reset(options={"map_seed": map_seed, "episode_seed": episode_seed})
            oracle = OraclePolicy(lookahead=args.lookahead, w_time=args.w_time, continuation=args.continuation)
            oracle.attach(env)
            done = False
            while not done:
                costs, seen = oracle.evaluate(obs)
                action = min(costs, key=costs.get)
                unavoidable = min(seen.values()) > 0
                chosen[kind(int(env.cands.ids[action]))] += 1
                for slot, cost in costs.items():
                    others = [c for s, c in costs.items() if s != slot]
                    if others:
                        k = kind(int(env.cands.ids[slot]))
                        valid[k] += 1
                        above[k].append(cost - min(others))
                obs, _, terminated, truncated, info = env.step(action)
                done = terminated or truncated
                cornered += unavoidable
                exposed += info["cost"]
                exposed_cornered += info["cost"] if unavoidable else 0.0
    total = sum(chosen.values())
    print(f"{total} decisions on maps {args.maps[0]}..{args.maps[1] - 1} x {args.episodes} episodes"
          f" (wait candidate {'offered' if args.wait else 'not offered'}, lookahead {args.lookahead}, w_time {args.w_time},"
          f" continuation {args.continuation})")  # fmt: skip
    print("kind        chosen  valid   cost above the cheapest other: 5 / 25 / 50 / 75 / 95 %")
    for k in ("goal", "obstacle", "wait"):
        if valid[k]:
            q = np.percentile(above[k], [5, 25, 50, 75, 95])
            print(f"  {k:<9} {chosen[k]:>6} {valid[k]:>6}   " + " / ".join(f"{v:+.2f}" for v in q))
    share = exposed_cornered / exposed if exposed else 0.0
    print(f"every candidate seen in the lookahead: {cornered:.0f} decisions ({cornered / total:.1%}), holding"
          f" {exposed_cornered:.2f} of the oracle's {exposed:.2f} exposed s ({share:.0%})")


if __name__ == "__main__":
    main()
