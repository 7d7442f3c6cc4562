"""Draw the AP-vs-distance figures of the shipped AP tables (the default table, solid; the
localisation-noise tables, dashed and dotted) into ``scjax/data/ap_table_default/figures/``,
and print the pose error's effect per distance bin.

    python benchmarks/ap_vs_distance.py

Four figures: ``ap_vs_distance.png`` (AP@0.5, opencood), ``ap_vs_distance_global.png``
(AP@0.5, global), ``ap_vs_distance_ap70.png`` and ``ap_vs_distance_ap70_global.png``: every
probe cell at alpha 1, fresh and at the oldest age, against the probed collaborator's mean
distance (:func:`scjax.perception.table_figures.ap_vs_distance`). Then a markdown table:
per distance bin of the probed collaborator and per number of collaborators, the fresh raw
probe cell's AP@0.7 (opencood) under each table and its change from the default, +- the
two cells' SEs in quadrature (as if independent; the tables draw the same scenes from the
same seed, so the change's own error is smaller). Reads only the tables.
"""

from __future__ import annotations

import numpy as np

from scjax import ap_table
from scjax.perception.table_figures import ap_vs_distance

TABLES = {"exact poses": "default", "pose noise 0.2 m / 0.2 deg": "pose_noise",
          "pose noise 0.6 m / 0.6 deg": "pose_noise_strong"}


def pose_effect(frames: dict, metric: str = "ap70_opencood") -> str:
    """Markdown: the fresh raw probe cells' ``metric`` by distance bin and n per table, and
    each noisy table's change from the first, +- the two cells' SEs in quadrature."""
    def cells(f):
        p = f[(f.role == "probe") & (f.alpha == 1.0) & (f.latency_ms == 0.0)]
        return p.set_index(["distance_lo_m", "distance_hi_m", "n_collaborators"])

    (base_label, base), *others = ((k, cells(f)) for k, f in frames.items())
    head = ["bin (m)", "n", base_label, *(f"{k} (change)" for k, _ in others)]
    lines = ["| " + " | ".join(head) + " |", "|" + "---|" * len(head)]
    for (lo, hi, n), row in base.sort_index().iterrows():
        out = [f"{lo:.0f}-{hi:.0f}", f"{n}", f"{row[metric]:.3f}"]
        for _, f in others:
            o = f.loc[(lo, hi, n)]
            se = np.hypot(o[metric + "_se"], row[metric + "_se"])
            out.append(f"{o[metric]:.3f} ({o[metric] - row[metric]:+.3f} +- {se:.3f})")
        lines.append("| " + " | ".join(out) + " |")
    return "\n".join(lines)


def main():
    frames = {label: ap_table.load(name).frame for label, name in TABLES.items()}
    figures = ap_table.default_path() / "figures"
    for iou in (50, 70):
        for convention in ("opencood", "global"):
            name = ("ap_vs_distance" + ("_ap70" if iou == 70 else "")
                    + ("_global" if convention == "global" else "") + ".png")
            ap_vs_distance(frames, figures / name, iou=iou, convention=convention)
            print(figures / name)
    print()
    print("AP@0.7 (opencood) of one fresh raw collaborator probed in each distance bin:")
    print(pose_effect(frames))


if __name__ == "__main__":
    main()
