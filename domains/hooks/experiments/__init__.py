"""The hook experiments: labelling TAGs with a baseline policy, MAP training, the paper's
evaluation protocol on held-out scenes, reports, and the end-to-end ``gam run`` pipeline.

| module | what it owns |
|---|---|
| ``config.py`` | ``RunConfig`` (pydantic, ``extra="forbid"``), stage fingerprints, derived seeds |
| ``rollouts.py`` | ``HookRolloutSimulator``: the env as an ``affordance.RolloutSimulator`` |
| ``labels.py`` | rollouts from every TAG -> ``AffordanceDataset`` (chunked, resumable, parallel) |
| ``map_training.py`` | MAP fits on train scenes, pose vs pose + latent on test scenes |
| ``evaluation.py`` | unfiltered and filtered cases, fresh rollouts, binomial intervals |
| ``report.py`` | report.md, results.json, figures |
| ``pipeline.py`` | the run folder and the stages of ``gam run`` |

Light to import: the modules that need MuJoCo or torch are imported on use.
"""

from domains.hooks.experiments.config import STAGES, RunConfig, RunConfigMismatchError, RunError

__all__ = ["STAGES", "RunConfig", "RunConfigMismatchError", "RunError"]
