"""The README's library quick-start is executed here, so it cannot rot."""

from __future__ import annotations

import re
from pathlib import Path

import numpy as np

README = Path(__file__).resolve().parents[1] / "README.md"


def _python_blocks() -> list[str]:
    return re.findall(r"```python\n(.*?)```", README.read_text(), flags=re.S)


def test_readme_has_exactly_two_setup_commands() -> None:
    section = README.read_text().split("## Set up and go", 1)[1].split("\n## ", 1)[0]
    commands = re.findall(r"```bash\n(.*?)```", section, flags=re.S)
    assert [c.strip() for c in commands] == [
        "pip install torch==2.13.0 -e . && gam run",
        'pip install torch==2.13.0 -e ".[dev]" && python -m pytest',
    ]


def test_readme_quickstart_runs() -> None:
    blocks = _python_blocks()
    assert blocks, "README has no python quick-start block"
    namespace: dict[str, object] = {}
    for block in blocks:
        exec(compile(block, str(README), "exec"), namespace)
    mask = np.asarray(namespace["mask"])
    Y_hat = np.asarray(namespace["Y_hat"])  # (n, 3): success, drop, ngom
    X = np.asarray(namespace["X"])
    # the filter is strategy IV on the predictions, recomputed by hand
    np.testing.assert_array_equal(mask, (Y_hat[:, 0] >= 0.8) & (Y_hat[:, 2] <= 0.2))
    # and the predictor learned the planted signal: P(success) = sigmoid(x0), ngom = 0.1 |x1|
    # (0/1 outcomes of a weak signal among 16 features: the default MLP, 200 epochs with early
    # stopping, reaches a correlation of 0.94 with the true probability here (0.41 with the
    # earlier fixed 10,000-step budget, which overfitted); a predictor that learned nothing, about 0)
    assert np.corrcoef(Y_hat[:, 0], 1 / (1 + np.exp(-X[:, 0])))[0, 1] > 0.8
    assert np.mean(np.abs(Y_hat[:, 2] - 0.1 * np.abs(X[:, 1]))) < 0.02
    assert 0.0 < mask.mean() < 0.5  # the intent is selective, and some candidates pass
