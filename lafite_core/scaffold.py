"""``lafite new-plugin NAME``: write a ready-to-install plugin package into the current folder."""

from __future__ import annotations

import contextlib
import keyword
import re
import sys
from importlib.metadata import PackageNotFoundError, distribution, entry_points
from pathlib import Path

KINDS = ("source", "scheduler", "tool", "describer", "parser")

_PYPROJECT = """[build-system]
requires = ["setuptools>=68"]
build-backend = "setuptools.build_meta"

[project]
name = "lafite-plugin-{dash}"
version = "0.1.0"
description = "A Lafite plugin: {kind} {name}"
requires-python = ">=3.10"
dependencies = ["lafite"]

[project.entry-points.lafite]
{name} = "lafite_plugin_{name}"

[tool.setuptools]
packages = ["lafite_plugin_{name}"]

[tool.ruff]
line-length = 120

[tool.ruff.lint]
select = ["E", "F", "W", "I", "UP", "B"]

[tool.ruff.lint.isort]
known-first-party = ["lafite_plugin_{name}"]
"""

_HEADER = '''"""Lafite plugin {name!r} ({kind}). Installed, it is listed by `lafite plugins`."""

from __future__ import annotations

{imports}
'''

_IMPORTS = {
    "source": (
        "from dataclasses import dataclass\n\n"
        "from lafite_core import FeedbackSource, Verdict, declare_options, hookimpl, option"
    ),
    "scheduler": (
        "from dataclasses import dataclass\n\nimport numpy as np\n"
        "from lafite_core import ScheduleContext, Scheduler, declare_options, hookimpl, option"
    ),
    "tool": "from lafite_core import SceneState, ToolSpec, hookimpl",
    "describer": "from lafite_core import Transition, hookimpl",
    "parser": "from lafite_core import Verdict, hookimpl",
}

_BODIES = {
    "source": '''

@dataclass(frozen=True)
class Options:
    """``feedback.options`` of {name}: declared once; `lafite plugins --json` shows them."""

    move: float = option(0.005, gt=0)
    """Metres closer to the task's object that count as a good move."""


class Teacher(FeedbackSource):
    """Good move when the gripper got at least `move` metres closer to the task's object, else bad."""

    name = "{name}"

    def __init__(self, task, options: Options):
        self.task = task
        self.move = options.move

    def judge(self, queries):
        out = []
        for q in queries:
            t = q.transition
            progress = t.before.distance("gripper", self.task.reach) - t.after.distance("gripper", self.task.reach)
            score = 1 if progress > self.move else -1
            out.append(Verdict(score, text="good move" if score > 0 else "bad move", source=self.name))
        return out


@declare_options(Options)  # the config's dict arrives parsed; a bad value fails with one line
def make_teacher(task, options: Options, ctx=None):
    return Teacher(task, options)


@hookimpl
def register_feedback_sources(register):
    register("{name}", make_teacher)
''',
    "scheduler": '''

@dataclass(frozen=True)
class Options:
    """``feedback.schedule`` options of {name} (besides ``name``)."""

    period: int = option(2, ge=1)
    """Ask about env ``i`` on the vector steps where ``(step + i) % period == 0``."""


class Staggered(Scheduler):
    """Ask about each env every ``period`` vector steps, the envs in turn."""

    def __init__(self, num_envs, options: Options):
        self.num_envs = num_envs
        self.period = options.period

    def select(self, ctx: ScheduleContext):
        # ctx.step counts vector steps (all envs step once per vector step)
        return (ctx.step + np.arange(self.num_envs)) % self.period == 0

    def expected_queries(self, num_envs, steps, horizon):
        return num_envs * steps // self.period  # said before training starts


@hookimpl
def register_schedulers(register):
    register("{name}", declare_options(Options, "feedback.schedule")(Staggered))
''',
    "tool": """

def height(scene: SceneState, object: str) -> float:
    return scene.position(object)[2]


TOOL = ToolSpec(
    name="{name}",
    description="Height (z, metres) of a named object of the scene.",
    parameters={{"type": "object", "properties": {{"object": {{"type": "string"}}}}, "required": ["object"]}},
    function=height,
)


@hookimpl
def register_tools(register):
    register(TOOL)
""",
    "describer": """

@hookimpl
def describe_scene(task, transition: Transition):
    d0 = transition.before.distance("gripper", task.reach)
    d1 = transition.after.distance("gripper", task.reach)
    return f"{{task.description}} The gripper is {{d1:.3f}} m from the {{task.reach}} (was {{d0:.3f}} m)."
""",
    "parser": """

@hookimpl
def parse_verdict(text):
    t = text.strip().lower()
    if t in ("yes", "y", "+1"):
        return Verdict(1, text=text)
    if t in ("no", "n", "-1"):
        return Verdict(-1, text=text)
    return None  # let the next parser (the core's default) decide
""",
}

