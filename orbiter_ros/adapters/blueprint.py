"""The Rerun viewer layout, in code (``rerun.blueprint``), for the entities of :mod:`.rerun_log`.

Layout (top to bottom):

1. **Wobble, model | measured** side by side: each column has the tilt trajectory ``θx``–``θy``
   (2D, mrad, last revolution + current point) over the tilt magnitude and ``z_o`` vs crank angle;
   a third column is the **3D view** of both scrolls, axial motion exaggerated (factor in its name).
2. **Contacts, forcing functions, pressures, orders**: contact force per family with the events text log
   under it, ``F_z`` and ``M_x``/``M_y``, the pressure channels, and the wobble by crank order (bar charts of
   ``z_o`` and of the largest tilt per order, model and measured side by side, the average of the last 50
   revolutions up to the time cursor).

Time-series views plot against the ``crank`` timeline (degrees), the last two revolutions up to
the time cursor; the time panel opens on ``crank``.
"""

from __future__ import annotations

from typing import Any

from orbiter_ros.adapters.rerun_log import COORD_ENTITIES, ORDER_ENTITIES, PRESSURE_ENTITY, TILT_ENTITY
from orbiter_ros.model.design import Design

#: crank degrees shown in the time-series views, up to the cursor (two revolutions)
WINDOW_DEG = 720

#: names of the views (stable: the screenshot test looks them up)
VIEW_NAMES = (
    "Model tilt trajectory θx–θy (mrad)", "Model tilt |θ| (mrad)", "Model z_o (µm)",
    "Measured tilt trajectory θx–θy (mrad)", "Measured tilt |θ| (mrad)", "Measured z_o (µm)",
    "Contact force per family (N)", "Contact events", "Axial force F_z (N)", "Tilting moments M_x, M_y (N m)",
    "Pressures (bar abs)", "z_o by crank order (µm): model | measured", "Largest tilt by crank order (mrad)",
)


def scene_view_name(exaggeration: float) -> str:
    """Name of the 3D view, with the exaggeration factor."""
    return f"Scrolls 3D — axial motion ×{exaggeration:g}"


def make_blueprint(design: Design, *, exaggeration: float = 500.0) -> Any:
    """The default blueprint of a recording (``rerun.blueprint.Blueprint``)."""
    import rerun.blueprint as rrb

    window = rrb.VisibleTimeRange("crank", start=rrb.TimeRangeBoundary.cursor_relative(seq=-WINDOW_DEG),
                                  end=rrb.TimeRangeBoundary.cursor_relative())
    last_rev = rrb.VisibleTimeRange("crank", start=rrb.TimeRangeBoundary.cursor_relative(seq=-360),
                                    end=rrb.TimeRangeBoundary.cursor_relative())

    def series(name: str, contents: str | list[str]) -> Any:
        return rrb.TimeSeriesView(name=name, origin="/", contents=contents, time_ranges=[window],
                                  plot_legend=rrb.PlotLegend(corner=rrb.Corner2D.LeftTop))

    def wobble(src: str, title: str) -> Any:
        return rrb.Vertical(
            rrb.Spatial2DView(name=f"{title} tilt trajectory θx–θy (mrad)", origin=f"/{src}/tilt_trajectory",
                              time_ranges=[last_rev]),
            series(f"{title} tilt |θ| (mrad)", f"/{src}/wobble/{TILT_ENTITY}"),
            series(f"{title} z_o (µm)", f"/{src}/wobble/{COORD_ENTITIES[0]}"),
            row_shares=[2, 1, 1], name=f"{title} wobble")

    top = rrb.Horizontal(
        wobble("model", "Model"), wobble("measured", "Measured"),
        rrb.Vertical(
            rrb.Spatial3DView(name=scene_view_name(exaggeration), origin="/scene"),
            rrb.TextDocumentView(name="3D scale", origin="/scene/scale"),
            row_shares=[5, 1]),
        column_shares=[1, 1, 1.4])
    bottom = rrb.Horizontal(
        rrb.Vertical(series("Contact force per family (N)", "/contact/force/**"),
                     rrb.TextLogView(name="Contact events", origin="/contact/events"), row_shares=[3, 2]),
        rrb.Vertical(series("Axial force F_z (N)", "/loads/Fz_N"),
                     series("Tilting moments M_x, M_y (N m)", ["/loads/Mx_Nm", "/loads/My_Nm"])),
        series("Pressures (bar abs)", f"/{PRESSURE_ENTITY}/**"),
        rrb.Vertical(*(rrb.BarChartView(name=title, origin="/",
                                        contents=[f"/model/orders/{e}", f"/measured/orders/{e}"],
                                        plot_legend=rrb.PlotLegend(corner=rrb.Corner2D.RightTop))
                       for title, e in zip(VIEW_NAMES[-2:], ORDER_ENTITIES, strict=True))),
        column_shares=[1.2, 1, 1, 1])
    return rrb.Blueprint(
        rrb.Vertical(top, bottom, row_shares=[3, 2]),
        rrb.TimePanel(timeline="crank", state="collapsed"),
        rrb.BlueprintPanel(state="collapsed"),
        rrb.SelectionPanel(state="collapsed"),
        collapse_panels=False,
    )
