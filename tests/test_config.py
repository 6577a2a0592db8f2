import subprocess
import sys

import pytest
from conftest import REPO, lafite

from lafite_core.config import ConfigError, config_from_dict, load_config

CASES = [
    ({"trian": {}}, "trian: unknown key; valid keys are ['env', 'eval', 'feedback', 'task', 'train']"),
    ({"env": {"num_env": 4}}, "env.num_env: unknown key; valid keys are"),
    ({"env": {"num_envs": "four"}}, "env.num_envs: expected an integer, received 'four'"),
    ({"env": {"num_envs": 0}}, "env.num_envs: must be >= 1, received 0"),
    ({"env": {"num_envs": 2.5}}, "env.num_envs: expected an integer, received 2.5"),
    ({"env": {"workers": True}}, "env.workers: expected 'auto' or an integer >= 1, received True"),
    ({"env": {"workers": "many"}}, "env.workers: expected 'auto' or an integer >= 1, received 'many'"),
    ({"env": {"workers": 0}}, "env.workers: expected 'auto' or an integer >= 1, received 0"),
    ({"env": {"physics": "quick"}}, "env.physics: expected one of ['fast', 'robosuite'], received 'quick'"),
    ({"env": {"stagger": "yes"}}, "env.stagger: expected true/false, received 'yes'"),
    ({"feedback": {"weight": -1}}, "feedback.weight: must be >= 0, received -1.0"),
    ({"feedback": {"weight": "high"}}, "feedback.weight: expected a number, received 'high'"),
    ({"feedback": {"reference": "previous"}}, "feedback.reference: expected one of ['since_last_verdict'"),
    ({"feedback": {"schedule": "every_k"}}, "feedback.schedule: expected a mapping, received 'every_k'"),
    ({"feedback": {"schedule": {"name": 4}}}, "feedback.schedule.name: expected a scheduler name, received 4"),
    ({"train": {"total_steps": -5}}, "train.total_steps: must be >= 1, received -5"),
    ({"train": {"rsl_rl": [1]}}, "train.rsl_rl: expected a mapping, received [1]"),
    ({"train": {"rsl_rl": {"num_steps_per_env": 0}}}, "train.rsl_rl.num_steps_per_env: expected an integer >= 1"),
    ({"train": {"rsl_rl": {"save_interval": "abc"}}}, "train.rsl_rl.save_interval: expected an integer >= 1, received"),
    (
        {"train": {"rsl_rl": {"algorithm": {"learning_rate": "fast"}}}},
        "train.rsl_rl.algorithm.learning_rate: expected a number >= 0, received 'fast'",
    ),
    ({"train": {"rsl_rl": {"algorithm": {"gamma": 1.5}}}}, "train.rsl_rl.algorithm.gamma: expected a number in [0, 1]"),
    ({"train": {"rsl_rl": {"actor": {"hidden_dims": [64, "x"]}}}}, "train.rsl_rl.actor.hidden_dims: expected a list"),
    ({"eval": {"episodes": "all"}}, "eval.episodes: expected an integer, received 'all'"),
    ({"task": 3}, "task: expected a string, received 3"),
    ({"feedback": {"advice": True}}, "feedback.advice: expected one of ['off', 'reward', 'loss'], received True (YAML"),
    ({"env": 3}, "env: expected a mapping, received 3"),
]


@pytest.mark.parametrize("data,message", CASES)
def test_bad_config_messages(data, message):
    with pytest.raises(ConfigError) as exc:
        config_from_dict(data)
    assert message in str(exc.value)
    assert "\n" not in str(exc.value)


def test_rsl_rl_block_merges_over_defaults_and_passes_through():
    cfg = config_from_dict({"train": {"rsl_rl": {"num_steps_per_env": 8, "algorithm": {"learning_rate": 1e-3}}}})
    assert cfg.train.rsl_rl["num_steps_per_env"] == 8
    assert cfg.train.rsl_rl["algorithm"]["learning_rate"] == 1e-3
    assert cfg.train.rsl_rl["algorithm"]["class_name"] == "lafite_core.training.ppo:LafitePPO"
    # rsl-rl's own name (older configs, archived runs) is Lafite's PPO subclass, merged over the defaults
    old = config_from_dict({"train": {"rsl_rl": {"algorithm": {"class_name": "PPO", "learning_rate": 1e-3}}}})
    assert old.train.rsl_rl["algorithm"] == cfg.train.rsl_rl["algorithm"]
    # and so is the class's path before lafite_core/training/ (the archived runs' config.yaml)
    moved = {"class_name": "lafite_core.ppo:LafitePPO", "learning_rate": 1e-3}
    assert (
        config_from_dict({"train": {"rsl_rl": {"algorithm": moved}}}).train.rsl_rl["algorithm"]
        == old.train.rsl_rl["algorithm"]
    )


