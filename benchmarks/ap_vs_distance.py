"""Draw the AP-vs-distance figures of the shipped AP tables (the default table, solid, and
the localisation-noise table, dashed) into ``scjax/data/ap_table_default/figures/``.

    python benchmarks/ap_vs_distance.py

Four figures: ``ap_vs_distance.png`` (AP@0.5, opencood), ``ap_vs_distance_global.png``
(AP@0.5, global), ``ap_vs_distance_ap70.png`` and ``ap_vs_distance_ap70_global.png``: every
probe cell at alpha 1, fresh and at the oldest age, against the probed collaborator's mean
distance (:func:`scjax.perception.table_figures.ap_vs_distance`). Reads only the tables.
"""

from __future__ import annotations

from scjax import ap_table
from scjax.perception.table_figures import ap_vs_distance


def main():
    frames = {"exact poses": ap_table.load("default").frame,
              "pose noise 0.2 m / 0.2 deg": ap_table.load("pose_noise").frame}
    figures = ap_table.default_path() / "figures"
    for iou in (50, 70):
        for convention in ("opencood", "global"):
            name = ("ap_vs_distance" + ("_ap70" if iou == 70 else "")
                    + ("_global" if convention == "global" else "") + ".png")
            ap_vs_distance(frames, figures / name, iou=iou, convention=convention)
            print(figures / name)


if __name__ == "__main__":
    main()
