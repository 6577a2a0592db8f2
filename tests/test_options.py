"""Declared options (lafite_core/options.py): one validator for the config, sources and schedulers."""

from __future__ import annotations

import json
import subprocess
import sys
from dataclasses import dataclass

import pytest

from lafite_core import declare_options, describe_options, option, parse_options
from lafite_core.options import CONFIG, SCHEDULE, check_fields


@dataclass(frozen=True)
class Inner:
    size: int = option(128, ge=16, le=2048)
    """Pixels."""


@dataclass(frozen=True, kw_only=True)
class Opts:
    """Options of a test teacher.

    Attributes:
        rate: documented in the class docstring
            over two lines.
    """

    rate: float = option(0.5, gt=0, le=1)
    mode: str = option("text", choices=("text", "logprobs"))
    """How to read the answer."""
    name: str = option()
    """Who asks."""
    tags: list[str] | None = None
    inner: Inner = option(default_factory=Inner)


@pytest.mark.parametrize(
    "data,message",
    [
        ({"name": "x", "rate": 0}, "feedback.options.rate: must be in (0, 1], received 0.0"),
        ({"name": "x", "rate": "high"}, "feedback.options.rate: expected float, received 'high'"),
        ({"name": "x", "rate": True}, "feedback.options.rate: expected float, received True"),
        ({"name": "x", "mode": "both"}, "feedback.options.mode: expected one of ['text', 'logprobs'], received 'both'"),
        ({"name": "x", "colour": 1}, "feedback.options: unknown option 'colour'; valid options are ['inner', 'mode'"),
        ({}, "feedback.options.name: required (who asks)"),
        ({"name": "x", "inner": None}, "feedback.options.inner: expected a mapping, received None"),
        ({"name": "x", "tags": "a"}, "feedback.options.tags: expected list, received 'a'"),
        ({"name": "x", "inner": {"size": 8}}, "feedback.options.inner.size: must be in [16, 2048], received 8"),
        ({"name": "x", "inner": 3}, "feedback.options.inner: expected a mapping, received 3"),
    ],
)
def test_bad_values_fail_with_one_line(data, message):
    with pytest.raises(ValueError) as exc:
        parse_options(Opts, data, "feedback.options")
    assert str(exc.value) == message or str(exc.value).startswith(message), str(exc.value)


def test_good_values_build_the_dataclass_with_defaults_and_floats():
    o = parse_options(Opts, {"name": "x", "rate": 1, "tags": None, "inner": {"size": 64}}, "feedback.options")
    assert o == Opts(rate=1.0, name="x", inner=Inner(size=64)) and isinstance(o.rate, float)


def test_wordings_keep_each_families_messages():
    with pytest.raises(ValueError, match=r"^x\.inner\.size: expected an integer, received 'big'$"):
        parse_options(Opts, {"name": "n", "inner": {"size": "big"}}, "x", CONFIG)

    @dataclass(frozen=True)
    class K:
        k: int = option(4, ge=1)

    @declare_options(K, "feedback.schedule", SCHEDULE)
    def every(num_envs, options):
        return options

    with pytest.raises(ValueError, match=r"^feedback\.schedule\.k must be an integer >= 1; received 0$"):
        every(2, {"k": 0})
    with pytest.raises(ValueError, match=r"unknown option\(s\) \['kk'\] for every; valid: \['k'\]"):
        every(2, {"kk": 1})
    assert every(2, {"k": 3}) == K(3)
    assert every(2, K(5)) == K(5)  # an already-parsed value goes through


def test_check_fields_holds_code_to_the_same_bounds():
    @dataclass(frozen=True)
    class T:
        move: float = option(0.02, gt=0)

        def __post_init__(self):
            check_fields(self, "feedback.options")

    with pytest.raises(ValueError, match=r"feedback\.options\.move: must be > 0, received -1"):
        T(-1)


def test_description_has_types_defaults_constraints_and_docs():
    d = {row["name"]: row for row in describe_options(Opts)}
    assert d["rate"]["type"] == "float" and d["rate"]["default"] == 0.5 and d["rate"]["constraint"] == "in (0, 1]"
    assert d["rate"]["doc"] == "documented in the class docstring over two lines."
    assert d["mode"]["constraint"] == "one of ['text', 'logprobs']" and d["mode"]["doc"] == "How to read the answer."
    assert d["name"]["required"] and not d["rate"]["required"]
    assert d["inner"]["default"] == {"size": 128}
    assert d["tags"]["type"] == "list or None"
    assert d["inner"]["options"] == [
        {
            "name": "size",
            "type": "int",
            "default": 128,
            "required": False,
            "constraint": "in [16, 2048]",
            "doc": "Pixels.",
        }
    ]


def test_plugins_json_shows_every_shipped_sources_and_schedulers_options():
    proc = subprocess.run(
        [sys.executable, "-m", "lafite_core.cli", "plugins", "--json"], capture_output=True, text=True, timeout=120
    )
    assert proc.returncode == 0, proc.stderr
    options = json.loads(proc.stdout)["options"]
    shipped = {"rule_oracle", "replay", "keyboard_human", "web_human", "llm_openai", "llm_vllm"}
    for name in shipped & set(options["sources"]):
        assert options["sources"][name], f"{name} declares no options"
    oracle = {row["name"]: row for row in options["sources"]["rule_oracle"]}
    assert "move" not in oracle  # a rule threshold: feedback.rules, which every teacher reads
    assert oracle["mistake"]["constraint"] == "in [0, 1]" and oracle["mistake"]["doc"]
    assert {"every_k", "budget", "phase_change", "uncertainty", "warmup_then_stop"} <= set(options["schedulers"])
    every_k = {row["name"]: row for row in options["schedulers"]["every_k"]}
    assert every_k["k"] == {
        "name": "k",
        "type": "int",
        "default": 4,
        "required": False,
        "constraint": ">= 1",
        "doc": "Ask about each env every ``k`` steps of its episode.",
    }
    if "llm_openai" in options["sources"]:
        llm = {row["name"]: row for row in options["sources"]["llm_openai"]}
        assert llm["concurrency"]["constraint"] == ">= 1" and llm["tools"]["constraint"].startswith("one of")


def test_declared_factories_take_options_by_keyword_and_ignore_foreign_attributes():
    from lafite_core.feedback.schedulers import every_k
    from lafite_core.options import declared_options

    assert every_k(num_envs=4, options={"k": 2}).k == 2 and every_k(4, {"k": 3}).k == 3

    class Legacy:  # a source class with an unrelated ``options`` attribute is simply undeclared
        options = {"move": float}

    assert declared_options(Legacy) is None


def test_int_values_meet_float_bounds():
    from lafite_core.options import check_value

    with pytest.raises(ValueError, match="must be < 0.5"):
        check_value("x", 5, int, {"lt": 0.5})