def test_overrides_and_yaml_errors(tmp_path):
    p = tmp_path / "c.yaml"
    p.write_text("task: lift\nenv:\n  num_envs: 4\n")
    cfg = load_config(p, ["env.num_envs=8", "feedback.schedule.k=2", "train.rsl_rl.num_steps_per_env=4"])
    assert cfg.env.num_envs == 8 and cfg.feedback.schedule == {"name": "every_k", "k": 2}
    p.write_text("task: lift\nenv: [1, 2\n")
    with pytest.raises(ConfigError, match=r"YAML syntax error at line \d+, column \d+"):
        load_config(p)
    p.write_text("!!python/object/apply:os.system ['echo pwned']\n")
    with pytest.raises(ConfigError, match="could not determine a constructor"):
        load_config(p)
    with pytest.raises(ConfigError, match="expected KEY=VALUE"):
        load_config(None, ["train.total_steps"])
    with pytest.raises(ConfigError, match="config file 'missing.yaml' not found"):
        load_config("missing.yaml")


@pytest.mark.parametrize(
    "override,message",
    [
        ("task=lfit", "task: unknown task 'lfit'; valid tasks are ['door', 'lift', 'nut_assembly_square'"),
        ("feedback.source=oracle", "feedback.source: unknown source 'oracle'; valid sources are ['none'"),
        ("feedback.schedule.name=sometimes", "feedback.schedule.name: unknown scheduler 'sometimes'"),
        ("feedback.schedule.k=0", "feedback.schedule.k must be an integer >= 1; received 0"),
        ("feedback.rules.move=-1", "feedback.rules.move: must be > 0, received -1"),
        ("feedback.sources.rule_oracle.mistake=2", "feedback.sources.rule_oracle.mistake must be in [0, 1]"),
        ("feedback.options.mistake=2", "feedback.options.mistake must be in [0, 1]"),
        ("env.num_envs=zero", "env.num_envs: expected an integer, received 'zero'"),
        ("feedback.sources.rule_oracel.mistake=0.1", "feedback.sources.rule_oracel: unknown source; valid sources"),
        ("train.device=gpu", "train.device: expected a torch device such as 'cpu', 'cuda' or 'cuda:1', received 'gpu'"),
    ],
)
def test_cli_reports_one_line_without_traceback(override, message, tmp_path):
    proc = subprocess.run(
        [
            sys.executable,
            "-m",
            "lafite_core.cli",
            "train",
            "configs/lift_oracle.yaml",
            "--set",
            override,
            "--out",
            str(tmp_path / "run"),
        ],
        capture_output=True,
        text=True,
        timeout=120,
    )
    assert proc.returncode == 2, proc.stderr
    assert message in proc.stderr
    assert "Traceback" not in proc.stderr
    assert len(proc.stderr.strip().splitlines()) == 1, proc.stderr


@pytest.mark.parametrize("name", ["lift_oracle", "lift_baseline", "lift_openai", "lift_vllm"])
def test_shipped_configs_validate(name):
    from conftest import REPO

    from lafite_core.training.train import resolve

    cfg = load_config(REPO / "configs" / f"{name}.yaml")
    setup = resolve(cfg)
    assert setup.task.name == "lift" and cfg.feedback.schedule == {"name": "every_k", "k": 4}
    assert cfg.env.horizon == 100 and cfg.env.success_reward == 100.0 and cfg.train.total_steps == 200_000


def test_the_horizon_is_the_tasks_unless_the_config_sets_one(tmp_path):
    from lafite_core.config import dump_config

    # long enough for each task's scripted solution: PickPlaceCan's and the nut's take over 100 steps
    want = {"lift": 100, "stack": 100, "door": 100, "pick_place_can": 200, "nut_assembly_square": 200}
    for task, steps in want.items():
        assert load_config(REPO / "configs" / "lift_oracle.yaml", [f"task={task}"]).env.horizon == steps, task
    cfg = load_config(REPO / "configs" / "lift_oracle.yaml", ["task=nut_assembly_square", "env.horizon=150"])
    assert cfg.env.horizon == 150
    # a run's saved config holds the number, so it means the same if a task's default changes later
    saved = tmp_path / "config.yaml"
    saved.write_text(dump_config(config_from_dict({"task": "pick_place_can"})))
    assert "horizon: 200" in saved.read_text() and load_config(saved, ["task=lift"]).env.horizon == 200
    with pytest.raises(ConfigError, match=r"^env.horizon: must be >= 1, received 0$"):
        config_from_dict({"task": "nut_assembly_square", "env": {"horizon": 0}})


def test_every_shipped_config_switches_to_every_source(tmp_path, monkeypatch):
    """``--set feedback.source=X`` on any shipped config works for every registered source, given only
    what that source requires (each source's options live under ``feedback.sources.<name>``)."""
    import os
    import pty

    from lafite_core.plugins import collect_registry, make_plugin_manager

    _, terminal = pty.openpty()  # the keyboard teacher needs a terminal on stdin
    monkeypatch.setattr(sys, "stdin", os.fdopen(terminal, "r"))
    from lafite_core.training.train import check_run_config

    log = tmp_path / "feedback.jsonl"
    log.write_text("")
    required = {"replay": {"path": str(log)}}
    pm = make_plugin_manager()
    sources = sorted(collect_registry(pm).sources)
    assert {"rule_oracle", "llm_openai", "llm_vllm", "keyboard_human"} <= set(sources)
    configs = sorted((REPO / "configs").glob("lift_*.yaml"))
    assert len(configs) >= 5
    for path in configs:
        for src in sources:
            sets = [f"feedback.source={src}"]
            sets += [f"feedback.sources.{src}.{k}={v}" for k, v in required.get(src, {}).items()]
            check_run_config(load_config(path, sets), pm)  # raises ConfigError on any leftover option


