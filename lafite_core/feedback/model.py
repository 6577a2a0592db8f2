"""Feedback models: learn a teacher's verdicts from its answers (``feedback.model``).

A :class:`FeedbackModel` maps the features of a motion (:func:`transition_features`, computed
from its two :class:`~lafite_core.values.SceneState` s) to the probabilities of a bad move, no
verdict and a good move. :mod:`lafite_core.feedback.asking` trains it online on the teacher's
answers and lets it answer the queries the teacher is not asked.

Built in: ``ensemble`` (:class:`EnsembleModel`), a few small torch MLPs, each trained on its own
bootstrap of the answers; where they disagree, the teacher's answer is worth most. A plugin adds
its own with the ``register_feedback_models`` hook: ``register(name, factory)`` with
``factory(task, options, seed) -> FeedbackModel`` (decorate it with
:func:`~lafite_core.options.declare_options` to get its options parsed and listed).
"""

from __future__ import annotations

import copy
import math
from abc import ABC, abstractmethod
from collections.abc import Sequence
from dataclasses import dataclass
from typing import TYPE_CHECKING, Any

import numpy as np

from lafite_core.options import check_fields, declare_options, option
from lafite_core.values import SceneState, Transition

if TYPE_CHECKING:
    from lafite_core.envs.tasks import TaskSpec

MIN_SCALE = 0.01
"""The smallest spread a feature is standardised by (a flag that was always 0 among the answers)."""
MAX_Z = 5.0
"""Standardised features are clipped to this many spreads."""
CLASSES = (-1, 0, 1)
"""The verdict of each column of a model's probabilities: bad, neutral, good."""


def _vec(a: Sequence[float], b: Sequence[float]) -> list[float]:
    return [a[0] - b[0], a[1] - b[1], a[2] - b[2]]


def _scene_part(task: TaskSpec, s: SceneState) -> list[float]:
    g = s.position("gripper")
    out: list[float] = []
    for name in task.objects:
        rel = _vec(s.position(name), g)
        out += [*rel, math.hypot(*rel)]
    for i, a in enumerate(task.objects):  # the objects relative to each other
        for b in task.objects[i + 1 :]:
            rel = _vec(s.position(a), s.position(b))
            out += [*rel, math.hypot(*rel)]
    out += [s.gripper_opening, float(s.gripper_closed), float(s.grasped), float(s.success)]
    out.append(s.distance("gripper", task.reach))
    if task.carry and task.goal:
        out.append(task.carry_distance(s))
    out += [s.measures[k] for k in sorted(s.measures)]
    return out


def transition_features(task: TaskSpec, tr: Transition) -> list[float]:
    """The built-in features of a motion: what the task's scene says, before and after, and its changes.

    The phase of the reference state (one-hot over the task's phases and ``done``); per scene
    each object relative to the gripper and to the other objects (vector and distance), the
    finger opening, the closed / grasped / solved flags, the distance to the object to reach,
    the carried object's distance to its goal along its way (:meth:`TaskSpec.carry_distance`)
    and the scene's measures; then the after-minus-before change of each, and the motion's
    length in steps. A task may give its own (:attr:`TaskSpec.features`).

    Example:
        >>> from lafite_core.feedback.loop import probe_query
        >>> from lafite_core.envs.tasks import BUILTIN_TASKS
        >>> lift = BUILTIN_TASKS["lift"]
        >>> q = probe_query(lift, lambda task, tr: "")
        >>> len(transition_features(lift, q.transition))
        59
    """
    phase = task.phase(tr.before)
    onehot = [float(phase == p) for p in (*task.phases, "done")]
    b, a = _scene_part(task, tr.before), _scene_part(task, tr.after)
    if len(a) != len(b):
        raise ValueError(f"task {task.name!r}: the two scenes of a motion report different measures")
    steps = float(tr.after.step - tr.before.step)
    return onehot + b + a + [y - x for x, y in zip(b, a)] + [steps / 10.0]


def features_of(task: TaskSpec) -> Any:
    """The function a feedback model reads a motion of ``task`` with: the task's own
    :attr:`~lafite_core.envs.tasks.TaskSpec.features`, else :func:`transition_features`."""
    return task.features or transition_features


