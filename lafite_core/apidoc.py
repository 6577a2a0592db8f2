"""``python -m lafite_core.apidoc > docs/api.md``: the public API and the record formats, one page.

A test regenerates the page and compares it with ``docs/api.md``, and checks the record tables
against what a real run writes, so the reference cannot drift from the code.
"""

from __future__ import annotations

import dataclasses
import inspect
from typing import Any

UNITS = """\
## Units

- Positions and distances are metres in robosuite's world frame (z up; the table top is at about
  0.8 m); the scene text rounds them to millimetres and speaks of changes in centimetres.
- `ScheduleContext.step`, `Query.step` and `feedback.jsonl`'s `step` count **vector steps**
  (one step of every env at once, from 0); `episode_step` / `SceneState.step` count steps of one
  env's episode (from 0 at the reset). `train.total_steps`, `metrics.csv`'s `env_steps` and
  every "steps to 50% success" count **env steps** (all envs together): a vector step of 16 envs
  is 16 env steps.
- Actions are 4 numbers in [-1, 1]: the end effector's x, y, z motion (OSC_POSITION, scaled by
  robosuite to at most 5 cm per step) and the gripper (+1 close, -1 open). 20 control steps per
  second (`env.control_freq`).
- `Verdict.score` is +1 (good move), -1 (bad move) or 0 (neutral, no answer, or an error); the
  agent trains on `r = r_env + w * score` (`feedback.weight`).
"""

FEEDBACK_FIELDS = {
    "step": "vector step of the query (0-based)",
    "env": "env index",
    "episode_step": "step of that env's episode at the query (the transition's end)",
    "phase": "task phase of the reference state (approach, grasp, lift, ...)",
    "schedule_reason": "why the scheduler asked (e.g. every_k, episode_end, budget 12/200)",
    "source": "the teacher's name (replays: replay:<recorded source>)",
    "score": "+1, -1 or 0",
    "verdict": "good, bad or neutral",
    "response": "the teacher's text (an LLM's reply, the oracle's reason, the key a person pressed)",
    "latency_s": "seconds the answer took",
    "error": "why the teacher failed (then score 0), else null",
    "info": "the teacher's accounting: tokens, cost_usd, tool_calls, server, reaction_s, p_good ...",
    "scene_text": "exactly the text the teacher was shown",
    "before": "the reference state (SceneState.to_dict)",
    "after": "the state now (SceneState.to_dict)",
    "advice": "only where the teacher advised (feedback.advice): [dx, dy, dz, gripper], each -1, 0 or +1, "
    "world axes, gripper +1 closes; for the actions until the env's next query",
}

EVAL_FIELDS = {
    "episodes": "evaluation episodes (deterministic policy, teacher off)",
    "seed": "seed of the first episode (episode i: seed + i)",
    "success_rate": "fraction of episodes that solved the task",
    "mean_env_return": "mean environment return (as metrics.csv)",
    "mean_episode_length": "mean steps per episode",
    "per_episode": "one {seed, success, return, length} per episode",
    "task": "the task",
    "source": "the teacher during training",
    "train_seed": "train.seed",
    "train_env_steps": "env steps trained",
    "teacher_errors": "failed queries over the whole run",
    "first_teacher_error": "the first failure's message, or null",
}


def _summary(obj: Any) -> str:
    doc = inspect.getdoc(obj) or ""
    return doc.split("\n\n", 1)[0].replace("\n", " ").strip()