def test_options_override_the_sources_entry_and_unknown_sources_are_named():
    cfg = config_from_dict(
        {"feedback": {"sources": {"rule_oracle": {"mistake": 0.1, "seed": 2}}, "options": {"mistake": 0.2}}}
    )
    assert cfg.feedback.source_options() == {"mistake": 0.2, "seed": 2}
    # rule thresholds given both ways: options win there too, and they become feedback.rules
    cfg = config_from_dict(
        {"feedback": {"sources": {"rule_oracle": {"move": 0.02, "near": 0.04}}, "options": {"move": 0.01}}}
    )
    assert cfg.feedback.rules == {"move": 0.01, "near": 0.04} and cfg.feedback.source_options() == {}
    from lafite_core.training.train import check_run_config

    with pytest.raises(ConfigError, match=r"feedback.sources.rule_orcale: unknown source; valid sources are \["):
        check_run_config(config_from_dict({"feedback": {"sources": {"rule_orcale": {}}}}))
    with pytest.raises(ConfigError, match=r"feedback.sources.rule_oracle: expected a mapping of that source's options"):
        config_from_dict({"feedback": {"sources": {"rule_oracle": 3}}})


def test_rule_thresholds_written_as_oracle_options_become_feedback_rules():
    cfg = config_from_dict({"feedback": {"sources": {"rule_oracle": {"move": 0.005, "seed": 3}}}})
    assert cfg.feedback.rules == {"move": 0.005} and cfg.feedback.sources == {"rule_oracle": {"seed": 3}}
    cfg = config_from_dict({"feedback": {"options": {"near_move": 0.005}}})  # rule_oracle is the default source
    assert cfg.feedback.rules == {"near_move": 0.005} and cfg.feedback.options == {}
    with pytest.raises(ConfigError, match=r"feedback.rules.move is 0.02 but the rule oracle's options say 0.01"):
        config_from_dict({"feedback": {"options": {"move": 0.01}, "rules": {"move": 0.02}}})
    with pytest.raises(ConfigError, match=r"feedback.rules.mvoe: unknown key; valid keys are \['angle', 'close_xy'"):
        config_from_dict({"feedback": {"rules": {"mvoe": 0.01}}})


def test_the_shipped_few_answers_and_human_configs_are_the_benchmark_arms():
    """configs/lift_few_answers.yaml is benchmarks/label_efficiency.py's model_1000 arm and
    configs/lift_human.yaml, with the oracle in the person's place, benchmarks/advice.py's
    loss_200_w03_s05 arm: the oracle config with one feedback.model block (and the human's advice settings), the same
    once the model's defaults are filled in."""
    from lafite_core.config import dump_config, load_config
    from lafite_core.feedback.ask_options import AskOptions
    from lafite_core.options import parse_options

    def arm(path, *sets):
        cfg = load_config(path, list(sets))
        model = parse_options(AskOptions, cfg.feedback.model, "feedback.model") if cfg.feedback.model else None
        cfg.feedback.model, cfg.feedback.sources = {}, {}
        return model, dump_config(cfg)

    oracle = arm("configs/lift_oracle.yaml")[1]
    few, few_cfg = arm("configs/lift_few_answers.yaml")
    person, person_cfg = arm("configs/lift_human.yaml", "feedback.source=rule_oracle")
    assert few == AskOptions(budget=1000) and few_cfg == oracle
    advised = arm(
        "configs/lift_oracle.yaml", "feedback.advice=loss", "feedback.advice_weight=0.3", "feedback.advice_step=0.5"
    )[1]
    assert person == AskOptions(budget=200) and person_cfg == advised != oracle


def test_an_out_under_a_file_is_refused_before_anything_runs(tmp_path):
    f = tmp_path / "notes.txt"
    f.write_text("kept")
    for args in (
        ["train", "configs/lift_oracle.yaml", "--out", str(f / "run")],
        ["new-plugin", "my_teacher", "--dir", str(f)],
    ):
        proc = lafite(*args, expect=2)
        assert f"{f} is a file, not a folder; choose another path" in proc.stderr and "Traceback" not in proc.stderr
    assert f.read_text() == "kept"


def test_a_key_given_twice_is_refused_with_its_lines(tmp_path):
    p = tmp_path / "twice.yaml"
    p.write_text("feedback:\n  weight: 1.0\ntask: lift\nfeedback:\n  weight: 2.0\n")  # PyYAML would keep the last
    with pytest.raises(ConfigError, match=r"line 4, column 1: key 'feedback' is given twice \(first on line 1\)"):
        load_config(p)
