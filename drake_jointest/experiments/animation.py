"""A standalone HTML animation of the true robot with estimated poses drawn as ghosts.

The true (load-side) robot is drawn opaque; each estimate (for instance the KKF estimate of
q_l, or the motor-side-only guess N⁻¹q_m) is a second copy of the same rigid model drawn
translucent in its own colour, so a viewer sees where the estimate leaves the truth.

The scene is a visualization-only diagram: one MultibodyPlant + SceneGraph holding one model
instance per robot (the truth, then one per ghost, each parsed with a model-name prefix), and
one MeshcatVisualizer. Every frame sets the plant positions and force-publishes the visualizer
with Meshcat recording on; the recording is then published and ``Meshcat.StaticHtml()`` is
written out, so the page plays without a server.

Deflections are a few mrad at most (4.6 mrad on the square path); ``exaggeration`` draws
each ghost at q_true + exaggeration·(q_ghost − q_true); the page title and legend state the
factor.
"""

from __future__ import annotations

import contextlib
import dataclasses as dc
import gc
import html
import logging
import math
import os
import re
from pathlib import Path
from typing import Iterator, Mapping

import numpy as np
from pydrake.geometry import (
    IllustrationProperties,
    Meshcat,
    MeshcatParams,
    MeshcatVisualizer,
    MeshcatVisualizerParams,
    Rgba,
    Role,
    SceneGraph,
)
from pydrake.multibody.parsing import Parser
from pydrake.multibody.plant import AddMultibodyPlantSceneGraph, MultibodyPlant
from pydrake.multibody.tree import ModelInstanceIndex
from pydrake.systems.framework import Diagram, DiagramBuilder

from drake_jointest.fileio import InterruptLatch, check_output_file, write_text_atomic
from drake_jointest.plant.models import model_path
from drake_jointest.plant.rigid import MakeRigidRobot
from drake_jointest.validation import ConfigError, DataError

#: An (r, g, b, alpha) colour, each entry in [0, 1].
Color = tuple[float, float, float, float]

#: Name (model-name prefix and Meshcat path element) of the true robot's instance.
TRUTH_NAME = "truth"

#: Ghost colours used in order when ``ghost_colors`` does not name a ghost (r, g, b, alpha).
DEFAULT_GHOST_COLORS: tuple[Color, ...] = (
    (1.0, 0.45, 0.0, 0.4),   # orange
    (0.1, 0.45, 1.0, 0.4),   # blue
    (0.1, 0.75, 0.25, 0.4),  # green
    (0.8, 0.1, 0.8, 0.4),    # magenta
)

#: Colour of the truth's TCP trail.
TRUTH_TRAIL_COLOR = (0.15, 0.15, 0.15, 1.0)

#: Meshcat folder of the TCP trails (one line per robot).
TRAILS_PATH = "/trails"

_GHOST_NAME = re.compile(r"[A-Za-z][A-Za-z0-9_]*\Z")


@dc.dataclass
class AnimationScene:
    """The visualization-only diagram with the handles needed to pose each robot."""

    diagram: Diagram
    plant: MultibodyPlant
    scene_graph: SceneGraph
    visualizer: MeshcatVisualizer
    #: robot name (TRUTH_NAME first, then the ghosts in order) -> its model instance.
    instances: dict[str, ModelInstanceIndex]


def _as_rgba(field: str, color) -> Rgba:
    """Rgba from an (r, g, b, a) tuple of numbers in [0, 1]; ConfigError otherwise."""
    values = np.asarray(color, dtype=float).ravel()
    if values.shape != (4,) or not np.all(np.isfinite(values)) or np.any(values < 0) \
            or np.any(values > 1):
        raise ConfigError(f"{field} must be (r, g, b, a) with entries in [0, 1], got {color!r}")
    return Rgba(*values)