_TESTS = {
    "source": """import pytest
from lafite_core import BUILTIN_TASKS, Query, SceneState, Transition

from lafite_plugin_{name} import make_teacher


def scene(z):
    return SceneState(objects={{"gripper": (0.0, 0.0, z), "cube": (0.0, 0.0, 0.83), "goal": (0.0, 0.0, 0.9)}})


def test_closer_is_good_farther_is_bad():
    teacher = make_teacher(BUILTIN_TASKS["lift"], {{}})
    closer = Query(0, 0, "lift", Transition(scene(1.0), scene(0.95)), "")
    farther = Query(0, 0, "lift", Transition(scene(0.95), scene(1.0)), "")
    assert [v.score for v in teacher.judge([closer, farther])] == [1, -1]


def test_a_bad_option_is_one_line():
    with pytest.raises(ValueError, match="feedback.options.move: must be > 0, received -1.0"):
        make_teacher(BUILTIN_TASKS["lift"], {{"move": -1}})
""",
    "scheduler": """import numpy as np
from lafite_core import ScheduleContext

from lafite_plugin_{name} import Options, Staggered


def test_alternates():
    s = Staggered(4, Options())
    ctx = ScheduleContext(step=0, episode_steps=np.ones(4, int), scenes=[], done=np.zeros(4, bool))
    assert s.select(ctx).tolist() == [True, False, True, False]
""",
    "tool": """from lafite_core import SceneState

from lafite_plugin_{name} import TOOL


def test_height():
    s = SceneState(objects={{"gripper": (0.0, 0.0, 1.0), "cube": (0.0, 0.0, 0.83)}})
    assert TOOL.call(s, {{"object": "cube"}}) == "0.8300"
    assert TOOL.call(s, {{"object": "ball"}}).startswith("error: unknown object")
""",
    "describer": """from lafite_core import BUILTIN_TASKS, SceneState, Transition

from lafite_plugin_{name} import describe_scene


def test_text():
    a = SceneState(objects={{"gripper": (0.0, 0.0, 1.0), "cube": (0.0, 0.0, 0.83), "goal": (0.0, 0.0, 0.9)}})
    text = describe_scene(BUILTIN_TASKS["lift"], Transition(a, a))
    assert "0.170 m from the cube" in text
""",
    "parser": """from lafite_plugin_{name} import parse_verdict


def test_yes_no():
    assert parse_verdict("Yes").score == 1 and parse_verdict("no").score == -1 and parse_verdict("?") is None
""",
}

_README = """# lafite-plugin-{dash}

A Lafite {kind} plugin. Install it next to Lafite and it is found through the `lafite`
entry-point group:

```bash
pip install -e .
lafite plugins            # lists {name}
pytest                    # its own test
```

{usage}
See Lafite's docs/writing-plugins.md and docs/hooks.md.
"""

_USAGE = {
    "source": "Use it as a teacher: `lafite train CONFIG --set feedback.source={name}`.",
    "scheduler": "Use it as a schedule: `lafite train CONFIG --set feedback.schedule.name={name}`.",
    "tool": "LLM teachers can now call `{name}(object)`.",
    "describer": "It replaces the default scene text for every teacher.",
    "parser": "It parses teacher replies before the default parser.",
}


def _taken(name: str, kind: str) -> str | None:
    """What already holds ``name`` and what installing a second one would do: an installed plugin or
    package of that name, or a registered name of the same ``kind``."""
    from lafite_core.plugins import ENTRY_POINT_GROUP, collect_registry, make_plugin_manager

    installed = {ep.name for ep in entry_points(group=ENTRY_POINT_GROUP)}
    if name in installed | {"core"}:
        return f"an installed plugin is called {name!r} (lafite would load only one of the two)"
    package = f"lafite-plugin-{name.replace('_', '-')}"
    with contextlib.suppress(PackageNotFoundError):
        distribution(package)
        return f"the package {package} is installed (pip would replace it)"
    pm = make_plugin_manager(only=installed)  # all of them, whatever LAFITE_LOAD_PLUGINS says
    reg = collect_registry(pm)
    tables = {"source": reg.sources, "scheduler": reg.schedulers, "tool": reg.tools}
    if kind not in tables:
        return None  # a describer or parser registers no name
    if name in tables[kind]:
        owner = reg.owners[(kind + "s", name)]
        return f"{kind} {name!r} is registered already, by plugin {owner!r} (every lafite command would stop)"
    versions = pm.lafite_versions  # type: ignore[attr-defined]
    for p in pm.lafite_inactive:  # type: ignore[attr-defined]  # their names are unknown until they load
        if versions.get(p.name, "").startswith("lafite "):
            continue  # lafite's own (llm_openai without its extra): each registers only its own name
        fix = f"; {p.install} to check them too" if p.install and p.install not in p.reason else ""
        print(
            f"lafite: new-plugin could not check the {kind} names plugin {p.name!r} registers: it does not "
            f"load ({p.reason}){fix}",
            file=sys.stderr,
        )
    return None


def new_plugin(name: str, kind: str = "source", where: str | Path = ".") -> Path:
    """Write ``lafite-plugin-<name>/`` (pyproject, module, a passing test, README) and return its path."""
    if not re.fullmatch(r"[a-z][a-z0-9_]*", name) or keyword.iskeyword(name):
        raise ValueError(f"plugin name {name!r}: use lower-case letters, digits and _, starting with a letter")
    if kind not in KINDS:
        raise ValueError(f"--kind {kind!r}: valid kinds are {list(KINDS)}")
    clash = _taken(name, kind)
    if clash:
        raise ValueError(f"plugin name {name!r}: {clash}; choose another name")
    dash = name.replace("_", "-")
    root = Path(where) / f"lafite-plugin-{dash}"
    if root.exists():
        raise ValueError(f"{root} already exists; choose another name or folder")
    fill = {"name": name, "dash": dash, "kind": kind}
    (root / f"lafite_plugin_{name}").mkdir(parents=True)
    (root / "tests").mkdir()
    (root / "pyproject.toml").write_text(_PYPROJECT.format(**fill))
    header = _HEADER.format(imports=_IMPORTS[kind], **fill)
    (root / f"lafite_plugin_{name}" / "__init__.py").write_text(header + _BODIES[kind].format(**fill))
    (root / "tests" / f"test_{name}.py").write_text(_TESTS[kind].format(**fill))
    usage = _USAGE[kind].format(**fill)
    (root / "README.md").write_text(_README.format(usage=usage, **fill))
    return root
