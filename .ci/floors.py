"""Print the declared dependency floors of pyproject.toml as exact pins (``numpy>=1.26`` ->
``numpy==1.26``), for the CI step that installs them and runs the core's tests."""

from __future__ import annotations

import re
import sys
import tomllib
from pathlib import Path

ROOT = Path(__file__).resolve().parents[1]


def floors() -> list[str]:
    deps = tomllib.loads((ROOT / "pyproject.toml").read_text())["project"]["dependencies"]
    pins = []
    for dep in deps:
        m = re.fullmatch(r"\s*([A-Za-z0-9_.\-\[\]]+)\s*>=\s*([0-9][0-9.]*)\s*(,.*)?", dep)
        if m and m.group(1) != "torch":  # torch: the README's CPU wheel, installed beside
            pins.append(f"{m.group(1)}=={m.group(2)}")
        elif "==" in dep:
            pins.append(dep.replace(" ", ""))
    return pins


if __name__ == "__main__":
    sys.stdout.write("\n".join(floors()) + "\n")
