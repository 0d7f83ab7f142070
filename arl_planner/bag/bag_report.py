"""An ``arl bag eval`` report for humans: the text table and the figures (success per episode
block, trajectories on the road, the policy versions); :mod:`arl_planner.bag.bag_eval` computes
it."""

from __future__ import annotations

from pathlib import Path
from typing import Any

import numpy as np

from arl_planner.bag.bag_eval import Recording, episode_stamps
from arl_planner.bag.plots import pyplot, save_figure
from arl_planner.rl.metrics import rolling_success


def format_bag_report(report: dict[str, Any]) -> str:
    """A short human-readable summary of :func:`evaluate_bag`'s report."""
    s = report["summary"]
    lines = [f"bag {report['bag']}: {s['episodes']} episodes, {report['messages']} messages, "
             f"{report['megabytes']} MB, read in {report['read_s']} s"]
    if report.get("write_error"):
        lines.append(f"  the recording ended on a write error: {report['write_error']}")
    for damage in report.get("damaged", []):
        lost = "" if damage["messages"] is None else f", {damage['messages']} messages lost"
        lines.append(f"  damaged, skipped: {damage['file']} at byte {damage['offset']} "
                     f"({damage['length']} bytes): {damage['what']}{lost}")
    if report.get("damaged_episodes"):
        lines.append(f"  episodes left out (step reports in the damaged parts): "
                     f"{report['damaged_episodes']}")
    if report["stopped"]:
        lines.append(f"  recovered up to the damage: {report['stopped']}")
    meta = report.get("recording")
    if meta:
        sha = meta["policy_sha256"][:12] or "unknown"
        seeds = list(meta["map_seeds"].values())
        maps = (f"{seeds}" if len(seeds) <= 6 else
                f"{str(seeds[:5])[:-1]}, ... ({len(seeds)} in all)]")
        lines.append(f"  recorded ({meta['recorded_by']}, git {meta['git_revision']}): scenario "
                     f"{meta['scenario'] or '?'} seed {meta['seed'] or '?'}, map seeds {maps}; "
                     f"policy {meta['policy'] or '?'} (sha256 {sha}, "
                     f"{meta['policy_path'] or 'not found here'})")
        live = meta["policy_versions"]
        if live:
            shown = [*live[:4], None, *live[-4:]] if len(live) > 9 else live
            lines.append("  policy versions went live at (sim time): " + ", ".join(
                f"... ({len(live) - 8} more)" if v is None else
                f"v{v['version']} {v['live_from_ns'] / 1e9:.1f} s" for v in shown))
    if report["incomplete_episodes"]:
        lines.append(f"  episodes without an outcome (cut short): "
                     f"{report['incomplete_episodes']}")
    for outcome, r in s["outcomes"].items():
        lines.append(f"  {outcome:14s} {100 * r['rate']:5.1f} %  (95 % CI "
                     f"{100 * r['ci95'][0]:.1f}-{100 * r['ci95'][1]:.1f})")
    lines.append(f"  reward {s['reward_mean']:.2f} +- {s['reward_std']:.2f}   route "
                 f"{100 * s['route_completion_mean']:.1f} %   speed {s['speed_mean']:.2f} m/s   "
                 f"|d steering| {s['steering_delta_mean']:.4f}")
    if len(report["trend"]) > 1:
        lines.append("  success by block of episodes: " + " -> ".join(
            f"{100 * b['success']:.0f} % ({b['episodes'][0] + 1}-{b['episodes'][1]})"
            for b in report["trend"]))
    runs = report["versions"]
    if any(v["version"] is not None for v in runs):
        shown = [*runs[:4], None, *runs[-4:]] if len(runs) > 9 else runs
        lines.append("  policy versions: " + ", ".join(
            f"... ({len(runs) - 8} more)" if v is None else
            f"v{v['version']} from episode {v['first_episode'] + 1} ({v['episodes']} "
            f"episodes, {100 * v['success']:.0f} % success)" for v in shown))
    if "policy" in report:
        p = report["policy"]
        lines.append(f"  candidate {p['policy']}: agreement {100 * p['agreement']:.1f} % "
                     f"(within {p['tolerance']}) over {p['frames']} frames, mean |diff| "
                     f"steering {p['mean_abs_diff']['steering']:.3f} throttle "
                     f"{p['mean_abs_diff']['throttle']:.3f}; Q candidate "
                     f"{p['q_candidate_mean']:.2f} vs recorded {p['q_recorded_mean']:.2f}")
    return "\n".join(lines)


