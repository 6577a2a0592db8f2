"""Tasks: what a Lafite task is (:class:`TaskSpec`) and the built-in robosuite Panda tasks.

A task names its robosuite environment, the objects a teacher can see, its phases, the
geometry its rules refer to, how to read its scene (``scene``) and, optionally, its own prompt
texts (``prompts``): everything the core needs is on the :class:`TaskSpec`, so a plugin's task
(``register_tasks``) is a task like the built-in ones. :func:`lafite_core.plugins.get_task` finds
any registered task by name. Nothing here imports robosuite; the environment is built lazily by
:mod:`lafite_core.envs.panda_env`.
"""

from __future__ import annotations

import math
from collections.abc import Callable, Mapping, Sequence
from dataclasses import asdict, dataclass, field, replace
from importlib import resources
from typing import Any

from lafite_core.envs import scenes
from lafite_core.envs.scenes import CLEARANCE
from lafite_core.feedback.rule_text import rules_prompt
from lafite_core.feedback.rules import Rules
from lafite_core.options import parse_options
from lafite_core.values import SceneState, Transition

SceneFn = Callable[[Any], tuple[dict[str, Any], bool, dict[str, float]]]
"""A task's :attr:`TaskSpec.scene`: the robosuite env to ``(objects, grasped, measures)``."""

GOAL_COLUMN = 0.01
"""Metres off the goal's vertical axis within which an object carried to a goal below
``clearance_z`` goes straight down to it (Stack: cubeA onto cubeB; NutAssemblySquare: the nut
down the peg). Past it, over :data:`GOAL_EDGE`, the way is over the clearance height."""

GOAL_EDGE = 0.01
"""Metres past :data:`GOAL_COLUMN` over which the way down turns into the way over (no cliff at
the column's edge: a jittery policy coming down the middle is not judged by its worst step)."""


