"""``gam train``: double DQN on a hook task (from recorded TAGs) or on any gymnasium env.

    gam train --task 3C --actions cm --steps 30000 --seed 0 --out runs/NAME [--n-envs 2] [--hold authors|firm]
    gam train --task 2C --actions cm --end-to-end --steps 30000 --seed 0 --out runs/NAME
    gam train --env-id CartPole-v1 --steps 50000 --seed 0 --out DIR

The hook form starts its episodes from the TAGs in ``runs/NAME/tags`` (train scenes; written by
``gam collect --out runs/NAME`` or ``gam run``), evaluates on the validation scenes and writes
``runs/NAME/agents/<ACTIONS>-s<SEED>/``. Its episodes after the grasp use the authors' hold
(``--hold authors``, the default, as ``gam run``'s: drops near the GAM authors' rate) or the firm
one the TAGs are grasped with (``--hold firm``, every agent trained before the option); the hold
is recorded in the agent's meta (``hold``, with the gripper's overrides), and a folder is resumed
only with the hold it started with. ``--end-to-end`` trains the paper's end-to-end
variant instead (grasp and separate: starts from the settled train scenes with the gripper
open above the plate, CM/HM plus open/close, N = 30, ``--grasp-reward`` c per held step) into
``runs/NAME/agents/E2E-<ACTIONS>-s<SEED>/``. The ``--env-id`` form takes any registered id with a
``Discrete`` action space and a flat ``Box`` observation and writes DIR. Both write
``config.json``, ``checkpoint.npz`` (resumable: rerun the same command after a kill; ask for
more ``--steps`` to continue), ``policy.npz`` (load with ``domains.hooks.rl.agent.DQNPolicy``),
``curve.csv`` and ``curve.png`` (the run ends with a greedy evaluation, so even a short one has
its curve). Every ``DQNConfig`` field is a flag (``--learning-rate``, ``--n-step``, ``--tau``,
``--updates-per-step``, ``--eval-interval``...), applied over ``--preset`` (``default``, the
class's defaults, today the paper's; ``paper``, the paper's hyperparameters pinned).
"""

from __future__ import annotations

import argparse
import functools
import sys
import types
import typing
from typing import Any

from domains.hooks.cli._options import finite_float, hold_run_folder

_SKIP = {"total_steps", "seed", "target_clip", "hidden_sizes"}  # given by dedicated flags


def _field_type(annotation: Any) -> Any:
    if annotation in (int, float):
        return annotation
    args = [a for a in typing.get_args(annotation) if a is not type(None)]
    if isinstance(annotation, types.UnionType) and len(args) == 1 and args[0] in (int, float):
        return args[0]
    return None


def add_config_flags(p: argparse.ArgumentParser, model: Any, skip: set[str]) -> list[str]:
    """One ``--field-name`` flag per int/float field of a pydantic ``model``, default and help
    from the field (the flag's value is None unless given). Returns the field names added."""
    names = []
    for name, field in model.model_fields.items():
        kind = _field_type(field.annotation)
        if name in skip or kind is None:
            continue
        help_text = f"{field.description + '; ' if field.description else ''}default {field.default}"
        p.add_argument(f"--{name.replace('_', '-')}", dest=f"cfg_{name}", type=finite_float if kind is float else kind,
                       default=None, help=help_text)
        names.append(name)
    return names


def _config(args: argparse.Namespace, names: list[str]) -> Any:
    from domains.hooks.rl.dqn import DQNConfig

    data: dict[str, Any] = {"total_steps": args.steps, "seed": args.seed}
    for n in names:
        v = getattr(args, f"cfg_{n}")
        if v is not None:
            data[n] = v
    if args.hidden_sizes is not None:
        data["hidden_sizes"] = tuple(args.hidden_sizes)
    return DQNConfig.from_preset(args.preset, **data)


def _hold_of(meta: dict[str, Any]) -> str:
    """The hold an agent's meta records: its ``hold``, else the named hold whose gripper
    overrides it records (an agent of ``gam run``'s train stage, which records the overrides
    only), else (agents trained before the option) the firm one when it names no gripper
    overrides, else the overrides themselves."""
    from domains.hooks.rl.hook_training import gripper_json
    from domains.hooks.sim.gripper import HOLDS

    if "hold" in meta:
        return str(meta["hold"])
    if not meta.get("gripper"):
        return "firm"
    named = [name for name, overrides in HOLDS.items() if overrides and gripper_json(overrides) == meta["gripper"]]
    return named[0] if named else f"the gripper overrides {meta['gripper']}"


