"""A rollout of a trained policy, rendered offscreen by MuJoCo, as MP4 (or GIF).

Rendering needs an OpenGL context without a display: `MUJOCO_GL=egl` (set here unless the caller
chose another). With Mesa's software EGL and no GPU it draws about 5-7 frames/s at 320x240, so
the defaults are short: 200 frames, one every 4th step, i.e. 800 steps of simulated time
(6.4 s of Walker2d) in about half a minute. MP4 needs imageio-ffmpeg; without it, or for a .gif
path, the frames go to an animated GIF, thinned to a rate browsers play in real time
(`gif_timing`).
"""

from __future__ import annotations

import math
import os
from dataclasses import dataclass
from pathlib import Path
from typing import TYPE_CHECKING, Any

if TYPE_CHECKING:
    from autorl.rl.tasks import Task

__all__ = ["VideoResult", "record"]


@dataclass
class VideoResult:
    path: Path
    frames: int
    steps: int
    fps: float
    episode_return: float


def _mp4_available() -> bool:
    try:
        import imageio_ffmpeg

        imageio_ffmpeg.get_ffmpeg_exe()
    except (ImportError, RuntimeError):
        return False
    return True


# A GIF's frame delay is a whole number of centiseconds, and browsers play a delay under 20 ms
# as 100 ms (Hopper's 125 fps, 8 ms frames, played 12 times slower than real time).
_GIF_MIN_DELAY_MS = 20
_GIF_TOLERANCE = 0.1  # how far from real time a GIF may play


def gif_timing(fps: float) -> tuple[int, int]:
    """(k, delay_ms): a GIF of frames at `fps` keeps every k-th frame, each shown `delay_ms`,
    the fewest frames dropped for a delay browsers honour (a whole number of centiseconds, at
    least 20 ms) within 10% of real time. 125 fps: every 4th frame at 30 ms (33 fps, 7% fast);
    31.25 fps (`--every 4` of it): every frame at 30 ms."""
    frame_ms = 1000.0 / fps
    k = max(1, math.ceil(_GIF_MIN_DELAY_MS / frame_ms - 1e-9))
    while True:
        exact = k * frame_ms
        delay = max(_GIF_MIN_DELAY_MS, 10 * round(exact / 10))
        if abs(delay - exact) <= _GIF_TOLERANCE * exact + 1e-9:
            return k, delay
        k += 1


def write_frames(frames: list[Any], path: Path, fps: float) -> tuple[Path, float, int]:
    """MP4 when the path asks for it and an encoder is installed, else GIF (same stem, frames
    thinned to a rate that plays in about real time: gif_timing). The path, the rate the file
    plays at, and the frames it holds."""
    import imageio.v2 as imageio

    path.parent.mkdir(parents=True, exist_ok=True)
    if path.suffix.lower() != ".gif" and _mp4_available():
        imageio.mimwrite(path, frames, fps=fps, macro_block_size=1)
        return path, fps, len(frames)
    gif = path.with_suffix(".gif")
    k, delay = gif_timing(fps)
    kept = frames[::k]
    imageio.mimwrite(gif, kept, duration=delay, loop=0)
    return gif, 1000.0 / delay, len(kept)


def record(
    policy: Any,
    env_id: str | Task,
    path: Path,
    *,
    frames: int = 200,
    every: int = 4,
    width: int = 320,
    height: int = 240,
    seed: int = 0,
) -> VideoResult:
    """Roll `policy` (an evaluation.Policy) out deterministically from reset(seed) and render
    every `every`-th step, until `frames` frames or the end of the episode. `env_id`: a built-in
    task's id, or the Task of a declared env (its packages and make kwargs apply)."""
    os.environ.setdefault("MUJOCO_GL", "egl")
    from autorl.rl.rewards import make_task_env
    from autorl.rl.tasks import get_task

    if frames < 1 or every < 1:
        raise ValueError("frames and every must be positive")
    task = get_task(env_id) if isinstance(env_id, str) else env_id
    # MuJoCo's renderer takes its size as make kwargs; a declared env gets its own kwargs only.
    size = {"width": width, "height": height} if task.builtin else {}
    env = make_task_env(task, render_mode="rgb_array", **size)
    shot: list[Any] = []
    steps, total = 0, 0.0
    try:
        obs, _ = env.reset(seed=seed)
        policy.reset()
        shot.append(env.render())
        while len(shot) < frames:
            obs, reward, terminated, truncated, _ = env.step(policy.act(obs))
            steps += 1
            total += float(reward)
            if steps % every == 0:
                shot.append(env.render())
            if terminated or truncated:
                break
        fps = env.metadata.get("render_fps") or 30
    finally:
        env.close()
    rate = max(float(fps) / every, 1.0)
    written, played, count = write_frames(shot, path, rate)
    return VideoResult(written, count, steps, played, total)
