"""Evaluation videos: deterministic episodes of a policy in one rendering env, written as ``.mp4`` or ``.gif``."""

from __future__ import annotations

import os
from collections.abc import Callable
from pathlib import Path
from typing import Any

import numpy as np

from lafite_core.envs.panda_env import PandaTaskEnv
from lafite_core.envs.render import VIDEO_INSTALL, RenderError, choose_gl, frame, overlay


def record_video(
    policy: Callable[[Any], Any],
    env_kwargs: dict[str, Any],
    episodes: int,
    seed: int,
    path: str | os.PathLike[str],
    camera: str = "frontview",
    size: int = 256,
    fps: int = 20,
) -> dict[str, Any]:
    """Run ``episodes`` deterministic episodes (seeded ``seed + j``, as :func:`evaluate` does) in
    one rendering env and write them to ``path`` (``.mp4`` with ffmpeg, or ``.gif``), one frame
    per step plus the first, with an overlay: episode, step, success."""
    import torch
    from tensordict import TensorDict

    path = Path(path)
    if path.suffix.lower() not in (".mp4", ".gif"):
        raise ValueError(f"--video {path}: expected a .mp4 or .gif file name")
    try:
        import imageio.v3 as iio
    except ImportError:
        raise RenderError(f"videos need imageio: {VIDEO_INSTALL}") from None
    choose_gl()
    env = PandaTaskEnv(**env_kwargs, render_mode="rgb_array", camera=camera, width=size, height=size)
    frames, rows = [], []
    try:
        for j in range(episodes):
            obs, _ = env.reset(seed=seed + j)
            frames.append(overlay(frame(env), f"episode {j + 1}  step 0"))
            done, success, steps = False, False, 0
            while not done:
                with torch.inference_mode():
                    td = TensorDict({"policy": torch.as_tensor(obs)[None]}, batch_size=[1])
                    act = policy(td).clamp(-1, 1).cpu().numpy()[0]
                obs, _, term, trunc, _ = env.step(act)
                steps += 1
                success |= bool(term)
                done = bool(term or trunc)
                label = f"episode {j + 1}  step {steps}" + ("  success" if success else "")
                frames.append(overlay(frame(env), label))
            rows.append({"seed": seed + j, "success": success, "length": steps})
    finally:
        env.close()
    path.parent.mkdir(parents=True, exist_ok=True)
    tmp = path.with_name(f".{path.stem}.tmp{path.suffix}")
    if path.suffix.lower() == ".mp4":
        try:
            iio.imwrite(tmp, np.stack(frames), plugin="FFMPEG", fps=fps, codec="libx264", macro_block_size=1)
        except Exception as exc:
            tmp.unlink(missing_ok=True)
            raise RenderError(f"could not write {path} ({type(exc).__name__}: {exc}); {VIDEO_INSTALL}") from None
    else:
        iio.imwrite(tmp, np.stack(frames), duration=1000 // fps, loop=0)
    os.replace(tmp, path)
    return {"path": str(path), "frames": len(frames), "episodes": rows}
