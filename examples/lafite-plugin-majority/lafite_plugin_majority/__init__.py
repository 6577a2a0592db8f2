"""majority_vote: ask several teachers the same questions and answer with their majority.

Config::

    feedback:
      source: majority_vote
      options:
        members:
          - {source: llm_openai, options: {base_url: http://127.0.0.1:8080/v1}}
          - {source: llm_vllm}
          - {source: rule_oracle, options: {move: 0.01}}
        min_agreement: 2      # votes the winning side needs (default: a strict majority)

Each member is built by its own plugin, exactly as if it were the only teacher. A member that
fails counts as an abstention; a tie, or too few votes, is neutral. Every verdict records the
members' votes in ``info``.
"""

from __future__ import annotations

from typing import Any

from lafite_core import FeedbackSource, Verdict, hookimpl


class MajorityVote(FeedbackSource):
    name = "majority_vote"

    def __init__(self, task: Any, options: dict[str, Any], ctx: Any = None) -> None:
        unknown = set(options) - {"members", "min_agreement"}
        if unknown:
            raise ValueError(
                f"feedback.options: unknown option(s) {sorted(unknown)}; valid: ['members', 'min_agreement']"
            )
        members = options.get("members")
        if not isinstance(members, list) or len(members) < 2:
            raise ValueError(f"feedback.options.members: expected a list of at least 2 teachers, received {members!r}")
        available = dict(getattr(ctx, "sources", {}) or {})
        self.members: list[FeedbackSource] = []
        self.labels: list[str] = []
        for i, m in enumerate(members):
            spec = {"source": m} if isinstance(m, str) else m
            name = spec.get("source") if isinstance(spec, dict) else None
            if name not in available or name == self.name:
                valid = sorted(n for n in available if n != self.name)
                raise ValueError(f"feedback.options.members[{i}].source: {name!r} is not a teacher; valid: {valid}")
            self.members.append(available[name](task, dict(spec.get("options", {})), ctx))
            self.labels.append(f"{i}:{name}")
        self.min_agreement = int(options.get("min_agreement", len(self.members) // 2 + 1))

    def judge(self, queries):
        ballots = []
        for member in self.members:
            try:
                ballots.append(member.judge(queries))
            except Exception as exc:  # one failing member abstains; the others still vote
                ballots.append([Verdict(0, error=f"{type(exc).__name__}: {exc}") for _ in queries])
        out = []
        for j in range(len(queries)):
            votes = [b[j].score if b[j] is not None else 0 for b in ballots]
            good, bad = votes.count(1), votes.count(-1)
            score = (
                1
                if good >= self.min_agreement and good > bad
                else -1
                if bad >= self.min_agreement and bad > good
                else 0
            )
            text = {1: "good move", -1: "bad move", 0: "no majority"}[score]
            out.append(Verdict(score, text=text, source=self.name, info={"votes": dict(zip(self.labels, votes))}))
        return out

    def close(self) -> None:
        for member in self.members:
            member.close()


@hookimpl
def register_feedback_sources(register):
    register("majority_vote", MajorityVote)
