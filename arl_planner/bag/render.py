"""Episode videos from a bag alone (``arl bag render``): one recorded episode drawn top-down.

Everything drawn comes from the bag: the road (``/arl/viz/road``), the traffic boxes
(``/arl/viz/markers``, published once a second, so each box is interpolated between two
arrays), the ego's box at its odometry, the lidar rays and the side detector's two beams, the
route (the centerline ahead and the checkpoints), with an overlay of the episode time, speed,
steering and throttle (the applied command), the reward so far, the outcome and the policy
version (the planner's status). The episode is read by :mod:`arl_planner.bag.episode_frames`.

Output: MP4 (H.264 through the ``imageio-ffmpeg`` wheel's own ffmpeg) or GIF (Pillow).
"""

from __future__ import annotations

import importlib
import math
import time
from collections.abc import Callable, Iterator
from pathlib import Path
from typing import Any

import numpy as np

from arl_planner.bag.bag import BagError
from arl_planner.bag.episode_frames import Episode, Scan, load_episode
from arl_planner.bag.progress import progress as progress_bar
from arl_planner.contract.config import config_dir, load_yaml

EGO_BOX_FALLBACK = (4.5, 1.8)
"""Ego length and width [m] when ``msg_configs/sim.yaml`` cannot be read: no topic carries
the ego's size, so the drawing uses the shipped default car's."""
HOLD_LAST_S = 1.0
"""The last frame (with the outcome) is held this long."""
VIEW_M = 70.0
"""Width of the view [m], centred on the ego."""


def ego_box() -> tuple[float, float]:
    """Length and width of the default ego car (``msg_configs/sim.yaml``)."""
    try:
        ego = load_yaml(config_dir() / "sim.yaml")["ego"]
        return float(ego["length"]), float(ego["width"])
    except (OSError, KeyError, TypeError, ValueError):
        return EGO_BOX_FALLBACK


def ffmpeg_available() -> bool:
    """Whether MP4 can be written (the ``imageio-ffmpeg`` wheel brings its own ffmpeg)."""
    try:
        ffmpeg: Any = importlib.import_module("imageio_ffmpeg")  # untyped
        return bool(ffmpeg.get_ffmpeg_exe())
    except (ImportError, RuntimeError, OSError):
        return False


def _corners(x: np.ndarray, y: np.ndarray, yaw: np.ndarray, length: np.ndarray,
             width: np.ndarray) -> np.ndarray:
    """(n, 4, 2) corners of boxes."""
    c, s = np.cos(yaw), np.sin(yaw)
    dx = np.array([0.5, 0.5, -0.5, -0.5])[None, :] * length[:, None]
    dy = np.array([0.5, -0.5, -0.5, 0.5])[None, :] * width[:, None]
    return np.stack([x[:, None] + c[:, None] * dx - s[:, None] * dy,
                     y[:, None] + s[:, None] * dx + c[:, None] * dy], axis=-1)


OUTCOME_COLOURS = {"success": "#3fd26b", "timeout": "#f0c419"}