def _scenes_text(fraction: float | None) -> str:
    return "every train scene" if fraction is None else f"--train-scenes {fraction}"


def _resume_conflict(args: argparse.Namespace, config: Any) -> str | None:
    """Why the agent folder ``--out`` would resume with another hold than ``--hold``, or another
    ``--train-scenes`` (None when there is no checkpoint to resume, or it has both)."""
    import json

    from domains.hooks.rl.hook_training import agent_dir, gripper_json
    from domains.hooks.sim.gripper import HOLDS

    folder = agent_dir(args.out, args.actions, config.seed)
    if not (folder / "checkpoint.npz").is_file() or not (folder / "config.json").is_file():
        return None
    try:
        meta = json.loads((folder / "config.json").read_text(encoding="utf-8")).get("meta", {})
    except (OSError, ValueError, AttributeError):
        return None  # the learner's own checks report a damaged folder
    if not isinstance(meta, dict):
        return None
    if meta.get("train_scenes") != args.train_scenes:
        return (f"gam train: {folder} was started from {_scenes_text(meta.get('train_scenes'))} and this command "
                f"asks {_scenes_text(args.train_scenes)}; resume it with the same or train into another --out")
    trained = _hold_of(meta)
    if trained == args.hold and (meta.get("gripper") or {}) == gripper_json(HOLDS[args.hold]):
        return None
    named = trained in HOLDS
    return (f"gam train: {folder} was started with {'the ' + trained + ' hold' if named else trained} and this "
            f"command asks the {args.hold} hold; {'resume it with --hold ' + trained + ' or train' if named else 'train'}"
            " into another --out")


def _train(args: argparse.Namespace) -> int:
    import gymnasium

    config = _config(args, args.config_fields)
    if (args.task is None) == (args.env_id is None):
        print("gam train: give exactly one of --task (with --actions) or --env-id", file=sys.stderr)
        return 2
    if (args.end_to_end or args.grasp_reward is not None) and args.task is None:
        print("gam train: --end-to-end and --grasp-reward need --task", file=sys.stderr)
        return 2
    if args.grasp_reward is not None and not args.end_to_end:
        print("gam train: --grasp-reward needs --end-to-end", file=sys.stderr)
        return 2
    if args.task is not None and args.actions is None:
        print("gam train: --task needs --actions cm or hm", file=sys.stderr)
        return 2
    if args.hold is not None and (args.task is None or args.end_to_end):
        print("gam train: --hold is the hold after a recorded grasp (--task without --end-to-end; the end-to-end "
              "variant grasps with the default gripper)", file=sys.stderr)
        return 2
    if args.train_scenes is not None and (args.task is None or args.end_to_end):
        print("gam train: --train-scenes is a fraction of the train scenes' TAGs (--task without --end-to-end)",
              file=sys.stderr)
        return 2
    if args.train_scenes is not None:
        from domains.hooks.errors import InvalidConfigError
        from domains.hooks.rl.hook_training import train_scenes_fraction

        try:
            train_scenes_fraction(args.train_scenes)
        except InvalidConfigError as err:
            print(f"gam train: --train-scenes: {err}", file=sys.stderr)
            return 2
    if args.task is not None and not args.end_to_end:
        from domains.hooks.sim.gripper import DEFAULT_HOLD

        args.hold = args.hold or DEFAULT_HOLD
    if args.task is not None:
        from domains.hooks.sim.geometry import get_task

        get_task(args.task)  # an unknown task is refused before the folder is made
    if args.env_id is not None:
        try:
            gymnasium.spec(args.env_id)
        except gymnasium.error.Error as err:
            print(f"gam train: unknown gymnasium id {args.env_id!r}: {_one_line(str(err))}", file=sys.stderr)
            return 2
    with hold_run_folder(args.out, "train"):  # every value checked above: now the folder is written
        refused = _resume_conflict(args, config) if args.hold is not None else None
        if refused is not None:
            print(refused, file=sys.stderr)
            return 2
        result = _train_in(args, config)
    last = result.curve[-1] if result.curve else {}
    summary = ", ".join(f"{k} {v:.3f}" for k, v in last.items() if k not in ("step", "episodes") and v is not None)
    print(f"{result.out}: {result.steps} steps ({'resumed at ' + str(result.resumed_from) if result.resumed_from else 'from scratch'}), "
          f"{result.seconds:.1f} s; last evaluation: {summary or 'none'}")
    return 0


