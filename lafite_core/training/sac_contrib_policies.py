"""sb3-contrib's TQC and CrossQ policies with the actor on the task's observation
(``train.options.critic_anchor``; :mod:`lafite_core.training.sac_policy`). Imported only by runs
of those learners, so that the module that holds SAC's needs no sb3-contrib."""

from __future__ import annotations

from sb3_contrib.crossq.policies import CrossQPolicy
from sb3_contrib.tqc.policies import TQCPolicy

from lafite_core.training.sac_policy import TaskPartActor


class TQCCriticAnchorPolicy(TaskPartActor, TQCPolicy):
    """TQC's policy, the actor on the task's observation."""


class CrossQCriticAnchorPolicy(TaskPartActor, CrossQPolicy):
    """CrossQ's policy, the actor on the task's observation."""