class Renderer:
    """Draws frames of an :class:`Episode` with matplotlib (Agg), reusing its artists.

    Args:
        episode: What to draw.
        size: Frame width and height in pixels.
    """

    def __init__(self, episode: Episode, size: tuple[int, int] = (800, 480)) -> None:
        from matplotlib.backends.backend_agg import FigureCanvasAgg
        from matplotlib.collections import LineCollection, PolyCollection
        from matplotlib.figure import Figure
        from matplotlib.patches import Polygon

        self.ep = episode
        self.size = size
        self.length, self.width = ego_box()
        dpi = 100
        self.fig = Figure(figsize=(size[0] / dpi, size[1] / dpi), dpi=dpi, facecolor="#2b2b2b")
        self.canvas = FigureCanvasAgg(self.fig)
        ax = self.fig.add_axes((0.0, 0.0, 1.0, 1.0))
        ax.set_facecolor("#2b2b2b")
        ax.set_aspect("equal")
        ax.set_axis_off()
        self.ax = ax
        self.half = (VIEW_M / 2, VIEW_M / 2 * size[1] / size[0])
        road = episode.road
        ax.add_collection(LineCollection([line for line, _, _ in road],
                                         colors=[rgba for _, rgba, _ in road],
                                         linewidths=[max(0.6, w * 6) for _, _, w in road],
                                         zorder=1))
        self.rays = LineCollection([], zorder=2)
        ax.add_collection(self.rays)
        self.side = LineCollection([], colors="#ff9f1c", linewidths=1.2, linestyles="dashed",
                                   zorder=2)
        ax.add_collection(self.side)
        (self.route,) = ax.plot([], [], color="#3fd26b", lw=2.0, alpha=0.8, zorder=3)
        (self.checks,) = ax.plot([], [], "D", color="#e056fd", ms=6, zorder=3)
        self.traffic = PolyCollection([], zorder=4, edgecolors="black", linewidths=0.5)
        ax.add_collection(self.traffic)
        self.ego = Polygon(np.zeros((4, 2)), closed=True, facecolor="#ff4757",
                           edgecolor="white", lw=1.0, zorder=5)
        ax.add_patch(self.ego)
        self.font, self.big_font = _fonts(size)

    def frame(self, index: int) -> np.ndarray:
        """The RGB image ``(height, width, 3)`` of frame ``index`` of the episode."""
        ep = self.ep
        stamp = ep.stamps[index]
        x, y, yaw, speed = ep.odom.get(stamp) or self._nearest_odom(index)
        hx, hy = self.half
        self.ax.set_xlim(x - hx, x + hx)
        self.ax.set_ylim(y - hy, y + hy)
        self.ego.set_xy(_corners(np.array([x]), np.array([y]), np.array([yaw]),
                                 np.array([self.length]), np.array([self.width]))[0])
        boxes = ep.traffic_at(stamp)
        if boxes:
            arr = np.array([(b.x, b.y, b.yaw, b.length, b.width) for b in boxes])
            self.traffic.set_verts(list(_corners(*arr.T)))
            self.traffic.set_facecolor([b.rgba for b in boxes])
        else:
            self.traffic.set_verts([])
        self._scan_rays(ep.lidar.get(stamp), x, y, yaw)
        side = ep.side.get(stamp)
        if side is not None:
            ends = self._ends(side, x, y, yaw, np.minimum(side.ranges, 12.0))
            self.side.set_segments([[(x, y), tuple(e)] for e in ends])
        route = ep.centerline.get(stamp)
        self.route.set_data(*(route.T if route is not None else ([], [])))
        checks = ep.checkpoints.get(stamp)
        self.checks.set_data(*(checks.T if checks is not None else ([], [])))
        steer, throttle = ep.command.get(stamp, (math.nan, math.nan))
        version = ep.version_at(stamp)
        final = index == len(ep.stamps) - 1
        outcome = (ep.outcome or {}).get("outcome", "?") if final else "running"
        text = (f"episode {ep.episode}  t {(stamp - ep.stamps[0]) / 1e9:6.1f} s  "
                f"step {index}/{len(ep.stamps) - 1}\n"
                f"speed    {speed * 3.6:5.1f} km/h\n"
                f"steering {steer:+.2f}   throttle {throttle:+.2f}\n"
                f"reward   {ep.reward.get(stamp, math.nan):8.2f}\n"
                f"outcome  {outcome}\n"
                f"policy   {ep.policy or '?'} v{'?' if version is None else version}")
        self.canvas.draw()
        image = np.asarray(self.canvas.buffer_rgba())[:, :, :3].copy()
        return self._overlay(image, text, outcome if final else "",
                             index / max(len(ep.stamps) - 1, 1))

    def _overlay(self, image: np.ndarray, text: str, banner: str, done: float) -> np.ndarray:
        """The text box, the outcome banner and the progress bar, drawn with Pillow (much
        faster than matplotlib's text)."""
        from PIL import Image, ImageDraw

        height, width = image.shape[:2]
        pil = Image.fromarray(image)
        draw = ImageDraw.Draw(pil)
        pad = max(3, width // 160)
        left, top, right, bottom = draw.multiline_textbbox((pad * 2, pad * 2), text,
                                                           font=self.font)
        box = image[max(top - pad, 0):bottom + pad, max(left - pad, 0):right + pad]
        box //= 3  # a darkened box behind the text
        pil = Image.fromarray(image)
        draw = ImageDraw.Draw(pil)
        draw.multiline_text((pad * 2, pad * 2), text, fill=(255, 255, 255), font=self.font)
        if banner:
            draw.text((width // 2, height // 5), banner.upper().replace("_", " "),
                      fill=OUTCOME_COLOURS.get(banner, "#ff4757"), font=self.big_font,
                      anchor="mm", stroke_width=2, stroke_fill=(0, 0, 0))
        out = np.asarray(pil).copy()
        out[height - max(3, height // 100):, :round(done * width)] = (63, 210, 107)
        return out

    def _nearest_odom(self, index: int) -> tuple[float, float, float, float]:
        for stamp in [*reversed(self.ep.stamps[:index]), *self.ep.stamps[index:]]:
            if stamp in self.ep.odom:
                return self.ep.odom[stamp]
        raise BagError("no odometry in the episode")

    @staticmethod
    def _ends(scan: Scan, x: float, y: float, yaw: float, ranges: np.ndarray) -> np.ndarray:
        angles = scan.angles + yaw
        return np.column_stack([x + ranges * np.cos(angles), y + ranges * np.sin(angles)])

    def _scan_rays(self, scan: Scan | None, x: float, y: float, yaw: float) -> None:
        if scan is None:
            self.rays.set_segments([])
            return
        ranges = np.where(np.isfinite(scan.ranges), scan.ranges, scan.range_max)
        ranges = np.clip(ranges, 0.0, scan.range_max)
        ends = self._ends(scan, x, y, yaw, ranges)
        hit = ranges < scan.range_max * 0.999
        self.rays.set_segments([[(x, y), tuple(e)] for e in ends])
        self.rays.set_colors([(1.0, 0.3, 0.3, 0.8) if h else (0.8, 0.8, 0.8, 0.12)
                              for h in hit])
        self.rays.set_linewidth(np.where(hit, 1.2, 0.6).tolist())


def _fonts(size: tuple[int, int]) -> tuple[Any, Any]:
    """The overlay's monospace font and the banner's, scaled to the frame width (DejaVu, from
    matplotlib's own fonts; Pillow's default font if they cannot be read)."""
    import matplotlib
    from PIL import ImageFont

    fonts = Path(matplotlib.get_data_path()) / "fonts" / "ttf"
    small = max(8, round(13 * size[0] / 800))
    try:
        return (ImageFont.truetype(str(fonts / "DejaVuSansMono.ttf"), small),
                ImageFont.truetype(str(fonts / "DejaVuSans-Bold.ttf"), small * 3))
    except OSError:
        return ImageFont.load_default(small), ImageFont.load_default(small * 3)


def frame_indices(n: int, stride: int, hold: int) -> Iterator[int]:
    """Frames ``0, stride, ...``, the last one always, then the last again ``hold`` times."""
    indices = list(range(0, n, stride))
    if indices[-1] != n - 1:
        indices.append(n - 1)
    yield from indices
    yield from [n - 1] * hold


def default_out(path: Path, episode: int) -> Path:
    """``out/render/<bag>-episode<K>.mp4`` (``.gif`` without ffmpeg)."""
    suffix = ".mp4" if ffmpeg_available() else ".gif"
    return Path("out") / "render" / f"{Path(path).resolve().name}-episode{episode}{suffix}"


def render_episode(path: Path, out: Path | None = None, *, episode: int | None = None,
                   fps: float = 10.0,
                   stride: int = 1, size: tuple[int, int] = (800, 480), progress: bool = True,
                   on_frame: Callable[[int], None] | None = None) -> dict[str, Any]:
    """Render one episode of the bag at ``path`` to ``out`` (.mp4 or .gif; default
    :func:`default_out`).

    Args:
        episode: The episode (default: the first finished one).
        fps: Video frames per second; 10 with ``stride`` 1 is real time (the bridge's 10 Hz).
        stride: Draw every ``stride``-th frame.
        size: Width and height [px]; MP4 needs multiples of 16 (others are padded).

    Returns:
        A summary: the episode, its outcome, the frames written, the seconds spent reading
        and drawing, and frames/s of drawing alone and overall.

    Raises:
        BagError: If the bag has no such episode (see :func:`load_episode`).
        ValueError: If ``out`` is not .mp4 or .gif, or MP4 is asked without ffmpeg.
    """

    if out is not None:
        _check_out(out)
    if stride < 1 or fps <= 0:
        raise ValueError(f"stride {stride} and fps {fps}: expected stride >= 1 and fps > 0")
    start = time.perf_counter()
    ep = load_episode(path, episode)
    if out is None:
        out = default_out(path, ep.episode)
    suffix = _check_out(out)
    read_s = time.perf_counter() - start
    renderer = Renderer(ep, size)
    hold = round(HOLD_LAST_S * fps)
    indices = list(frame_indices(len(ep.stamps), stride, hold))
    out.parent.mkdir(parents=True, exist_ok=True)
    draw_s = 0.0
    cache: dict[int, np.ndarray] = {}

    def frames() -> Iterator[np.ndarray]:
        nonlocal draw_s
        bar = progress_bar(len(indices), desc=f"render episode {ep.episode}", unit="frame",
                           disable=not progress)
        for index in indices:
            bar.update(1)
            if index not in cache:
                t0 = time.perf_counter()
                image = renderer.frame(index)
                draw_s += time.perf_counter() - t0
                cache.clear()
                cache[index] = image
            if on_frame is not None:
                on_frame(index)
            yield cache[index]
        bar.close()

    encode_start = time.perf_counter()
    if suffix == ".mp4":
        _write_mp4(out, frames(), fps)
    else:
        _write_gif(out, frames(), fps)
    total_s = time.perf_counter() - encode_start
    drawn = len(set(indices))
    return {"bag": str(path), "episode": ep.episode,
            "outcome": (ep.outcome or {}).get("outcome"), "frames": len(indices),
            "frames_drawn": drawn, "episode_steps": len(ep.stamps) - 1, "out": str(out),
            "read_s": round(read_s, 3), "draw_s": round(draw_s, 3),
            "draw_frames_per_s": round(drawn / draw_s, 1) if draw_s else None,
            "frames_per_s": round(len(indices) / total_s, 1) if total_s else None,
            "bytes": out.stat().st_size}


def _check_out(out: Path) -> str:
    suffix = out.suffix.lower()
    if suffix not in (".mp4", ".gif"):
        raise ValueError(f"--out {out}: expected a .mp4 or .gif file")
    if suffix == ".mp4" and not ffmpeg_available():
        raise ValueError("MP4 needs the imageio-ffmpeg package (pip install imageio-ffmpeg); "
                         "write a .gif instead")
    return suffix


def _write_mp4(out: Path, frames: Iterator[np.ndarray], fps: float) -> None:
    import imageio.v2 as imageio

    writer = imageio.get_writer(out, format="FFMPEG", mode="I", fps=fps, codec="libx264",
                                quality=7, pixelformat="yuv420p", macro_block_size=16)
    try:
        for image in frames:
            writer.append_data(image)
    finally:
        writer.close()


def _write_gif(out: Path, frames: Iterator[np.ndarray], fps: float) -> None:
    from PIL import Image

    images = (Image.fromarray(image).quantize(colors=128, method=Image.Quantize.MEDIANCUT)
              for image in frames)
    first = next(images)
    first.save(out, save_all=True, append_images=images, duration=round(1000 / fps), loop=0,
               optimize=False)