def check_features(task: TaskSpec) -> None:
    """The task's features (:func:`~lafite_core.feedback.model.features_of`) of a made-up motion of
    its scene are a flat list of finite numbers, or one line saying what they are: features that
    fail mid-run would end the run. A made-up scene cannot hold every measure a real one reports
    (``clearance_z`` ...): a measure it lacks reads 0 here."""
    from collections import defaultdict
    from dataclasses import replace

    from lafite_core.feedback.track import probe_query

    probe = probe_query(task, lambda t, tr: "").transition
    before, after = (replace(s, measures=defaultdict(float, s.measures)) for s in (probe.before, probe.after))
    try:
        x = np.asarray(features_of(task)(task, replace(probe, before=before, after=after, previous=before)))
        with np.errstate(over="ignore"):  # as the model stores them: a number too large for float32 is inf
            x = x.astype(np.float32)
    except Exception as exc:  # noqa: BLE001 - a plugin task's function: whatever it raises is reported
        raise ValueError(
            f"feedback.model: the features of task {task.name} fail on a made-up motion of its scene "
            f"({type(exc).__name__}: {exc}); TaskSpec.features must take any Transition of the task"
        ) from None
    if x.ndim != 1 or not x.size or not np.isfinite(x).all():
        raise ValueError(
            f"feedback.model: the features of task {task.name} on a made-up motion are "
            f"{np.array2string(x, threshold=8)} (shape {x.shape}, as float32); expected a flat, non-empty "
            "list of finite numbers"
        )


class FeedbackModel(ABC):
    """Learns transition features -> verdict probabilities from a teacher's answers.

    :meth:`fit` is called with all the answers so far (it may continue from its last fit);
    :meth:`predict` returns each member's probabilities (one member for a model that is no
    ensemble). Training and prediction must be deterministic given the ``seed`` the factory
    gets: a run's answers, and so the run, depend on them.
    """

    name = "?"

    @abstractmethod
    def fit(self, x: np.ndarray, y: np.ndarray) -> None:
        """Train on ``x`` (answers x features, float32) and ``y`` (class indices into :data:`CLASSES`)."""

    @abstractmethod
    def predict(self, x: np.ndarray) -> np.ndarray:
        """Probabilities of shape (members, len(x), 3), columns in :data:`CLASSES` order."""

    def state_dict(self) -> dict[str, Any]:
        """Everything needed to continue (weights, optimizer, generator) in ``resume.pt``."""
        return {}

    def load_state_dict(self, state: dict[str, Any]) -> None:
        """Restore what :meth:`state_dict` returned."""


@dataclass(frozen=True)
class EnsembleOptions:
    members: int = option(5, ge=1)
    """MLPs in the ensemble, each trained on its own bootstrap of the answers."""
    hidden: int = option(64, ge=1)
    """Units in each of an MLP's two hidden layers."""
    steps: int = option(200, ge=1)
    """Adam steps per member at each fit (continuing from the last fit's weights)."""
    batch: int = option(256, ge=1)
    """Answers per step."""
    lr: float = option(3e-3, gt=0)
    """Adam's learning rate."""
    weight_decay: float = option(1e-2, ge=0)
    """Adam's L2 penalty."""

    def __post_init__(self) -> None:
        check_fields(self, "feedback.model")


