"""docs/api.md is the generated reference of the public API and the record formats, and current."""

import ast
import json
from pathlib import Path

import lafite_core
from lafite_core.apidoc import EVAL_FIELDS, FEEDBACK_FIELDS, render

REPO = Path(__file__).resolve().parents[1]
GOLDEN = Path(__file__).parent / "golden"


def test_api_page_is_current():
    assert (REPO / "docs" / "api.md").read_text() == render(), "regenerate: python -m lafite_core.apidoc > docs/api.md"


def test_every_public_name_imports_and_is_documented():
    page = (REPO / "docs" / "api.md").read_text()
    for name in lafite_core.__all__:
        assert getattr(lafite_core, name) is not None
        assert f"### `{name}`" in page


def test_record_tables_name_exactly_what_a_run_writes():
    run = json.loads((GOLDEN / "llm_openai" / "outputs.json").read_text())
    # the golden outputs leave latency_s out (it is a timing); advice is written only where a
    # teacher advised (tests/feedback/test_advice.py checks that record)
    assert set(FEEDBACK_FIELDS) == set(run["feedback"][0]) | {"latency_s", "advice"}
    assert set(EVAL_FIELDS) == set(run["eval"])


def test_example_plugins_import_only_the_public_api():
    for py in (REPO / "examples").rglob("*.py"):
        if "build" in py.relative_to(REPO).parts:  # an install's copy
            continue
        for node in ast.walk(ast.parse(py.read_text())):
            if isinstance(node, ast.ImportFrom) and node.module and node.module.startswith("lafite_core"):
                assert node.module == "lafite_core", f"{py.relative_to(REPO)} imports from {node.module}"
