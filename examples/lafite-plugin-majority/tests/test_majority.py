from lafite_plugin_majority import MajorityVote

from lafite_core import BUILTIN_TASKS, FeedbackSource, Query, SceneState, SourceContext, Transition, Verdict


def constant(score):
    class Constant(FeedbackSource):
        name = f"constant{score}"

        def __init__(self, task, options, ctx=None):
            pass

        def judge(self, queries):
            return [Verdict(score) for _ in queries]

    return Constant


def test_majority_and_ties():
    ctx = SourceContext(sources={"good": constant(1), "bad": constant(-1), "meh": constant(0)})
    s = SceneState(objects={"gripper": (0.0, 0.0, 1.0), "cube": (0.0, 0.0, 0.83), "goal": (0.0, 0.0, 0.9)})
    q = [Query(0, 0, "lift", Transition(s, s), "")]
    task = BUILTIN_TASKS["lift"]
    assert MajorityVote(task, {"members": ["good", "good", "bad"]}, ctx).judge(q)[0].score == 1
    assert MajorityVote(task, {"members": ["good", "bad"]}, ctx).judge(q)[0].score == 0
    v = MajorityVote(task, {"members": ["bad", "bad", "meh"]}, ctx).judge(q)[0]
    assert v.score == -1 and v.info["votes"] == {"0:bad": -1, "1:bad": -1, "2:meh": 0}