def _validated_trajectories(t, q_true, ghosts: Mapping[str, np.ndarray], num_joints: int
                            ) -> tuple[np.ndarray, np.ndarray, dict[str, np.ndarray]]:
    """Checks the time grid (T,) and every joint trajectory (T, num_joints); DataError names
    the array."""
    t = np.asarray(t, dtype=float)
    if t.ndim != 1 or t.size < 2:
        raise DataError(f"t must be a 1-D array of at least 2 times, got shape {t.shape}")
    if not np.all(np.isfinite(t)):
        raise DataError(f"t[{int(np.flatnonzero(~np.isfinite(t))[0])}] is not finite")
    steps = np.diff(t)
    if np.any(steps <= 0):
        k = int(np.flatnonzero(steps <= 0)[0]) + 1
        raise DataError(f"t must be strictly increasing; t[{k}] = {t[k]!r} <= t[{k - 1}] = "
                        f"{t[k - 1]!r}")
    arrays = {"q_true": q_true, **{f"ghosts[{name!r}]": q for name, q in ghosts.items()}}
    checked = {}
    for field, q in arrays.items():
        q = np.asarray(q, dtype=float)
        if q.shape != (t.size, num_joints):
            raise DataError(f"{field} must have shape (T, n) = ({t.size}, {num_joints}), "
                            f"got {q.shape}")
        bad = np.argwhere(~np.isfinite(q))
        if bad.size:
            raise DataError(f"{field}[{bad[0][0]}, {bad[0][1]}] is not finite")
        checked[field] = q
    return t, checked.pop("q_true"), dict(zip(ghosts, checked.values()))


def _resample(t: np.ndarray, q: np.ndarray, frame_times: np.ndarray) -> np.ndarray:
    """Linear interpolation of each column of q(t) at ``frame_times`` (inside [t0, tf])."""
    k = np.clip(np.searchsorted(t, frame_times, side="right") - 1, 0, t.size - 2)
    s = ((frame_times - t[k]) / (t[k + 1] - t[k]))[:, None]
    return (1.0 - s) * q[k] + s * q[k + 1]


def _tint(scene_graph: SceneGraph, plant: MultibodyPlant, instance: ModelInstanceIndex,
          rgba: Rgba) -> None:
    """Replaces the illustration colour of every visual geometry of ``instance`` by ``rgba``
    (Meshcat draws alpha < 1 as transparent). Must run before a context is allocated."""
    inspector = scene_graph.model_inspector()
    for body_index in plant.GetBodyIndices(instance):
        for geometry_id in plant.GetVisualGeometriesForBody(plant.get_body(body_index)):
            properties = IllustrationProperties(inspector.GetIllustrationProperties(geometry_id))
            properties.UpdateProperty("phong", "diffuse", rgba)
            # Remove + assign rather than RoleAssign.kReplace: same result without Drake's
            # "update before visualizer initialization" warning.
            scene_graph.RemoveRole(plant.get_source_id(), geometry_id, Role.kIllustration)
            scene_graph.AssignRole(plant.get_source_id(), geometry_id, properties)


def MakeAnimationScene(*, model: str, ghost_colors: Mapping[str, Rgba], meshcat: Meshcat,
                       frame_rate_hz: float) -> AnimationScene:
    """Builds the diagram: the truth and one translucent copy of ``model`` per ghost, each
    its own model instance ``<name>::<robot>``, and a MeshcatVisualizer whose recording runs
    at ``frame_rate_hz``."""
    builder = DiagramBuilder()
    plant, scene_graph = AddMultibodyPlantSceneGraph(builder, 0.0)
    file_name = str(model_path(model))
    instances = {}
    for name in (TRUTH_NAME, *ghost_colors):
        added = Parser(plant, model_name_prefix=name).AddModels(file_name)
        if len(added) != 1:
            raise ConfigError(f"model {model!r} must define exactly one robot, got {len(added)}")
        instances[name] = added[0]
    plant.Finalize()
    for name, rgba in ghost_colors.items():
        _tint(scene_graph, plant, instances[name], rgba)
    visualizer = MeshcatVisualizer.AddToBuilder(
        builder, scene_graph, meshcat, MeshcatVisualizerParams(publish_period=1.0 / frame_rate_hz))
    return AnimationScene(diagram=builder.Build(), plant=plant, scene_graph=scene_graph,
                          visualizer=visualizer, instances=instances)


def _page_title(model: str, ghost_names: list[str], exaggeration: float) -> str:
    title = f"{model}: {TRUTH_NAME} (opaque)"
    if ghost_names:
        title += f" vs {', '.join(ghost_names)} (ghosts)"
        if exaggeration != 1.0:
            title += f", ghost deviation exaggerated x{exaggeration:g}"
    return title


def _legend_html(title: str, ghost_colors: Mapping[str, Rgba]) -> str:
    """A fixed overlay naming each ghost in its colour (the viewer has no text objects)."""
    rows = [f"<b>{html.escape(title)}</b>"]
    for name, c in ghost_colors.items():
        css = f"rgba({round(255 * c.r())}, {round(255 * c.g())}, {round(255 * c.b())}, 1)"
        rows.append(f'<span style="color:{css}">&#9632;</span> ghost: {html.escape(name)}')
    body = "<br>".join(rows)
    return ('<div id="drake-jointest-legend" style="position:fixed; left:8px; bottom:8px; '
            'z-index:10; padding:4px 8px; font:13px sans-serif; background:rgba(255,255,255,0.8)">'
            f"{body}</div>")


