"""Videos: the learned agent beside the expert's demonstration, with MuJoCo's offscreen renderer.

    path = video.agent_beside_expert("runs/pc/agent_vs_expert.mp4", agent_env, agent_qpos,
                                     expert_env, demo.obs)

Frames are rendered from joint positions by `mujoco.Renderer`: with a display, or headless with
EGL (which `envs` selects when it finds libEGL and no display) or `MUJOCO_GL=osmesa`. The
expert's joint positions come from its observations (`Task.qpos_from_obs`), as a demonstration
stores no physics state. MP4 needs an ffmpeg binary (the `imageio-ffmpeg` dependency ships one);
without it an animated GIF is written.
"""

from __future__ import annotations

import os
import shutil
import subprocess
from typing import Optional

import mujoco
import numpy as np

import envs


class VideoUnavailable(RuntimeError):
    """No OpenGL context for MuJoCo's renderer on this machine."""


def _renderer(model: mujoco.MjModel, height: int, width: int) -> mujoco.Renderer:
    try:
        return mujoco.Renderer(model, height, width)
    except Exception as e:  # noqa: BLE001 - GL errors come as several types
        raise VideoUnavailable(f"MuJoCo could not open an OpenGL context ({type(e).__name__}: {e}); "
                               "set MUJOCO_GL=egl or MUJOCO_GL=osmesa") from None


def check_renderer(task: envs.Task) -> None:
    """Raise VideoUnavailable now if `task` cannot be rendered on this machine."""
    _renderer(task.mj_model, 8, 8).close()


def render(task: envs.Task, qpos: np.ndarray, height: int = 240, width: int = 320, every: int = 4) -> np.ndarray:
    """Frames (N, height, width, 3) uint8 of every `every`-th row of `qpos` (T, nq)."""
    model = task.mj_model
    renderer = _renderer(model, height, width)
    data = mujoco.MjData(model)
    camera = mujoco.mj_name2id(model, mujoco.mjtObj.mjOBJ_CAMERA, task.render_camera) if task.render_camera else -1
    frames = []
    with renderer:
        for q in np.asarray(qpos)[::every]:
            data.qpos[:] = q
            mujoco.mj_forward(model, data)
            renderer.update_scene(data, camera=camera)
            frames.append(renderer.render())
    return np.stack(frames)


def _ffmpeg() -> Optional[str]:
    try:
        import imageio_ffmpeg

        return imageio_ffmpeg.get_ffmpeg_exe()
    except (ImportError, RuntimeError):
        return shutil.which("ffmpeg")


def write(path: str, frames: np.ndarray, fps: float = 25.0) -> str:
    """Write frames (N, H, W, 3) uint8 as H.264 MP4 at `path`, or, without ffmpeg, as an animated
    GIF beside it. Returns the path written."""
    frames = np.asarray(frames, np.uint8)
    n, h, w, _ = frames.shape
    ffmpeg = _ffmpeg()
    if ffmpeg is None:
        path = os.path.splitext(path)[0] + ".gif"
        from PIL import Image

        images = [Image.fromarray(f) for f in frames]
        images[0].save(path, save_all=True, append_images=images[1:], duration=int(1000 / fps), loop=0)
        return path
    h2, w2 = h - h % 2, w - w % 2  # yuv420p needs even sizes
    cmd = [ffmpeg, "-y", "-loglevel", "error", "-f", "rawvideo", "-pix_fmt", "rgb24", "-s", f"{w2}x{h2}",
           "-r", f"{fps}", "-i", "-", "-pix_fmt", "yuv420p", "-vcodec", "libx264", path]
    subprocess.run(cmd, input=np.ascontiguousarray(frames[:, :h2, :w2]).tobytes(), check=True)
    return path


def agent_beside_expert(path: str, agent_task: envs.Task, agent_qpos: np.ndarray, expert_task: envs.Task,
                        expert_obs: np.ndarray, every: int = 4) -> str:
    """One video: the agent's episode (left) and the expert's demonstration (right), step by
    step (the two domains' control timesteps may differ). Without joint positions for the
    expert (`qpos_from_obs` is None) the agent is shown alone. Returns the path written."""
    left = render(agent_task, agent_qpos, every=every)
    expert_qpos = expert_task.qpos_from_obs(np.asarray(expert_obs))
    if expert_qpos is not None:
        right = render(expert_task, expert_qpos, every=every)
        # The shorter episode (the maze ends at its goal) holds its last frame.
        n = max(len(left), len(right))
        left, right = (np.concatenate([f, np.repeat(f[-1:], n - len(f), axis=0)]) for f in (left, right))
        left = np.concatenate([left, right], axis=2)
    return write(path, left)