class EnsembleModel(FeedbackModel):
    """A few small MLPs (features -> 2 x ``hidden`` tanh -> 3 logits) on standardised inputs,
    trained together as one batched network (each member on its own bootstrap of the answers)."""

    name = "ensemble"

    def __init__(self, options: EnsembleOptions | None = None, seed: int = 0) -> None:
        import torch

        self.options = options or EnsembleOptions()
        self.generator = torch.Generator().manual_seed(int(seed) + 1_000_003)
        self.params: list[Any] = []
        """Per layer weight (members, in, out) and bias (members, 1, out)."""
        self.optim: Any = None
        self.mean: np.ndarray | None = None
        self.scale: np.ndarray | None = None

    def _build(self, n_features: int) -> None:
        import torch

        k, h = self.options.members, self.options.hidden
        self.params = []
        for fan_in, fan_out in ((n_features, h), (h, h), (h, 3)):
            bound = 1.0 / math.sqrt(fan_in)
            w = (torch.rand(k, fan_in, fan_out, generator=self.generator) * 2 - 1) * bound
            self.params += [w.requires_grad_(), torch.zeros(k, 1, fan_out, requires_grad=True)]
        self.optim = torch.optim.Adam(self.params, lr=self.options.lr, weight_decay=self.options.weight_decay)

    def _inputs(self, x: np.ndarray) -> Any:
        """Standardised features, clipped to +-:data:`MAX_Z` (a value never seen among the answers)."""
        import torch

        z = np.clip((x - self.mean) / self.scale, -MAX_Z, MAX_Z)
        return torch.as_tensor(z, dtype=torch.float32)

    def _logits(self, xs: Any) -> Any:
        """``xs`` (members, n, features) -> logits (members, n, 3)."""
        import torch

        w1, b1, w2, b2, w3, b3 = self.params
        hidden = torch.tanh(torch.baddbmm(b1, xs, w1))
        hidden = torch.tanh(torch.baddbmm(b2, hidden, w2))
        return torch.baddbmm(b3, hidden, w3)

    def fit(self, x: np.ndarray, y: np.ndarray) -> None:
        import torch

        # the rollout is collected under torch.inference_mode: train outside it
        with torch.inference_mode(False), torch.enable_grad():
            self._fit(x, y)

    def _fit(self, x: np.ndarray, y: np.ndarray) -> None:
        import torch

        if not self.params:
            self._build(x.shape[1])
        # standardised on all the answers so far, again at each fit: the first answers (a random
        # policy far from the cube) hold constant grasp and lift features, whose later values a
        # scale taken from them would blow up
        self.mean, self.scale = x.mean(axis=0), np.maximum(x.std(axis=0), MIN_SCALE)
        xs = self._inputs(x)
        ys = torch.as_tensor(y, dtype=torch.long)
        n, k = len(xs), self.options.members
        boot = torch.randint(0, n, (k, n), generator=self.generator)  # each member's answers
        batch = min(n, self.options.batch)
        for _ in range(self.options.steps):
            pick = torch.gather(boot, 1, torch.randint(0, n, (k, batch), generator=self.generator))
            logits = self._logits(xs[pick])
            loss = torch.nn.functional.cross_entropy(logits.reshape(-1, 3), ys[pick].reshape(-1)) * k
            self.optim.zero_grad()
            loss.backward()
            self.optim.step()

    def predict(self, x: np.ndarray) -> np.ndarray:
        import torch

        if not self.params:
            return np.full((1, len(x), 3), 1.0 / 3, dtype=np.float32)
        with torch.no_grad():
            xs = self._inputs(x)
            return torch.softmax(self._logits(xs.expand(self.options.members, -1, -1)), dim=-1).numpy()

    def state_dict(self) -> dict[str, Any]:
        return {
            "params": [p.detach().clone() for p in self.params],
            "optim": copy.deepcopy(self.optim.state_dict()) if self.optim is not None else None,  # a snapshot
            "mean": self.mean,
            "scale": self.scale,
            "generator": self.generator.get_state(),
        }

    def load_state_dict(self, state: dict[str, Any]) -> None:
        import torch

        with torch.inference_mode(False):
            self.mean, self.scale = state["mean"], state["scale"]
            if state["params"]:
                self._build(len(self.mean))  # draws initial weights: before the generator is restored
                with torch.no_grad():
                    for p, saved in zip(self.params, state["params"], strict=True):
                        p.copy_(saved)
                self.optim.load_state_dict(state["optim"])
            self.generator.set_state(state["generator"])


@declare_options(EnsembleOptions, "feedback.model")
def make_ensemble(task: TaskSpec, options: EnsembleOptions, seed: int = 0) -> EnsembleModel:
    """Build :class:`EnsembleModel` from ``feedback.model`` (:class:`EnsembleOptions`)."""
    return EnsembleModel(options, seed)


BUILTIN = {"ensemble": make_ensemble}
"""The built-in feedback models by name."""
