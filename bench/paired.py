"""Paired differences between methods of one evaluation directory, on the units both ran.

    python bench/paired.py DIR BASE METHOD [METHOD ...] [--metric exposure] [--maps START STOP]

Reads DIR/episodes-<method>.csv (written by `python -m actors eval --out DIR ...`) and prints, for each
METHOD, its mean `metric` minus BASE's on the same (map, episode) units, with a 95 % map-bootstrap
interval (2,000 resamples, seed 0; the statistics of the evaluation's "Regret to the oracle"). Methods that
share episodes differ far less than their own intervals suggest: this is what tells two close rows apart.
BASE or METHOD may be OTHER_DIR:METHOD, the method's episodes in another evaluation directory (the same
method in two rows of the ablation, say). A name may join several with "+" (A+B, each part as above): the
per-unit mean of their metric, on the units all of them ran, e.g. a pipeline's training seeds averaged.
`--maps` keeps the units of map seeds [START, STOP) only (the protocol's first maps, when some methods ran
further than others).
"""

from __future__ import annotations

import argparse
import math
from pathlib import Path

from actors.evaluate import load_rows, paired_difference


def main(argv: list[str] | None = None) -> int:
    parser = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    parser.add_argument("dir", type=Path)
    parser.add_argument("base")
    parser.add_argument("methods", nargs="+")
    parser.add_argument("--metric", default="exposure")
    parser.add_argument("--maps", type=int, nargs=2, metavar=("START", "STOP"), help="map seeds [START, STOP) only")
    args = parser.parse_args(argv)
    start, stop = args.maps or (0, math.inf)
    rows = {}
    for name in [args.base, *args.methods]:
        parts = []
        for part in name.split("+"):
            where, _, method = part.rpartition(":")
            path = (Path(where) if where else args.dir) / f"episodes-{method}.csv"
            if not path.exists():
                parser.error(f"{path} does not exist")
            parts.append({(r["map_seed"], r["episode_seed"]): r for r in load_rows(path, method).rows})
        rows[name] = [
            {**r, args.metric: sum(float(p[unit][args.metric]) for p in parts) / len(parts)}
            for unit, r in parts[0].items() if start <= unit[0] < stop and all(unit in p for p in parts)
        ]  # fmt: skip
    print(f"{args.metric}: METHOD minus {args.base} on the units both ran, 95 % map-bootstrap interval")
    for method in args.methods:
        d = paired_difference(rows[method], rows[args.base], 2000, 0, metric=args.metric)
        print(f"  {method:<16} " + ("no shared unit" if d is None else f"{d.mean:+.3f} [{d.lo:+.3f}, {d.hi:+.3f}] over {d.n} units"))
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
