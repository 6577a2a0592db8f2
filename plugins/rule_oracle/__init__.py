"""rule_oracle: the scripted teachers. ``rule_oracle`` judges transitions from privileged state by
the task's rules; ``text_rules`` applies the same rules to the scene text alone."""

from lafite_core.hookspecs import hookimpl
from lafite_rule_oracle.oracle import RuleOracle, Thresholds, judge_transition
from lafite_rule_oracle.text_judge import TextRulesJudge, judge_text

__all__ = ["RuleOracle", "TextRulesJudge", "Thresholds", "judge_text", "judge_transition"]


@hookimpl
def register_feedback_sources(register):
    register("rule_oracle", RuleOracle.from_options)
    register("text_rules", TextRulesJudge.from_options)
