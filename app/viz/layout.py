"""The Foxglove layout of the views (config/foxglove/ttbot.json), built with the SDK's layout types.

Left, the 3D scene from behind the robot's end of the table; right, from the top: the state
machine's states over time, the landing error of each return, the frame-to-setpoint latency
by cause, the capture's skipped frames, and the log (state machine transitions, misses).
Regenerate the file with `python -m app.viz.layout > config/foxglove/ttbot.json` (a test
checks that it is current).
"""

from __future__ import annotations

import json

import foxglove.layouts as fl

from ttbot.viz.scene import LOG_TOPIC, SCENE_TOPICS, WORLD

LATENCY_CAUSES = ("plan", "correction", "servo_correction")


def _plot(title: str, series: list[tuple[str, str]]) -> fl.PlotPanel:
    return fl.PlotPanel(title=title, config=fl.PlotConfig(paths=[fl.PlotSeries(value=v, label=k) for k, v in series]))


def layout() -> fl.Layout:
    scene = fl.ThreeDeePanel(
        title="table",
        config=fl.ThreeDeeConfig(
            fixed_frame=WORLD,
            follow_tf=WORLD,
            camera_state=fl.ThreeDeeCameraState(distance=4.5, phi=60.0, theta_offset=-90.0, target=(0.0, -0.3, 0.3)),
            topics={t: fl.BaseRendererSceneUpdateTopicSettings(visible=True) for t in SCENE_TOPICS},
        ),
    )
    states = fl.StateTransitionsPanel(
        title="state machine",
        config=fl.StateTransitionsConfig(paths=[fl.StateTransitionsSeries(value="/fsm/state.state", label="fsm")]),
    )
    panels = [
        states,
        _plot("landing error [m]", [("return", "/landing.error_m")]),
        _plot("frame to setpoint [ms]", [(c, f'/latency{{cause=="{c}"}}.ms') for c in LATENCY_CAUSES]),
        _plot("capture: frames skipped", [("superseded", "/sys/capture.counters.superseded")]),
        fl.LogPanel(title="log", config=fl.LogConfig(topic_to_render=LOG_TOPIC)),
    ]
    side = fl.SplitContainer(direction="column", items=[fl.SplitItem(content=p) for p in panels])
    return fl.Layout(
        content=fl.SplitContainer(
            direction="row", items=[fl.SplitItem(proportion=2, content=scene), fl.SplitItem(content=side)]
        )
    )


def layout_json() -> str:
    return json.dumps(json.loads(layout().to_json()), indent=2) + "\n"


if __name__ == "__main__":
    print(layout_json(), end="")
