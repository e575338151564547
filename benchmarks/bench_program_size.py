"""What a closed loop's program is made of: its StableHLO operations counted by the source
line that emitted them, grouped by the first caller outside the model (the plant stage of
the loop, a controller function) and the model file the operations come from.

    python benchmarks/bench_program_size.py [--controller bc|ac|wbc] [--top 30]

XLA's compile time grows with the program's size (the BC single run: ~8k operations, ~10 s;
the WBC: ~24k, ~25 s on the 2-core machine), so this says where a smaller program would
come from. Scenario 2's single run (60 s, seed 0), traced and lowered, not compiled. Prints a
table; nothing is written or asserted.
"""

from __future__ import annotations

import argparse
import collections
import re

from _common import scenario2_loop

#: Source files of the model (the plant and what it is built of): an operation's first
#: caller outside them is where the model was called from.
MODEL = ("model/", "params.py")


def _frames(locs: dict[str, str], ref: str, memo: dict, depth: int = 0) -> list[str]:
    if ref in memo:
        return memo[ref]
    out: list[str] = []
    for tok in re.finditer(r'"([^"]+\.py)":(\d+)|#(loc\d+)', locs.get(ref, "")):
        if tok[1]:
            out.append(tok[1].split("src/tandemarm/")[-1] + ":" + tok[2])
        elif depth < 40:
            out += _frames(locs, tok[3], memo, depth + 1)
    memo[ref] = out
    return out


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--controller", default="bc")
    ap.add_argument("--top", type=int, default=30)
    args = ap.parse_args()
    loop, a, kw, _ = scenario2_loop(args.controller, 1)
    txt = loop._run.lower(*a, **kw).as_text(debug_info=True)
    locs = dict(re.findall(r"^#(loc\d+) = loc\((.*)\)$", txt, re.M))
    memo: dict = {}
    by_file: collections.Counter = collections.Counter()
    by_site: collections.Counter = collections.Counter()
    total = 0
    for m in re.finditer(r'= "?((?:stablehlo|chlo)\.[a-z_]+)"?.*loc\(#(loc\d+)\)', txt):
        total += 1
        fr = _frames(locs, m[2], memo)
        caller = next((f for f in fr if not f.startswith(MODEL)), "?")
        inner = next((f.split(":")[0] for f in fr if f.startswith(MODEL)), "-")
        by_file[(fr[0].split(":")[0] if fr else "?")] += 1
        by_site[(caller, inner)] += 1
    print(f"{args.controller} single-run loop (scenario 2): {total} StableHLO operations")
    print(f"\n{'ops':>7}  source file")
    for f, c in by_file.most_common(args.top):
        print(f"{c:7d}  {f}")
    print(f"\n{'ops':>7}  called from  ->  model file")
    for (caller, inner), c in by_site.most_common(args.top):
        print(f"{c:7d}  {caller}  ->  {inner}")


if __name__ == "__main__":
    main()
