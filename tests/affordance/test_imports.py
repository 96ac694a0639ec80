"""``import affordance`` and ``import affordance.intents`` stay light: no scikit-learn, scipy or
torch (issue 23, item 4). Each case runs in a fresh interpreter, since this test process has
imported them all long before."""

from __future__ import annotations

import json
import subprocess
import sys

import pytest

HEAVY = ("sklearn", "scipy", "torch")


def _heavy_after(statement: str) -> list[str]:
    code = (
        f"import json, sys\n{statement}\n"
        f"print(json.dumps(sorted(m for m in sys.modules if m.split('.')[0] in {HEAVY!r})))"
    )
    out = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True, timeout=120, check=True)
    return list(json.loads(out.stdout.strip().splitlines()[-1]))


@pytest.mark.parametrize("statement", ["import affordance", "import affordance.intents"])
def test_light_imports_pull_in_no_heavy_library(statement: str) -> None:
    assert _heavy_after(statement) == []


@pytest.mark.slow
def test_the_probe_sees_a_heavy_import() -> None:
    # the probe itself can fail: the predictors really do bring scikit-learn in
    assert "sklearn" in _heavy_after("import affordance.errors; affordance.errors.NotFittedError")


def test_not_fitted_error_is_still_scikit_learns_and_a_value_error() -> None:
    from sklearn.exceptions import NotFittedError as SklearnNotFittedError

    from affordance import errors
    from affordance.errors import AffordanceError, NotFittedError

    assert issubclass(NotFittedError, SklearnNotFittedError)
    assert issubclass(NotFittedError, AffordanceError) and issubclass(NotFittedError, ValueError)
    assert errors.NotFittedError is NotFittedError  # made once, the same class on every access
    with pytest.raises(SklearnNotFittedError, match="call fit"):
        raise NotFittedError("call fit first")
    with pytest.raises(AttributeError, match="no attribute 'NotFitted'"):
        errors.NotFitted  # noqa: B018
