"""Offscreen rendering on any machine: the OpenGL backend and frames (videos: :mod:`lafite_core.training.video`).

MuJoCo renders without a display through EGL or OSMesa (Debian/Ubuntu: ``libegl1``,
``libosmesa6``; ~50 ms for a 256x256 frame on a CPU). :func:`choose_gl` picks one before MuJoCo
is first imported (``MUJOCO_GL``; EGL first), so call it before building rendering envs; worker
processes inherit the choice. Rendering is off unless asked for, so training speed is untouched.
"""

from __future__ import annotations

import os
import subprocess
import sys
from typing import Any

import numpy as np

GL_BACKENDS = ("egl", "osmesa")
PACKAGES = "sudo apt-get install libegl1 libosmesa6"
VIDEO_INSTALL = 'pip install "lafite[video]"'


class RenderError(RuntimeError):
    """Rendering is not possible here; the message is one line saying what to install or set."""


def _probe(backend: str) -> bool:
    code = "import mujoco; c = mujoco.GLContext(8, 8); c.make_current(); c.free()"
    env = {**os.environ, "MUJOCO_GL": backend, "PYOPENGL_PLATFORM": backend}
    try:
        return subprocess.run([sys.executable, "-c", code], env=env, capture_output=True, timeout=120).returncode == 0
    except (OSError, subprocess.SubprocessError):
        return False


def choose_gl() -> str:
    """The offscreen OpenGL backend: ``MUJOCO_GL`` if set, else the first of EGL and OSMesa that
    works here (tried in a subprocess; the choice is put in ``os.environ`` for workers)."""
    chosen = os.environ.get("MUJOCO_GL")
    if chosen:
        return chosen
    if "mujoco" in sys.modules:
        raise RenderError(
            "mujoco was imported before an offscreen OpenGL backend was chosen; start Python with "
            "MUJOCO_GL=egl (or osmesa) set"
        )
    for backend in GL_BACKENDS:
        if _probe(backend):
            os.environ["MUJOCO_GL"] = backend
            os.environ.setdefault("PYOPENGL_PLATFORM", backend)
            return backend
    raise RenderError(
        f"MuJoCo can render offscreen with neither EGL nor OSMesa on this machine; install them "
        f"(Debian/Ubuntu: {PACKAGES}) or set MUJOCO_GL"
    )


class FrameRenderer:
    """Frames of a robosuite env's MuJoCo scene from one of its cameras (rebuilt when the model is)."""

    def __init__(self, camera: str = "frontview", width: int = 256, height: int = 256) -> None:
        if width < 16 or height < 16:
            raise ValueError(f"render size must be at least 16x16; received {width}x{height}")
        self.camera, self.width, self.height = camera, int(width), int(height)
        self._renderer: Any = None
        self._model: Any = None

    def __call__(self, sim: Any) -> np.ndarray:
        import mujoco

        model, data = sim.model._model, sim.data._data
        if self._renderer is None or self._model is not model:
            if self._renderer is not None:
                self._renderer.close()
            names = [model.camera(i).name for i in range(model.ncam)]
            if self.camera not in names:
                raise ValueError(f"camera {self.camera!r} is not in this scene; its cameras are {names}")
            try:
                self._renderer = mujoco.Renderer(model, self.height, self.width)
            except Exception as exc:  # no usable OpenGL context
                raise RenderError(
                    f"MuJoCo could not create an offscreen context ({type(exc).__name__}: {exc}); "
                    f"install {PACKAGES.split('install ')[1]} or set MUJOCO_GL=egl / osmesa"
                ) from None
            self._model = model
        self._renderer.update_scene(data, camera=self.camera)
        return np.asarray(self._renderer.render()).copy()

    def close(self) -> None:
        if self._renderer is not None:
            self._renderer.close()
            self._renderer = None


def frame(env: Any) -> np.ndarray:
    frame = env.render()
    assert frame is not None, "the env was not built with render_mode='rgb_array'"
    return np.asarray(frame)


def overlay(frame: np.ndarray, text: str) -> np.ndarray:
    """``frame`` with ``text`` in a dark band along its top edge (Pillow, which matplotlib brings)."""
    from PIL import Image, ImageDraw

    img = Image.fromarray(frame)
    draw = ImageDraw.Draw(img)
    draw.rectangle((0, 0, img.width, 13), fill=(0, 0, 0))
    draw.text((3, 1), text, fill=(255, 255, 255))
    return np.asarray(img)