def _entry(name: str, obj: Any) -> list[str]:
    lines = [f"### `{name}`", "", f"`from lafite_core import {name}`", ""]
    if inspect.isclass(obj):
        bases = ", ".join(f"{b.__module__}.{b.__qualname__}" for b in obj.__bases__ if b is not object)
        lines += [f"class `{name}({bases})`" if bases else f"class `{name}`", ""]
        lines += [_summary(obj), ""]
        if dataclasses.is_dataclass(obj):
            lines += ["| field | type | default |", "|---|---|---|"]
            for f in dataclasses.fields(obj):
                default = "" if f.default is dataclasses.MISSING else repr(f.default)
                if f.default_factory is not dataclasses.MISSING:  # type: ignore[misc]
                    default = "(factory)"
                lines.append(f"| `{f.name}` | `{f.type}` | {default} |")
            lines.append("")
        methods = [
            m
            for m, v in vars(obj).items()
            if callable(v) and not m.startswith("_") and (inspect.getdoc(v) or "") and m not in ("to_dict",)
        ]
        for m in methods:
            lines.append(f"- `{m}{inspect.signature(getattr(obj, m))}`: {_summary(getattr(obj, m))}")
        if methods:
            lines.append("")
    elif inspect.ismodule(obj):
        lines += [f"module `{obj.__name__}`", "", _summary(obj), ""]
        helpers = [n for n, v in vars(obj).items() if inspect.isfunction(v) and not n.startswith("_")]
        lines += [f"- `{name}.{n}{inspect.signature(getattr(obj, n))}`: {_summary(getattr(obj, n))}" for n in helpers]
        lines.append("")
    elif callable(obj) and not getattr(obj, "__module__", "lafite_core").startswith("lafite_core"):
        # another library's object (pluggy's marker): its signature is that library's to change
        lines += [f"`{name}`: pluggy's marker of hook implementations (`@hookimpl`; docs/hooks.md)", ""]
    elif callable(obj):
        lines += [f"`{name}{inspect.signature(obj)}`", "", _summary(obj), ""]
    else:
        lines += [f"`{name}`: {type(obj).__name__} (`{sorted(obj)}`)" if isinstance(obj, dict) else repr(obj), ""]
    return lines


def render() -> str:
    import lafite_core
    from lafite_core.training.runner import METRICS_FIELDS

    out = [
        "# API reference",
        "",
        "Generated by `python -m lafite_core.apidoc > docs/api.md` (a test checks it is current).",
        "Everything a plugin needs is importable from `lafite_core` itself; docs/writing-plugins.md",
        "shows how the pieces fit, docs/hooks.md lists the hooks.",
        "",
        UNITS,
        "## Names",
        "",
    ]
    for name in sorted(lafite_core.__all__, key=str.lower):
        out += _entry(name, getattr(lafite_core, name))
    out += ["## Record formats", "", "### `feedback.jsonl` (one JSON object per query)", ""]
    out += ["| field | meaning |", "|---|---|"] + [f"| `{k}` | {v} |" for k, v in FEEDBACK_FIELDS.items()]
    out += ["", "### `metrics.csv` (one row per PPO iteration)", "", "Columns, in order: "]
    out[-1] += ", ".join(f"`{c}`" for c in METRICS_FIELDS) + "."
    out += ["Counts (episodes, queries, tokens ...) are since the previous row; `env_steps` and `wall_s` are totals."]
    out += [
        "With `feedback.model`, `queries` ... `neutral` count the teacher's answers only, and the `model_*` columns "
        "(empty without a model) hold: `model_answers` and `model_questions` (totals: answers it trained on, "
        "questions the teacher was asked), `model_verdicts` (queries it answered in this row) and the shares of "
        "them it called good / bad / neutral, `model_accuracy` (prequential: its prediction of each of the last "
        "`window` answers before training on it), `model_train_s` and `model_predict_s` (seconds in this row)."
    ]
    out += ["", "### `eval.json` (after training; `lafite eval` writes `eval-<checkpoint>-<N>ep.json`)", ""]
    out += [
        "`lafite eval`'s files add `checkpoint` (the file evaluated) and `policy` (`deterministic`, or with "
        "`--stochastic` `stochastic`: actions sampled from the policy, torch seeded with `eval.seed`; written to "
        "`eval-<checkpoint>-<N>ep-stochastic.json`).",
        "",
    ]
    out += ["| field | meaning |", "|---|---|"] + [f"| `{k}` | {v} |" for k, v in EVAL_FIELDS.items()]
    return "\n".join(out).rstrip() + "\n"


if __name__ == "__main__":
    print(render(), end="")