def _one_line(text: str) -> str:
    return " ".join(text.split())


def _train_in(args: argparse.Namespace, config: Any) -> Any:
    import gymnasium

    if args.task is not None:
        from domains.hooks.rl.hook_training import train_hook_agent

        if args.end_to_end:
            result = _train_end_to_end(args, config)
        else:
            from domains.hooks.sim.gripper import HOLDS

            result = train_hook_agent(args.out, args.task, args.actions, config,
                                      max_actions=3 if args.max_actions is None else args.max_actions,
                                      progress=not args.no_progress, gripper=dict(HOLDS[args.hold]),
                                      extra_meta={"hold": args.hold}, train_scenes=args.train_scenes,
                                      **({} if args.observation is None else {"observation": args.observation}))
    else:
        from domains.hooks.rl.dqn import train_dqn

        result = train_dqn(functools.partial(gymnasium.make, args.env_id), config, args.out,
                           meta={"env_id": args.env_id, "policy_name": args.env_id,
                                 "title": f"double DQN, {args.env_id}, seed {config.seed}"},
                           progress=not args.no_progress)
    return result


def _train_end_to_end(args: argparse.Namespace, config: Any) -> Any:
    from domains.hooks.rl.hook_training import train_end_to_end_agent

    return train_end_to_end_agent(args.out, args.task, args.actions, config,
                                  max_actions=30 if args.max_actions is None else args.max_actions,
                                  grasp_reward=args.grasp_reward, progress=not args.no_progress)


def register(sub: argparse._SubParsersAction) -> None:
    from domains.hooks.cli._options import comma_list, finite_float, positive_int
    from domains.hooks.rl.dqn import PRESETS, DQNConfig

    p = sub.add_parser("train", help="double DQN on a hook task (from TAGs) or any gymnasium env",
                       description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    p.add_argument("--task", default=None, help="hook task (2C, 3C, 4C, 3C+, 3S); starts from OUT/tags")
    p.add_argument("--actions", default=None, type=str.upper, choices=("CM", "HM"), help="cm or hm")
    p.add_argument("--env-id", default=None, help="a registered gymnasium id instead of a hook task")
    p.add_argument("--steps", type=positive_int, required=True, help="environment steps (the paper: 2e6)")
    p.add_argument("--seed", type=int, default=0, help="every random choice derives from it")
    p.add_argument("--out", required=True, help="run folder (hook task) or output folder (--env-id)")
    p.add_argument("--max-actions", type=positive_int, default=None,
                   help="N actions per hook episode (the paper: 3; 30 with --end-to-end)")
    p.add_argument("--end-to-end", action="store_true",
                   help="the end-to-end variant (grasp and separate, paper 6.1); needs --task")
    p.add_argument("--grasp-reward", type=finite_float, default=None,
                   help="c, reward per step with a hook held (--end-to-end; default 0.1)")
    p.add_argument("--observation", default=None,
                   help="hook agents' observation (HookDisentangleEnv checks it): egocentric (the default: "
                        "grasped hook first, keypoints relative to the tip), world (the paper's state "
                        "with a one-hot), egocentric-sweep (egocentric plus each action's kinematic sweep) or egocentric-step "
                        "(egocentric plus the fraction of the episode's actions taken)")
    p.add_argument("--hold", default=None, choices=("authors", "firm"),
                   help="the gripper's hold in every episode after the grasp (--task): authors (the default, as "
                        "gam run's: 9 N per finger x pad friction 0.3, drops near the GAM authors' rate) or firm "
                        "(20 N x 1.0, the gripper the TAGs are grasped with; every agent trained before the option)")
    p.add_argument("--train-scenes", type=finite_float, default=None,
                   help="train from the TAGs of this fraction of the train scenes only, in (0, 1] (--task; a "
                        "seeded draw of scenes per --seed, recorded in the agent's meta; default: every train scene)")
    p.add_argument("--hidden-sizes", default=None, type=comma_list(int, minimum=1, what="layer widths"), help="Q network layers, e.g. 256,256,256 (default)")
    p.add_argument("--preset", default="default", choices=sorted(PRESETS),
                   help="named DQNConfig values the flags apply over: default (the class's) or paper "
                        "(the paper's hyperparameters, docs/reference.md)")
    p.add_argument("--no-progress", action="store_true", help="no progress bar")
    names = add_config_flags(p, DQNConfig, _SKIP)
    p.set_defaults(func=_train, config_fields=names)
