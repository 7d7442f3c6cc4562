"""Figures of a table build (``figures/`` beside the table); matplotlib is imported here
only, when a figure is drawn."""

from __future__ import annotations

from pathlib import Path

__all__ = ["draw", "ap_vs_distance"]


def draw(out: Path, frame, rd, val, hist):
    """The build's figures: R-D curve, cells and join validation, training losses."""
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    fig_dir = out / "figures"
    fig_dir.mkdir(exist_ok=True)
    fig, ax = plt.subplots(figsize=(4, 3))
    ax.plot([r["alpha"] for r in rd], [r["psnr_db"] for r in rd], "o-")
    ax.set_xlabel("alpha (compressed / raw bits)")
    ax.set_ylabel("PSNR of the raster (dB)")
    ax.set_title("codec rate-distortion")
    fig.tight_layout()
    fig.savefig(fig_dir / "rd_curve.png", dpi=90)
    plt.close(fig)

    probe = frame[frame.role == "probe"]
    base = frame[frame.role == "baseline"]
    fig, axs = plt.subplots(1, 3, figsize=(12, 3.2))
    axs[0].errorbar(base.n_collaborators, base.ap50, base.ap50_se, fmt="o-", label="AP@0.5")
    axs[0].errorbar(base.n_collaborators, base.ap70, base.ap70_se, fmt="s-", label="AP@0.7")
    axs[0].set_xlabel("clean collaborators fused")
    axs[0].legend()
    first = probe[probe.n_collaborators == probe.n_collaborators.min()]
    lats = sorted(first.latency_ms.unique())
    show = {lats[i] for i in sorted({0, len(lats) // 4, len(lats) // 2, len(lats) - 1})}
    for lat, g in first[first.latency_ms.isin(show)].groupby("latency_ms"):
        m = g.groupby("alpha").ap50.mean()
        axs[1].plot(m.index, m.values, "o-", label=f"{lat:.0f} ms")
    axs[1].set_xscale("symlog", linthresh=0.01)
    axs[1].set_xlabel("probe alpha")
    axs[1].set_ylabel("AP@0.5 (n = min, mean over distance)")
    axs[1].legend(fontsize=7)
    axs[2].errorbar(val.ap50, val.pred_ap50, xerr=val.ap50_se, fmt=".", alpha=0.6, label="AP@0.5")
    axs[2].errorbar(val.ap70, val.pred_ap70, xerr=val.ap70_se, fmt=".", alpha=0.6, label="AP@0.7")
    lim = [min(val.ap70.min(), val.pred_ap70.min()) - 0.02, max(val.ap50.max(), 1e-3) + 0.02]
    axs[2].plot(lim, lim, "k--", lw=0.8)
    axs[2].set_xlabel("measured AP")
    axs[2].set_ylabel("predicted AP (join rule)")
    axs[2].legend(fontsize=7)
    fig.tight_layout()
    fig.savefig(fig_dir / "table_build.png", dpi=90)
    plt.close(fig)

    fig, ax = plt.subplots(figsize=(4, 3))
    for name, h in hist.items():
        ax.plot([x[0] for x in h], [x[1] for x in h], "o-", label=name)
    ax.set_yscale("log")
    ax.set_xlabel("step")
    ax.set_ylabel("training loss")
    ax.legend()
    fig.tight_layout()
    fig.savefig(fig_dir / "training.png", dpi=90)
    plt.close(fig)


def ap_vs_distance(frames: dict, path, *, iou: int = 50, convention: str = "opencood"):
    """AP of one clean collaborator's probe cells vs its distance, one line per table.

    frames: ``{label: table frame}``; every probe cell at alpha 1 and age 0, for each n.
    """
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    col = f"ap{iou}_{convention}"
    fig, axs = plt.subplots(1, 2, figsize=(9, 3.4), sharey=False)
    for ax, lat in zip(axs, (0.0, None), strict=True):
        for (label, f), style in zip(frames.items(), ("-", "--", ":"), strict=False):
            p = f[(f.role == "probe") & (f.alpha == 1.0)]
            lat_here = p.latency_ms.max() if lat is None else lat
            p = p[p.latency_ms == lat_here]
            for n, g in p.groupby("n_collaborators"):
                g = g.sort_values("distance_mean_m")
                ax.errorbar(g.distance_mean_m, g[col], g[col + "_se"], fmt="o" + style,
                            ms=3, label=f"{label}, n={n}", color=f"C{int(n) - 1}")
            ax.set_title(f"raw raster, data age {lat_here:.0f} ms")
        ax.set_xlabel("distance of the probed collaborator (m)")
        ax.set_ylabel(f"AP@0.{iou // 10} ({convention})")
    axs[0].legend(fontsize=6, ncol=2)
    fig.tight_layout()
    Path(path).parent.mkdir(parents=True, exist_ok=True)
    fig.savefig(path, dpi=90)
    plt.close(fig)
