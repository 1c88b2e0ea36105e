"""How often a network picks the demonstrator's candidate (the oracle's or route's), on the decisions of a
demonstration file.

    python bench/imitation.py --demos runs/demos-1500/oracle.npz runs/untrained/checkpoint.pt \
        runs/haven/checkpoint.pt runs/haven-dqfd/checkpoint.pt

For each checkpoint (a DTQN of the file's pipeline) it prints the share of decisions where its greedy choice
is the goal, where it is the demonstrator's choice, and where it is that choice among the decisions in which
the demonstrator did not choose the goal: the detours a selector must learn. The goal is the valid candidate
nearest to the goal (d_cand_goal = 0; the file's schema must have that feature, as the default's has). The states are the demonstrator's own, so this measures imitation, not
exposure; docs/method.md reads the figures.
"""

from __future__ import annotations

import argparse

import numpy as np
import torch

from common.demo_file import read_demo_file
from common.networks import load_dtqn


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    parser.add_argument("--demos", required=True, help="demonstration file (python -m actors.demos)")
    parser.add_argument("checkpoints", nargs="+", help="DTQN checkpoints to compare")
    args = parser.parse_args()
    torch.set_num_threads(1)
    meta, items = read_demo_file(args.demos)
    names = meta["pipeline"]["feature_names"]
    action, mask = items["action"], items["obs_mask"].astype(bool)
    to_goal = items["obs"][:, :, -1, names.index("d_cand_goal")]
    goal = np.where(mask, to_goal, np.inf).argmin(1)
    detour = action != goal
    print(f"{len(action)} decisions of {meta.get('demonstrator', 'oracle')}; it chooses the goal in {1 - detour.mean():.3f} of them; "
          f"a uniform choice agrees with it in {(1 / mask.sum(1)).mean():.3f}")  # fmt: skip
    obs, pad = torch.as_tensor(items["obs"]), torch.as_tensor(items["pad_mask"]).bool()
    for path in args.checkpoints:
        model = load_dtqn(path).eval()
        if model.cfg.history != obs.shape[2]:
            print(f"{path}: skipped, a k = {model.cfg.history} network and k = {obs.shape[2]} histories in the file")
            continue
        with torch.no_grad():
            q = torch.cat([model(obs[i : i + 2048], pad[i : i + 2048]) for i in range(0, len(action), 2048)])
        greedy = q.masked_fill(~torch.as_tensor(mask), -torch.inf).argmax(1).numpy()
        print(f"{path}: goal {(greedy == goal).mean():.3f} | agrees {(greedy == action).mean():.3f} | "
              f"agrees on its detours {(greedy[detour] == action[detour]).mean():.3f}")  # fmt: skip


if __name__ == "__main__":
    main()
