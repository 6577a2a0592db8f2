"""Tools a teacher may call on a scene, such as ``distance(objectA, objectB)``."""

from __future__ import annotations

from collections.abc import Callable
from dataclasses import dataclass, field
from typing import Any

from lafite_core.values import SceneState


@dataclass(frozen=True)
class ToolSpec:
    """A function a teacher can call on the current scene.

    Attributes:
        name: the name the teacher writes, e.g. ``"distance"``.
        description: one sentence for the teacher.
        parameters: JSON schema of the keyword arguments (OpenAI tool format).
        function: ``function(scene, **arguments) -> str | float``.
    """

    name: str
    description: str
    parameters: dict[str, Any]
    function: Callable[..., Any] = field(repr=False)

    def call(self, scene: SceneState, arguments: dict[str, Any]) -> str:
        """Run the tool; a bad call returns an error text for the teacher instead of raising."""
        props = self.parameters.get("properties", {})
        missing = [p for p in self.parameters.get("required", []) if p not in arguments]
        extra = [a for a in arguments if a not in props]
        if missing or extra:
            return f"error: {self.name} takes {sorted(props)}; received {sorted(arguments)}"
        try:
            result = self.function(scene, **arguments)
        except (KeyError, ValueError, TypeError) as exc:
            return f"error: {exc.args[0] if exc.args else exc}"
        return f"{result:.4f}" if isinstance(result, float) else str(result)


def _distance(scene: SceneState, objectA: str, objectB: str) -> float:
    return scene.distance(objectA, objectB)


DISTANCE = ToolSpec(
    name="distance",
    description="Euclidean distance in metres between two named objects of the scene (e.g. gripper, cube).",
    parameters={
        "type": "object",
        "properties": {
            "objectA": {"type": "string", "description": "first object name"},
            "objectB": {"type": "string", "description": "second object name"},
        },
        "required": ["objectA", "objectB"],
    },
    function=_distance,
)
