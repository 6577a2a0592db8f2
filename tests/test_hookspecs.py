import re

from conftest import REPO

from lafite_core.plugins import make_plugin_manager


def test_every_hook_is_documented():
    pm = make_plugin_manager(load_entrypoints=False)
    doc = (REPO / "docs" / "hooks.md").read_text()
    headings = set(re.findall(r"^### `(\w+)\(", doc, re.MULTILINE))
    hooks = {name for name in pm.hook.__dict__ if not name.startswith("_")}
    assert hooks, "no hooks found"
    missing = hooks - headings
    assert not missing, f"hooks without a '### `name(...)`' section in docs/hooks.md: {sorted(missing)}"
    stale = headings - hooks
    assert not stale, f"docs/hooks.md documents hooks that do not exist: {sorted(stale)}"