def _annotate(page: str, title: str, ghost_colors: Mapping[str, Rgba]) -> str:
    """Puts ``title`` in the page's <title> and the legend at the top of <body>. Drake's page
    has exactly one of each; if a future Drake changes that, the page is left as it is."""
    page = re.sub(r"<title>.*?</title>", lambda _: f"<title>{html.escape(title)}</title>",
                  page, count=1, flags=re.S)
    return page.replace("<body>", "<body>\n" + _legend_html(title, ghost_colors), 1)


def render_animation_html(*, model: str = "fanuc_m16ib20", t: np.ndarray, q_true: np.ndarray,
                          ghosts: Mapping[str, np.ndarray],
                          ghost_colors: Mapping[str, Color] | None = None,
                          frame_rate_hz: float = 50.0, exaggeration: float = 1.0,
                          trail_frame: str | None = "tcp") -> str:
    """The standalone HTML page of the animation (see :func:`write_animation_html`)."""
    if not (math.isfinite(frame_rate_hz) and frame_rate_hz > 0):
        raise ConfigError(f"frame_rate_hz must be positive and finite, got {frame_rate_hz!r}")
    if not (math.isfinite(exaggeration) and exaggeration > 0):
        raise ConfigError(f"exaggeration must be positive and finite, got {exaggeration!r}")
    for name in ghosts:
        if not isinstance(name, str) or not _GHOST_NAME.match(name) or name == TRUTH_NAME:
            raise ConfigError(f"ghost name {name!r} must be a letter followed by letters, digits "
                              f"or '_' (it names a model instance and a Meshcat path), and not "
                              f"{TRUTH_NAME!r}")
    ghost_colors = dict(ghost_colors or {})
    unknown = sorted(set(ghost_colors) - set(ghosts))
    if unknown:
        raise ConfigError(f"ghost_colors names {unknown}, which are not ghosts {sorted(ghosts)}")
    colors = {name: _as_rgba(f"ghost_colors[{name!r}]", ghost_colors[name]) if name in ghost_colors
              else Rgba(*DEFAULT_GHOST_COLORS[i % len(DEFAULT_GHOST_COLORS)])
              for i, name in enumerate(ghosts)}

    with InterruptLatch():  # the parser may log through Python too
        rigid = MakeRigidRobot(model)  # the joint count and frames, before any server starts
    t, q_true, ghosts = _validated_trajectories(t, q_true, ghosts, rigid.num_joints)
    if trail_frame is not None and not rigid.plant.HasFrameNamed(trail_frame):
        raise ConfigError(f"trail_frame {trail_frame!r} is not a frame of model {model!r}")
    del rigid

    # The server is bound to localhost on an ephemeral port: nothing is exposed and parallel
    # calls never compete for a port. Nobody connects; only the recording is used.
    # Meshcat's C++ calls back into Python logging, where a KeyboardInterrupt would be
    # swallowed (drake_jointest.fileio): Ctrl-C is latched and honoured between frames.
    with InterruptLatch() as latch:
        with _drake_log_level(logging.WARNING):  # its "listening at" line: nobody connects
            meshcat = Meshcat(MeshcatParams(host="localhost", port=0, show_stats_plot=False))
        try:
            page = _recorded_page(meshcat, model=model, colors=colors, t=t, q_true=q_true,
                                  ghosts=ghosts, frame_rate_hz=frame_rate_hz,
                                  exaggeration=exaggeration, trail_frame=trail_frame,
                                  latch=latch)
        finally:
            # The diagram holding the visualizer (and so the Meshcat instance) sits in
            # reference cycles; collect them so the server thread stops now, not later.
            del meshcat
            gc.collect()
    return _annotate(page, _page_title(model, list(ghosts), exaggeration), colors)


