"""Writes the archive-version-1 fixtures of tests/affordance/test_damaged_files.py.

They are files as users already have them: written by the library at commit d1398e0, before
the manifest digest. To remake them, export that commit's ``affordance/`` (``git archive
d1398e0 affordance | tar -x -C OLD``) and run ``PYTHONPATH=OLD python make_v1_archives.py
FOLDER`` from outside the repository. ``predictions.npz`` holds each predictor's ``predict(X)``
as that code computed it.
"""

import sys

import numpy as np

from affordance import (
    AffordanceDataset,
    ConvAffordancePredictor,
    EnsembleAffordancePredictor,
    GradientBoostingAffordancePredictor,
    Measurement,
    MLPAffordancePredictor,
    load_predictor,
)

out = sys.argv[1]
MS = [Measurement("success", kind="probability"), Measurement("ngom", kind="value", unit="m", bounds=(0.0, 10.0))]
rng = np.random.default_rng(0)
X = rng.normal(size=(40, 3))
Y = np.column_stack([rng.random(40), 10 * rng.random(40)])
AffordanceDataset(X, Y, MS, groups=np.arange(40) % 4, metadata={"policy": "SLM"}).save(f"{out}/ds.npz")
MLPAffordancePredictor(MS, hidden_sizes=(3,), max_steps=4, batch_size=8, eval_every=2,
                       random_state=0).fit(X, Y).save(f"{out}/mlp.npz")
ConvAffordancePredictor(MS, image_shape=(1, 2), channels=(2,), hidden_sizes=(3,), max_steps=4, batch_size=8,
                        eval_every=2, random_state=0).fit(X, Y).save(f"{out}/conv.npz")
GradientBoostingAffordancePredictor(MS, max_iter=3, min_samples_leaf=2, random_state=0,
                                    n_threads=1).fit(X, Y).save(f"{out}/gb.npz")
EnsembleAffordancePredictor(MLPAffordancePredictor(MS, hidden_sizes=(2,), max_steps=2, batch_size=8, eval_every=1),
                            n_members=2, random_state=0).fit(X, Y).save(f"{out}/ens.npz")
np.save(f"{out}/X.npy", X)
np.savez(f"{out}/predictions.npz", **{name: load_predictor(f"{out}/{name}.npz").predict(X)
                                     for name in ("mlp", "conv", "gb", "ens")})