@dataclass(frozen=True)
class TaskSpec:
    """A manipulation task as Lafite sees it.

    Attributes:
        name: config name, e.g. ``"lift"``.
        env_id: gymnasium id, e.g. ``"lafite/PandaLift-v0"``.
        robosuite_env: robosuite environment class name, e.g. ``"Lift"``.
        description: one sentence a teacher reads.
        objects: names in ``SceneState.objects`` besides ``"gripper"``.
        reach: object the gripper must reach (and grasp, when ``grasp`` is true).
        carry: object that must be moved to ``goal`` (``None``: nothing is carried).
        goal: object/point the ``carry`` object must reach.
        goal_measure: ``SceneState.measures`` key that must increase instead (e.g. door angle).
        grasp: whether the task needs the gripper to close on ``reach``.
        release: whether the object must be let go at the goal (stack, pick-place).
        phases: phase names in order.
        robosuite_kwargs: extra keyword arguments for ``robosuite.make``.
        near: distance (m) under which the gripper counts as at the ``reach`` object.
        settle_steps: still steps run inside ``reset`` (objects robosuite drops into place land).
        top: metres from the ``reach`` object's centre up to its top: what
            ``feedback.rules.from_above: true`` needs to judge the approach as the way in from
            above (Lift's and Stack's cubes: 0.02; ``None``: unknown, and the option is refused).
            A scene that reports ``<reach>_top_z`` is judged from above by default, and its
            measure comes first.
        horizon: steps an episode gets unless ``env.horizon`` says otherwise; long enough for the
            scripted solution of ``benchmarks/scripted.py`` (PickPlaceCan and the nut need over 100).
        scene: reads the scene from the robosuite env (see :mod:`lafite_core.envs.scenes`).
        prompts: this task's own prompt templates by kind (``"observer"``, ``"evaluator"``),
            with the placeholders of :meth:`fill_prompt`; a kind not given uses the shipped
            generic template (``lafite_core/prompts/generic_<kind>.txt``).
        rules: the thresholds of its teaching rules (:class:`~lafite_core.feedback.rules.Rules`):
            the rule oracle, the scene text and the evaluator prompt all read them;
            ``feedback.rules`` overrides them for a run (:meth:`with_rules`).
        features: what a feedback model (``feedback.model``) reads of a motion, when not the
            built-in :func:`~lafite_core.feedback.model.transition_features`.

    An inconsistent spec (``reach`` not among ``objects``, a goal without enough phases, a
    prompt with an unknown placeholder) raises ``ValueError`` naming the field.
    """

    name: str
    env_id: str
    robosuite_env: str
    description: str
    objects: tuple[str, ...]
    reach: str
    carry: str | None = None
    goal: str | None = None
    goal_measure: str | None = None
    grasp: bool = True
    release: bool = False
    phases: tuple[str, ...] = ("approach", "grasp", "lift")
    robosuite_kwargs: dict[str, Any] = field(default_factory=dict)
    near: float = 0.03
    """Distance (m) under which the gripper counts as at the ``reach`` object."""
    top: float | None = None
    """Metres from the ``reach`` object's centre to its top (``feedback.rules.from_above``)."""
    settle_steps: int = 0
    """Still steps run inside ``reset`` so that objects robosuite drops into place have landed."""
    horizon: int = 100
    """Default episode length in steps (``env.horizon`` overrides it)."""
    scene: SceneFn | None = field(default=None, compare=False)
    """Reads the scene from the robosuite env: ``(objects, grasped, measures)`` (:mod:`lafite_core.envs.scenes`)."""
    prompts: Mapping[str, str] = field(default_factory=dict, compare=False)
    """Prompt templates by kind (``"observer"``, ``"evaluator"``) over the generic ones."""
    rules: Rules = field(default_factory=Rules)
    """The teaching rules' thresholds (``feedback.rules`` overrides them)."""
    features: Callable[[TaskSpec, Transition], Sequence[float]] | None = field(default=None, compare=False)
    """A feedback model's input for a motion (``None``: :func:`~lafite_core.feedback.model.transition_features`)."""

    def __post_init__(self) -> None:
        where = f"task {self.name!r}"
        if not self.objects or "gripper" in self.objects:
            raise ValueError(
                f"{where}: objects must name the scene's objects besides 'gripper'; received {self.objects!r}"
            )
        for key in ("reach", "carry", "goal"):
            value = getattr(self, key)
            if value is not None and value not in self.objects:
                raise ValueError(f"{where}: {key} {value!r} is not one of its objects {list(self.objects)}")
        if (self.carry is None) != (self.goal is None):
            raise ValueError(f"{where}: carry and goal go together; received carry={self.carry!r}, goal={self.goal!r}")
        if self.goal_measure is None and self.carry is None:
            raise ValueError(f"{where}: set carry and goal (an object to bring to a goal) or goal_measure")
        least = 2 if self.goal_measure is not None else 3
        if len(self.phases) < least:
            raise ValueError(
                f"{where}: phases {self.phases!r} needs at least {least} names (approach, grasp, then "
                f"{'the measure' if self.goal_measure else 'carrying'} phases)"
            )
        if self.release and self.carry is None:
            raise ValueError(f"{where}: release needs carry and goal")
        if isinstance(self.horizon, bool) or not isinstance(self.horizon, int) or self.horizon < 1:
            raise ValueError(f"{where}: horizon must be an integer number of steps >= 1; received {self.horizon!r}")
        unknown = sorted(set(self.prompts) - {"observer", "evaluator"})
        if unknown:
            raise ValueError(
                f"{where}: prompts has unknown kind(s) {unknown}; valid kinds are ['evaluator', 'observer']"
            )
        for kind, template in self.prompts.items():
            problem = self.placeholder_error(template)
            if problem:
                raise ValueError(f"{where}: prompts[{kind!r}] has a {problem}")

    def with_rules(self, overrides: Mapping[str, Any] | None) -> TaskSpec:
        """This task with ``overrides`` (``feedback.rules``) over its rules; bad values raise ``ValueError``.

        Example:
            >>> BUILTIN_TASKS["lift"].with_rules({"move": 0.01}).rules.move
            0.01
        """
        if not overrides:
            return self
        rules = parse_options(Rules, {**asdict(self.rules), **overrides}, "feedback.rules")
        if self.top is None and (rules.from_above or rules.grasp_xy is not None):
            able = sorted(n for n, t in BUILTIN_TASKS.items() if t.top is not None)
            if rules.from_above:
                raise ValueError(
                    f"feedback.rules.from_above: task {self.name!r} does not know the top of its {self.reach!r} "
                    f"(TaskSpec.top); it works on {able}. Remove the option, or give the task a top "
                    f"(a scene that reports '{self.reach}_top_z' is judged from above without the option)"
                )
            raise ValueError(
                f"feedback.rules.grasp_xy: task {self.name!r} does not grasp its {self.reach!r} around a "
                f"vertical axis (no TaskSpec.top: a handle or a bar); it works on {able}. Remove the option"
            )
        return replace(self, rules=rules)

    def phase(self, scene: SceneState) -> str:
        """The phase ``scene`` is in, from privileged state.

        Example:
            >>> s = SceneState(objects={"gripper": (0, 0, 1), "cube": (0, 0, 0.83), "goal": (0, 0, 0.9)})
            >>> BUILTIN_TASKS["lift"].phase(s)
            'approach'
        """
        if scene.success:
            return "done"
        if self.goal_measure is not None:
            if scene.distance("gripper", self.reach) > self.near:
                return self.phases[0]
            if self.grasp and len(self.phases) > 2 and not scene.gripper_closed:
                return self.phases[1]
            return self.phases[-1]
        if not scene.grasped:
            if scene.distance("gripper", self.reach) > self.near:
                return self.phases[0]
            return self.phases[1]
        if self.release and self.carry and self.goal and self.at_goal(scene):
            return self.phases[-1]
        return self.phases[2]

    def at_goal(self, scene: SceneState) -> bool:
        """Whether the carried object is over its goal (within 2 cm horizontally, 3 cm vertically)."""
        assert self.carry and self.goal
        c, g = scene.position(self.carry), scene.position(self.goal)
        return abs(c[0] - g[0]) < 0.02 and abs(c[1] - g[1]) < 0.02 and abs(c[2] - g[2]) < 0.03

    def carry_distance(self, scene: SceneState) -> float:
        """How far the carried object is from its goal (m), along the way it has to go.

        The straight line, unless the scene reports a :data:`~lafite_core.envs.scenes.CLEARANCE` height ``h``: then the
        way over the obstacles, up (or down) to ``h``, across to above the goal and to the goal's
        height, ``|h - z| + horizontal distance + |h - goal z|``. On PickPlaceCan (goal at ``h``)
        lifting the can over the bin walls is progress at its full height, where along the
        straight line it barely shortens the distance.

        Where the goal is below ``h`` (on top of an obstacle: cubeB, the peg), the object within
        :data:`GOAL_COLUMN` of the goal's axis goes straight down to it (blended over
        :data:`GOAL_EDGE`), so that lowering it there is progress. The straight lines from the
        table run into cubeB's side and the peg, whose top is 9 cm above the nut's goal: along
        them lifting cubeA beside cubeB, or the nut, is no progress, so even a scripted solution's
        carry would be judged mostly neutral (docs/results.md, "The other tasks").

        The rule oracle judges the carry by this distance, and the scene text an LLM or person
        reads gives it (:func:`lafite_core.feedback.describe.describe_transition`).

        Example:
            >>> s = SceneState(objects={"gripper": (0, 0, 1), "cubeA": (0.1, 0, 0.85),
            ...     "cubeB": (0, 0, 0.83), "goal": (0, 0, 0.87)}, measures={CLEARANCE: 0.90})
            >>> round(BUILTIN_TASKS["stack"].carry_distance(s), 3)  # up 5 cm, across 10, down 3
            0.18
        """
        if not (self.carry and self.goal):
            raise ValueError(f"task {self.name!r} carries nothing to a goal (carry and goal are not set)")
        h = scene.measures.get(CLEARANCE)
        if h is None:
            return scene.distance(self.carry, self.goal)
        c, g = scene.position(self.carry), scene.position(self.goal)
        across = math.hypot(c[0] - g[0], c[1] - g[1])
        over = abs(h - c[2]) + across + abs(h - g[2])
        if g[2] >= h:
            return over
        blocked = min(1.0, max(0.0, (across - GOAL_COLUMN) / GOAL_EDGE))
        return (1.0 - blocked) * math.dist(c, g) + blocked * over

    def prompt(self, kind: str, tools_text: str = "") -> str:
        """This task's prompt ``kind`` (``"observer"`` or ``"evaluator"``), filled in.

        The template is ``prompts[kind]`` when the task has one, else the shipped generic one.
        """
        if kind not in ("observer", "evaluator"):
            raise ValueError(f"prompt kind must be 'observer' or 'evaluator'; received {kind!r}")
        template = self.prompts.get(kind)
        if template is None:
            path = resources.files("lafite_core") / "prompts" / f"generic_{kind}.txt"
            template = path.read_text(encoding="utf-8")
        return self.fill_prompt(template, tools_text)

    def placeholder_error(self, template: str) -> str | None:
        """What is wrong with ``template``'s placeholders ("bad placeholder (...); valid: ..."), or ``None``."""
        try:
            self.fill_prompt(template)
        except (KeyError, AttributeError, IndexError, ValueError) as exc:
            return (
                f"bad placeholder ({type(exc).__name__}: {exc}); valid: {{task.reach}}, {{task.name}}, "
                "{objects}, {phases}, {rules}, {grasp_rule}, {goal_rule}, {tools} (write {{ }} for a literal brace)"
            )
        return None

    def fill_prompt(self, template: str, tools_text: str = "") -> str:
        """Fill ``{task.*}``, ``{objects}``, ``{phases}``, ``{rules}``, ``{grasp_rule}``, ``{goal_rule}``, ``{tools}``.

        ``{rules}`` is the whole ordered rule list with this task's thresholds
        (:func:`~lafite_core.feedback.rule_text.rules_prompt`); ``{grasp_rule}`` and ``{goal_rule}``
        are the older one-line summaries, kept for prompt files that use them.
        """

        if self.goal_measure:
            goal_rule = f"- {self.phases[-1]}: a good move increases {self.goal_measure}; decreasing it is bad."
        elif self.carry and self.goal:
            goal_rule = (
                f"- {', '.join(self.phases[2:])}: while holding it, a good move brings the {self.carry} "
                f"closer to the {self.goal}; moving it away is bad."
            )
        else:
            goal_rule = ""
        grasp_rule = (
            f"- grasp: at the {self.reach}, moving toward its centre, closing the gripper on it or "
            "grasping it is good; opening it again or leaving is bad."
            if self.grasp
            else ""
        )
        return template.format(
            task=self,
            grasp_rule=grasp_rule,
            objects=", ".join(self.objects),
            phases=", ".join(self.phases),
            goal_rule=goal_rule,
            rules=rules_prompt(self),
            tools=tools_text,
        ).strip()


