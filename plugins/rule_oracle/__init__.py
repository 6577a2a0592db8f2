"""rule_oracle: a scripted teacher that judges transitions from privileged state, by task phase."""

from lafite_core.hookspecs import hookimpl
from lafite_rule_oracle.oracle import RuleOracle, Thresholds, judge_transition

__all__ = ["RuleOracle", "Thresholds", "judge_transition"]


@hookimpl
def register_feedback_sources(register):
    register("rule_oracle", RuleOracle.from_options)
