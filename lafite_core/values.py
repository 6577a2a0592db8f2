"""Typed values that flow between the environment, the feedback loop and the teachers."""

from __future__ import annotations

import math
from dataclasses import dataclass, field
from typing import Any

Vec3 = tuple[float, float, float]


@dataclass(frozen=True)
class SceneState:
    """What a teacher may know about one instant of a scene (privileged, low-dimensional).

    Attributes:
        objects: named 3-D positions in metres, world frame; always includes ``"gripper"``.
        gripper_opening: distance between the two fingers in metres (Panda: ~0.08 open, ~0 closed).
        gripper_closed: whether the last command closed the gripper.
        grasped: whether the gripper holds the task's target object.
        success: whether the task is solved in this state.
        measures: task-specific scalars (e.g. ``{"door_angle": 0.12}``).
        step: step index inside the episode (0 right after reset).
    """

    objects: dict[str, Vec3]
    gripper_opening: float = 0.0
    gripper_closed: bool = False
    grasped: bool = False
    success: bool = False
    measures: dict[str, float] = field(default_factory=dict)
    step: int = 0

    def position(self, name: str) -> Vec3:
        """Position of object ``name``; raises ``KeyError`` listing the known names."""
        try:
            return self.objects[name]
        except KeyError:
            raise KeyError(f"unknown object {name!r}; this scene has {sorted(self.objects)}") from None

    def distance(self, a: str, b: str) -> float:
        """Euclidean distance in metres between objects ``a`` and ``b``."""
        return math.dist(self.position(a), self.position(b))

    def to_dict(self) -> dict[str, Any]:
        return {
            "objects": {k: [round(c, 5) for c in v] for k, v in self.objects.items()},
            "gripper_opening": round(self.gripper_opening, 5),
            "gripper_closed": self.gripper_closed,
            "grasped": self.grasped,
            "success": self.success,
            "measures": {k: round(v, 5) for k, v in self.measures.items()},
            "step": self.step,
        }

    @classmethod
    def from_dict(cls, d: dict[str, Any]) -> SceneState:
        return cls(
            objects={k: (float(v[0]), float(v[1]), float(v[2])) for k, v in d["objects"].items()},
            gripper_opening=float(d.get("gripper_opening", 0.0)),
            gripper_closed=bool(d.get("gripper_closed", False)),
            grasped=bool(d.get("grasped", False)),
            success=bool(d.get("success", False)),
            measures={k: float(v) for k, v in d.get("measures", {}).items()},
            step=int(d.get("step", 0)),
        )


@dataclass(frozen=True)
class Transition:
    """The motion a teacher judges: from the reference state ``before`` to ``after``.

    ``before`` is chosen by the feedback loop (``feedback.reference``), not by the teacher:
    the state at the last non-neutral verdict (default) or at the last query (the paper).
    """

    before: SceneState
    after: SceneState
    actions: tuple[tuple[float, ...], ...] = ()
    previous: SceneState | None = None
    """The scene one step before ``after`` (for teachers that judge only the latest step)."""
    frames: tuple[Any, ...] = field(default=(), compare=False, repr=False)
    """Camera frames (``height x width x 3`` uint8 arrays) of the motion, oldest first: the frame
    of ``before`` and one per step up to ``after``. Empty unless the envs render (``env.render``,
    or a source with :attr:`~lafite_core.feedback.sources.FeedbackSource.wants_frames`). A long motion
    keeps its first frame and the latest ones (``feedback.MAX_FRAMES_KEPT`` in all)."""


@dataclass(frozen=True)
class Query:
    """One question to a teacher: judge ``transition`` of env ``env_index`` at global ``step``."""

    env_index: int
    step: int
    task: str
    transition: Transition
    scene_text: str
    phase: str = ""


@dataclass(frozen=True)
class Verdict:
    """A teacher's answer. ``score`` is +1 (good move), -1 (bad move) or 0 (neutral / no answer).

    ``error`` is set when the teacher failed (timeout, garbage): the score is then 0.
    ``info`` holds accounting such as tokens, tool calls or a person's reaction time.
    ``advice`` (optional) says what to do from the queried state on, until the next query: one
    sign per action axis in world axes, ``(dx, dy, dz, gripper)``, each -1, 0 or +1 (gripper +1
    closes); ``None``: no advice (:mod:`lafite_core.feedback.advice`).
    """

    score: int
    text: str = ""
    source: str = ""
    latency_s: float = 0.0
    error: str | None = None
    info: dict[str, Any] = field(default_factory=dict)
    advice: tuple[int, int, int, int] | None = None

    def __post_init__(self) -> None:
        if self.score not in (-1, 0, 1):
            raise ValueError(f"Verdict.score must be -1, 0 or 1; received {self.score!r}")
        if self.advice is not None:
            a = tuple(self.advice)
            if len(a) != 4 or any(v not in (-1, 0, 1) for v in a):
                raise ValueError(
                    f"Verdict.advice must be 4 signs (dx, dy, dz, gripper), each -1, 0 or 1; received {self.advice!r}"
                )
            object.__setattr__(self, "advice", tuple(int(v) for v in a))

    @property
    def answered(self) -> bool:
        """Whether the teacher answered: no ``error``, and not a person's timeout (``info["timeout"]``).
        What is not an answer moves no reference state and trains no feedback model."""
        return self.error is None and not self.info.get("timeout")

    @property
    def label(self) -> str:
        return {1: "good", -1: "bad", 0: "neutral"}[self.score]