def _recorded_page(meshcat: Meshcat, *, model: str, colors: Mapping[str, Rgba], t: np.ndarray,
                   q_true: np.ndarray, ghosts: Mapping[str, np.ndarray], frame_rate_hz: float,
                   exaggeration: float, trail_frame: str | None,
                   latch: InterruptLatch | None = None) -> str:
    """Builds the scene on ``meshcat``, records one frame per 1 / frame_rate_hz of the
    validated trajectories and returns Meshcat's static page; ``latch.check()`` between
    the C++ calls."""
    check = latch.check if latch is not None else (lambda: None)
    check()
    scene = MakeAnimationScene(model=model, ghost_colors=colors, meshcat=meshcat,
                               frame_rate_hz=frame_rate_hz)
    check()
    plant = scene.plant
    num_frames = int(math.floor((t[-1] - t[0]) * frame_rate_hz + 1e-9)) + 1
    frame_times = t[0] + np.arange(num_frames) / frame_rate_hz
    q_frames = {TRUTH_NAME: _resample(t, q_true, frame_times)}
    for name, q in ghosts.items():
        q_frames[name] = q_frames[TRUTH_NAME] + exaggeration * (
            _resample(t, q, frame_times) - q_frames[TRUTH_NAME])

    context = scene.diagram.CreateDefaultContext()
    plant_context = plant.GetMyMutableContextFromRoot(context)
    visualizer_context = scene.visualizer.GetMyContextFromRoot(context)
    trail_frames = ({name: plant.GetFrameByName(trail_frame, instance)
                     for name, instance in scene.instances.items()} if trail_frame else {})
    p_WT = {name: np.empty((3, num_frames)) for name in trail_frames}
    scene.visualizer.StartRecording(set_transforms_while_recording=False)
    for k in range(num_frames):
        check()
        # MeshcatAnimation.frame() floors time·fps (0.58 s · 50 gives frame 28); recording at
        # the mid-frame time keeps every frame index exact.
        context.SetTime((k + 0.5) / frame_rate_hz)
        for name, instance in scene.instances.items():
            plant.SetPositions(plant_context, instance, q_frames[name][k])
        for name, frame in trail_frames.items():
            p_WT[name][:, k] = frame.CalcPoseInWorld(plant_context).translation()
        scene.visualizer.ForcedPublish(visualizer_context)
    scene.visualizer.StopRecording()
    check()
    scene.visualizer.PublishRecording()
    check()
    for name, points in p_WT.items():
        rgba = Rgba(*TRUTH_TRAIL_COLOR) if name == TRUTH_NAME else Rgba(
            colors[name].r(), colors[name].g(), colors[name].b(), 1.0)
        meshcat.SetLine(f"{TRAILS_PATH}/{name}", points, 2.0, rgba)
    check()
    page = meshcat.StaticHtml()
    check()
    return page


def write_animation_html(path: str | os.PathLike, *, model: str = "fanuc_m16ib20",
                         t: np.ndarray, q_true: np.ndarray, ghosts: Mapping[str, np.ndarray],
                         ghost_colors: Mapping[str, Color] | None = None,
                         frame_rate_hz: float = 50.0, exaggeration: float = 1.0,
                         trail_frame: str | None = "tcp", force: bool = False) -> Path:
    """Writes a standalone HTML animation of the true robot with each estimate as a ghost.

    Args:
        path: the output ``.html`` file; refused if it exists unless ``force``. Written
            atomically (on any error nothing is left behind).
        model: a shipped model name or a URDF/SDFormat path (the rigid description).
        t: (T,) strictly increasing sample times [s].
        q_true: (T, n) true load-side joint positions [rad], in the model's joint order.
        ghosts: name -> (T, n) joint positions drawn as a translucent robot, e.g.
            ``{"kkf": q_hat, "motor_only": q_m / N}``. Names: a letter, then letters, digits
            or ``_``; they name the model instances (``<name>::<robot>``) and Meshcat paths.
        ghost_colors: name -> (r, g, b, alpha) in [0, 1]; others use DEFAULT_GHOST_COLORS.
        frame_rate_hz: animation frame rate; the trajectories are linearly resampled on
            t0 + k / frame_rate_hz inside [t0, tf].
        exaggeration: each ghost is drawn at q_true + exaggeration·(q_ghost − q_true).
        trail_frame: the frame whose path is drawn as a line per robot (None: no trails).
        force: overwrite an existing ``path``.

    Returns:
        The path written.
    """
    check_output_file(path, force=force)  # fail before the work, not after it
    page = render_animation_html(model=model, t=t, q_true=q_true, ghosts=ghosts,
                                 ghost_colors=ghost_colors, frame_rate_hz=frame_rate_hz,
                                 exaggeration=exaggeration, trail_frame=trail_frame)
    return write_text_atomic(path, page, force=force)


@contextlib.contextmanager
def _drake_log_level(level: int) -> Iterator[None]:
    """Drake's Python logger (pydrake forwards its C++ log there) at ``level`` inside."""
    logger = logging.getLogger("drake")
    before = logger.level
    logger.setLevel(level)
    try:
        yield
    finally:
        logger.setLevel(before)