BUILTIN_TASKS: dict[str, TaskSpec] = {
    t.name: t
    for t in [
        TaskSpec(
            name="lift",
            scene=scenes.lift,
            env_id="lafite/PandaLift-v0",
            robosuite_env="Lift",
            description="Pick up the red cube from the table and lift it.",
            objects=("cube", "goal"),
            reach="cube",
            carry="cube",
            goal="goal",
            phases=("approach", "grasp", "lift"),
            top=0.02,  # robosuite's Lift cube: half-size 0.020-0.022
        ),
        TaskSpec(
            name="stack",
            scene=scenes.stack,
            env_id="lafite/PandaStack-v0",
            robosuite_env="Stack",
            description="Pick up the red cube (cubeA) and place it on top of the green cube (cubeB).",
            objects=("cubeA", "cubeB", "goal"),
            reach="cubeA",
            carry="cubeA",
            goal="goal",
            release=True,
            phases=("approach", "grasp", "transport", "place"),
            top=0.02,  # robosuite's Stack cubeA: half-size 0.02
        ),
        TaskSpec(
            name="door",
            scene=scenes.door,
            env_id="lafite/PandaDoor-v0",
            robosuite_env="Door",
            description="Reach the door handle and pull the door open.",
            objects=("handle", "door"),
            reach="handle",
            goal_measure="door_angle",
            phases=("approach", "grasp", "open"),
            robosuite_kwargs={"use_latch": False},
            near=0.04,
        ),
        TaskSpec(
            name="pick_place_can",
            scene=scenes.pick_place_can,
            env_id="lafite/PandaPickPlaceCan-v0",
            robosuite_env="PickPlaceCan",
            description="Pick up the can and drop it into its compartment of the target bin.",
            objects=("can", "goal"),
            reach="can",
            carry="can",
            goal="goal",
            release=True,
            phases=("approach", "grasp", "transport", "place"),
            top=0.04,  # the standing can's half-height; its scene's can_top_z (lying too) comes first
            horizon=200,  # its scripted solution needs over 100 (docs/results.md, "The other tasks")
        ),
        TaskSpec(
            name="nut_assembly_square",
            scene=scenes.nut_assembly_square,
            env_id="lafite/PandaNutAssemblySquare-v0",
            robosuite_env="NutAssemblySquare",
            description="Grasp the square nut by its handle and fit it onto the square peg.",
            objects=("nut_handle", "nut", "goal"),
            reach="nut_handle",
            carry="nut",
            goal="goal",
            release=True,
            phases=("approach", "grasp", "transport", "place"),
            settle_steps=4,
            horizon=200,  # its scripted solution needs over 100 (docs/results.md, "The other tasks")
        ),
    ]
}


def builtin_task(name: str) -> TaskSpec:
    """The built-in task ``name``; any other name raises ``ValueError`` that says where plugin tasks are
    found (:func:`lafite_core.plugins.get_task`: this layer does not reach up to the plugins).

    Example:
        >>> builtin_task("lift").robosuite_env
        'Lift'
    """
    if name not in BUILTIN_TASKS:
        raise ValueError(
            f"unknown built-in task {name!r} (built-in: {sorted(BUILTIN_TASKS)}); for a plugin's task pass its "
            "TaskSpec, e.g. lafite_core.plugins.get_task(name)"
        )
    return BUILTIN_TASKS[name]