def plot_bag(report: dict[str, Any], rec: Recording, out: Path, *,
             max_trajectories: int = 6) -> list[Path]:
    """``episodes.png`` (outcome and reward per episode, steering and speed traces) and
    ``trajectories.png`` (top-down ego paths over the recorded road) in ``out``."""
    plt = pyplot()

    out.mkdir(parents=True, exist_ok=True)
    records = rec.episodes.records()
    colours = {"success": "tab:green", "crash_vehicle": "tab:red", "crash_object": "tab:orange",
               "out_of_road": "tab:purple", "timeout": "tab:gray"}
    fig, axes = plt.subplots(3, 1, figsize=(10, 8))
    for outcome, colour in colours.items():
        idx = [i for i, r in enumerate(records) if r.outcome == outcome]
        axes[0].scatter(idx, [records[i].reward for i in idx], c=colour, label=outcome, s=18)
    axes[0].set(xlabel="episode", ylabel="reward", title=f"{Path(report['bag']).name}: "
                f"outcome per episode")
    axes[0].legend(fontsize=7, ncol=5)
    if records:  # the trend, and where a new policy version took over
        window = max(5, len(records) // 10)
        rolling = axes[0].twinx()
        rolling.plot(100 * rolling_success([r.outcome for r in records], window), c="k", lw=1)
        rolling.set(ylim=(0, 100), ylabel=f"success, last {window} episodes (%)")
        for run in report["versions"][1:]:
            axes[0].axvline(run["first_episode"] - 0.5, c="0.5", ls=":", lw=0.8)
    offset = 0
    for r in records:
        x = offset + np.arange(r.steps)
        axes[1].plot(x, r.steering, lw=0.7, c=colours[r.outcome])
        axes[2].plot(x, r.speed, lw=0.7, c=colours[r.outcome])
        offset += r.steps
    axes[1].set(ylabel="steering [-1, 1]")
    axes[2].set(xlabel="step (episodes one after another)", ylabel="speed [m/s]")
    paths = [out / "episodes.png"]
    save_figure(fig, paths[0])

    stamps = episode_stamps(rec)
    by_episode = dict(zip(rec.episodes.finished, records, strict=True))
    shown = [e for e in by_episode if e in stamps][:max_trajectories]
    if shown:
        cols = min(3, len(shown))
        rows = -(-len(shown) // cols)
        fig, axes = plt.subplots(rows, cols, figsize=(5 * cols, 4 * rows), squeeze=False)
        for ax, episode in zip(axes.flat, shown, strict=False):
            first = stamps[episode][0]
            roads = [lines for stamp, lines in rec.roads if stamp <= first]
            for line in roads[-1] if roads else []:
                ax.plot(line[:, 0], line[:, 1], c="0.6", lw=0.8)
            xy = np.array([rec.odom[s] for s in stamps[episode] if s in rec.odom])
            if len(xy):
                ax.plot(xy[:, 0], xy[:, 1], c=colours[by_episode[episode].outcome], lw=1.5)
                ax.plot(*xy[0], "k^", ms=5)
            ax.set_aspect("equal")
            ax.set_title(f"episode {episode}: {by_episode[episode].outcome}", fontsize=9)
        for ax in list(axes.flat)[len(shown):]:
            ax.axis("off")
        paths.append(out / "trajectories.png")
        save_figure(fig, paths[1])
    return paths
