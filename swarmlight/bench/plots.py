"""PNG plots like the paper's Figs. 13-16 (full message, detection, homography, pose for 1..8 markers, error bars =
standard deviation), ours beside the paper pipeline's, and the scaling sweep against the deadlines."""
from __future__ import annotations

from pathlib import Path

FIGS = (("fig13_full_message.png", "full_message_s", "Time to send the entire message (s)"),
        ("fig14_detection.png", "detection_ms", "Marker detection (ms CPU)"),
        ("fig15_homography.png", "homography_ms", "Homography / projector image (ms CPU)"),
        ("fig16_pose.png", "pose_ms", "Pose estimation of all markers (ms CPU)"))


def write(result: dict, out_dir: str) -> list[str]:
    import matplotlib
    matplotlib.use("Agg")
    import matplotlib.pyplot as plt
    out = Path(out_dir)
    out.mkdir(parents=True, exist_ok=True)
    files = []
    rows = result.get("table1") or []
    for name, key, title in FIGS:
        if not rows:
            break
        fig, ax = plt.subplots(figsize=(5, 3.6))
        n = [r["markers"] for r in rows]
        for who, fmt in (("paper", "s-"), ("ours", "o-")):
            ax.errorbar(n, [r[who][key]["mean"] for r in rows], yerr=[r[who][key]["std"] for r in rows], fmt=fmt,
                        capsize=3, label="paper pipeline" if who == "paper" else "swarmlight")
        ax.set_xlabel("markers")
        ax.set_ylabel(title)
        ax.set_title(title + ", 640x480", fontsize=9)
        ax.legend(fontsize=8)
        ax.grid(alpha=0.3)
        fig.tight_layout()
        fig.savefig(out / name, dpi=110)
        plt.close(fig)
        files.append(str(out / name))
    sc = result.get("scaling") or []
    if sc:
        fig, ax = plt.subplots(figsize=(6, 4))
        for size in sorted({tuple(r["size"]) for r in sc}):
            rs = sorted((r for r in sc if tuple(r["size"]) == size), key=lambda r: r["markers"])
            lab = f"{size[0]}x{size[1]}"
            ax.plot([r["markers"] for r in rs], [r["ours"]["per_projector_frame_ms"] for r in rs], "o-",
                    label=f"swarmlight {lab}")
            ax.plot([r["markers"] for r in rs], [r["paper"]["bit_cpu_ms"] for r in rs], "s--", label=f"paper {lab}")
        ax.axhline(1000 / 60, color="k", lw=0.8, ls=":", label="16.7 ms refresh")
        files.append(_log_log(plt, fig, ax, "markers", "CPU ms per projector frame / bit", out / "scaling.png"))
        # max_robots_full_rate's own terms: the busiest stage's CPU over its deadline (<= 1: served, if found)
        from .scaling import FOUND_MIN, load
        fig, ax = plt.subplots(figsize=(6, 4))
        for k, size in enumerate(sorted({tuple(r["size"]) for r in sc})):
            rs = sorted((r for r in sc if tuple(r["size"]) == size), key=lambda r: r["markers"])
            for who, mark, ls in (("ours", "o", "-"), ("paper", "s", "--")):
                colour = f"C{2 * k + (who == 'paper')}"
                ax.plot([r["markers"] for r in rs], [load(r, who) for r in rs], ls, color=colour,
                        label=f"{'swarmlight' if who == 'ours' else 'paper'} {size[0]}x{size[1]}")
                for found in (True, False):     # filled: >= 95% of the tags found; hollow: fewer
                    pts = [(r["markers"], load(r, who)) for r in rs if (r[who]["found"] >= FOUND_MIN) == found]
                    if pts:
                        ax.plot(*zip(*pts), mark, color=colour, mfc=colour if found else "none")
        ax.axhline(1.0, color="k", lw=0.8, ls=":", label="deadline")
        files.append(_log_log(plt, fig, ax, "markers (hollow: < 95% found)", "busiest stage CPU / its deadline",
                              out / "scaling_load.png"))
    if result.get("detection"):
        from .detection import plot
        files += plot(result["detection"], out, plt)
    return files


def _log_log(plt, fig, ax, xlabel: str, ylabel: str, path) -> str:
    """Log-log axes, labels, legend and grid; the figure saved to path and closed."""
    ax.set_xscale("log")
    ax.set_yscale("log")
    ax.set_xlabel(xlabel)
    ax.set_ylabel(ylabel)
    ax.legend(fontsize=6, ncol=2)
    ax.grid(alpha=0.3, which="both")
    fig.tight_layout()
    fig.savefig(path, dpi=110)
    plt.close(fig)
    return str(path)
