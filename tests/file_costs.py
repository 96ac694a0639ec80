"""Write tests/file_costs.json from a pytest log run with ``--durations=0``.

    python -m pytest --durations=0 > suite.log; python tests/file_costs.py suite.log

Each file's cost is the sum of its tests' setup, call and teardown seconds; files under 5 s are
left out (tests/conftest.py estimates those from their markers). Only the order of the files
matters: tests/conftest.py runs the costliest first.
"""

from __future__ import annotations

import json
import re
import sys
from pathlib import Path

LINE = re.compile(r"^([0-9.]+)s (?:setup|call|teardown)\s+(\S+?)::")


def main(log: str) -> None:
    costs: dict[str, float] = {}
    for line in Path(log).read_text().splitlines():
        m = LINE.match(line)
        if m:
            costs[m.group(2)] = costs.get(m.group(2), 0.0) + float(m.group(1))
    out = Path(__file__).with_name("file_costs.json")
    about = json.loads(out.read_text())["about"] if out.exists() else ""
    kept = {f: round(s, 1) for f, s in sorted(costs.items(), key=lambda kv: -kv[1]) if s >= 5.0}
    out.write_text(json.dumps({"about": about, "seconds": kept}, indent=1) + "\n")
    print(f"{len(kept)} files written to {out.name}")


if __name__ == "__main__":
    main(sys.argv[1])
