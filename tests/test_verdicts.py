import pytest

from lafite_core import Verdict, parse_verdict
from lafite_core.plugins import make_plugin_manager


@pytest.mark.parametrize(
    "text,score",
    [
        ("good move", 1),
        ("Bad move", -1),
        ("GOOD MOVE!", 1),
        ("bad move.", -1),
        ("'good move'", 1),
        ("This is a good move because the gripper got closer.", 1),
        ("This is not a good move.", -1),
        ("It isn't a bad move", 1),
        ("not a bad move at all", 1),
        ("It was a good move at first, but overall a bad move.", -1),
        ("A bad move? No. Answer: good move", 1),
        ("Answer: bad move (a good move would approach the cube)", -1),
        ("I am unsure.", 0),
        ("", 0),
        ("good", 0),
        ("moves are good", 0),
        ("**Good move**", 1),
    ],
)
def test_parse_verdict(text, score):
    assert parse_verdict(text).score == score


def test_non_text_is_neutral_with_error():
    v = parse_verdict(None)  # type: ignore[arg-type]
    assert v.score == 0 and v.error


def test_verdict_rejects_bad_score():
    with pytest.raises(ValueError, match="received 2"):
        Verdict(2)


def test_hook_default_parser_is_used_and_overridable():
    from lafite_core import hookimpl

    pm = make_plugin_manager(load_entrypoints=False)
    assert pm.hook.parse_verdict(text="not a good move").score == -1

    class Always:
        @hookimpl
        def parse_verdict(self, text):
            return Verdict(1, text=text)

    pm.register(Always(), name="always")
    assert pm.hook.parse_verdict(text="bad move").score == 1
