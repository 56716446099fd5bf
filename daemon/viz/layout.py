"""The Foxglove layout shipped as ``config/foxglove-layout.json``, built with the Foxglove SDK's own
layout types (``foxglove.layouts``) from the channel table, so it names only signals that exist.

One tab per axis with what commissioning an axis needs side by side: position against desired,
following error, velocity (reference against the observer's estimate), valve current, the two
pressures, applied force against the friction estimate, acceleration estimate, and the axis state
over time; a machine tab with the active faults, the events and the status (loop timing).
It serves a live ``hydrotrack viz`` connection and any MCAP recording alike (same topics).

``python -m daemon.viz.layout [FILE]`` writes it (default: config/foxglove-layout.json).
"""

from __future__ import annotations

import json
import sys
from collections.abc import Sequence
from pathlib import Path

from daemon.config_locate import data_file
from daemon.recording import channels as C

#: The shipped layout (config/foxglove-layout.json in a checkout, the packaged copy when installed).
DEFAULT_PATH = data_file("foxglove-layout.json")


def _plot(fl, title: str, series: Sequence[tuple[str, str, str | None]], unit: str):
    return fl.PlotPanel(title=title, config=fl.PlotConfig(
        paths=[fl.PlotSeries(value=path, label=label, line_style=style, enabled=True) for path, label, style in series],
        show_legend=True, legend_display="top", is_synced=True, x_axis_val="timestamp",
        show_x_axis_labels=True, show_y_axis_labels=True))


def _split(fl, direction: str, *contents):
    return fl.SplitContainer(direction=direction, items=[fl.SplitItem(content=c) for c in contents])


def axis_tab(fl, axis: str):
    t = C.axis_topic(axis)

    def p(field: str) -> str:
        assert field in C.AXIS_SAMPLE_SCHEMA["properties"], field  # only signals the schema has
        return f"{t}.{field}"

    left = _split(fl, "column",
                  _plot(fl, f"{axis}: position (m)", [(p("desired_position_m"), "desired", "dashed"),
                                                      (p("position_m"), "measured", None)], "m"),
                  _plot(fl, f"{axis}: following error (m)", [(p("error_m"), "desired - measured", None)], "m"),
                  _plot(fl, f"{axis}: velocity (m/s)", [(p("desired_velocity_m_per_s"), "desired", "dashed"),
                                                        (p("velocity_m_per_s"), "observer", None)], "m/s"),
                  _plot(fl, f"{axis}: valve current (A)", [(p("current_A"), "commanded", None)], "A"))
    right = _split(fl, "column",
                   _plot(fl, f"{axis}: pressures (Pa)", [(p("p_head_Pa"), "head", None), (p("p_rod_Pa"), "rod", None)],
                         "Pa"),
                   _plot(fl, f"{axis}: force and friction estimate (N)",
                         [(p("force_N"), "applied (eq. 1)", None), (p("friction_N"), "friction (eq. 8)", "dashed")],
                         "N"),
                   _plot(fl, f"{axis}: acceleration estimate (m/s^2)", [(p("accel_m_per_s2"), "observer", None)],
                         "m/s^2"),
                   fl.StateTransitionsPanel(title=f"{axis}: state", config=fl.StateTransitionsConfig(
                       paths=[fl.StateTransitionsSeries(value=p("state_name"), label="state")], is_synced=True)))
    return fl.TabItem(title=f"axis {axis}", content=_split(fl, "row", left, right))


def machine_tab(fl, axes: Sequence[str]):
    positions = _plot(fl, "all axes: following error (m)",
                      [(f"{C.axis_topic(a)}.error_m", a, None) for a in axes], "m")
    return fl.TabItem(title="machine", content=_split(
        fl, "row",
        _split(fl, "column", fl.RawMessagesPanel(title="active faults", config=fl.RawMessagesConfig(
                   topic_path=C.FAULTS_TOPIC, expansion="all")), positions),
        _split(fl, "column",
               fl.TablePanel(title="events", config=fl.TableConfig(topic_path=C.EVENTS_TOPIC)),
               fl.RawMessagesPanel(title="status (states, loop timing, time anchor)",
                                   config=fl.RawMessagesConfig(topic_path=C.STATUS_TOPIC)))))


def build(axes: Sequence[str] = ("x", "y")) -> dict:
    import foxglove.layouts as fl

    layout = fl.Layout(content=fl.TabContainer(tabs=[*(axis_tab(fl, a) for a in axes), machine_tab(fl, axes)]))
    return json.loads(layout.to_json())


def main(argv: list[str] | None = None) -> int:
    argv = sys.argv[1:] if argv is None else argv
    path = Path(argv[0]) if argv else DEFAULT_PATH
    path.write_text(json.dumps(build(), indent=2) + "\n")
    print(f"wrote {path}")
    return 0


if __name__ == "__main__":
    sys.exit(main())
