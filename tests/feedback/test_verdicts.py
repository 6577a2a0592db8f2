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
        # both phrases named: the sign the reply means, or 0 -- never the opposite one
        ("This is a good move rather than a bad move.", 1),
        ("A bad move rather than a good move.", -1),
        ("It is a good move instead of a bad move", 1),
        ("Not a bad move but a good move.", 1),
        ("not a good move, but a bad move", -1),
        ("Is this a good move? No.", -1),
        ("Is this a good move? Yes.", 1),
        ("Is this a bad move? No, it is a good move.", 1),
        ("Was that a good move? Not really.", -1),
        ("good move and bad move", 0),
        ("Good move. Bad move.", -1),
        ("Is it a good move or a bad move?", 0),
        ("Good move or bad move? I can't tell.", 0),
        ("The gripper moved 0.5 cm closer. Good move.", 1),
        ("Good move! The distance 0.25 -> 0.21 m decreased.", 1),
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
