"""Meta-World v3 episodes from (task, seed): reproducible placement, fast multi-view rendering.

The visual observation is part of the benchmark's contract, so everything that shapes
it (cameras, field of view, resolution, goal-marker size, flips) lives in one
versioned :class:`VisualSpec`.
"""

from __future__ import annotations

import atexit
import gc
import os
import sys
from dataclasses import dataclass
from collections import OrderedDict
from functools import lru_cache
from typing import Any

os.environ.setdefault("MUJOCO_GL", "egl")

from badwam_bench.errors import BadInputError, choose
from badwam_bench.threat import MT10, QUICK

GL_INSTALL_HINT = "apt-get install libegl1 libgl1-mesa-dri"
"""What a Debian/Ubuntu machine needs for headless rendering (EGL plus Mesa's software renderer)."""

try:
    import mujoco  # with MUJOCO_GL=egl this loads libEGL through PyOpenGL
except (ImportError, OSError, AttributeError) as exc:
    raise BadInputError(f"cannot load MuJoCo's {os.environ.get('MUJOCO_GL')!r} renderer: headless rendering needs EGL and "
                        f"Mesa ({GL_INSTALL_HINT}); the error was: {str(exc).splitlines()[0] if str(exc) else type(exc).__name__}"
                        ) from None
import metaworld.env_dict as _mw_envs
import numpy as np

MT50: tuple[str, ...] = tuple(sorted(_mw_envs.ALL_V3_ENVIRONMENTS.keys()))
if MT10 != tuple(_mw_envs.MT10_V3.keys()):
    raise BadInputError(f"the installed Meta-World's MT10 is {tuple(_mw_envs.MT10_V3.keys())}, not the benchmark's {MT10}: "
                        f"install the Meta-World that pyproject.toml pins")
SUITES: dict[str, tuple[str, ...]] = {"quick": QUICK, "mt10": MT10, "mt50": MT50}
STEP_LIMIT: dict[str, int] = {"mt10": 200, "mt50": 500}
"""Per-suite step limit: scripted experts finish MT10 in 50-90 steps, so 200 leaves slack."""

DEMO_SEED_BASE = 1_000_000
"""Demonstration seeds are ``DEMO_SEED_BASE + i``; evaluation seeds are ``0 .. DEMO_SEED_BASE-1``."""

PROPRIO_DIM = 4
PRIVILEGED_DIM = 6
ACTION_DIM = 4


@dataclass(frozen=True)
class VisualSpec:
    """Everything that determines what a frame looks like; bump ``version`` on any change.

    ``multisamples`` is MuJoCo's offscreen multisample anti-aliasing (``vis.quality.offsamples``),
    most of a frame's cost on Mesa's llvmpipe.
    """

    version: str = "v1"
    cameras: tuple[str, ...] = ("corner", "topview")
    fovy: tuple[float, ...] = (30.0, 45.0)
    flip_vertical: tuple[bool, ...] = (True, False)
    size: int = 64
    goal_site_radius: float = 0.04
    multisamples: int = 4


VISUAL_SPECS: dict[str, VisualSpec] = {
    "v1": VisualSpec(),
    "v2": VisualSpec(version="v2", multisamples=0),
}
"""Every spec this code can render. v1: MuJoCo's 4x multisampling, which Meta-World keeps; v2: none (2.2-2.7x cheaper
frames, edges aliased; docs/components.md "The benchmark's fixed settings"). v1 stays for old checkpoints and demo caches."""
VISUAL = VISUAL_SPECS["v2"]
"""The current spec: new demos, checkpoints and runs use it."""


def visual_spec(version: str) -> VisualSpec:
    """The spec of a version name; an unknown one is a one-line error listing the known ones."""
    return VISUAL_SPECS[choose("visual spec", version, tuple(VISUAL_SPECS))]


def visual_of(model: object) -> VisualSpec:
    """The visual spec a model acts on: its checkpoint's, or the current spec for a model that names none."""
    return getattr(model, "visual", VISUAL)


def resolve_tasks(names: str | list[str] | tuple[str, ...]) -> tuple[str, ...]:
    """Turn a suite name, a comma-separated list, or a list of task names into validated task names."""
    if isinstance(names, str):
        if names in SUITES:
            return SUITES[names]
        names = [n.strip() for n in names.split(",") if n.strip()]
    if not names:
        raise BadInputError(f"no tasks given; valid suites: {', '.join(SUITES)}")
    for name in names:
        if name not in MT50:
            raise BadInputError(
                f"unknown task {name!r}; valid: suites {', '.join(SUITES)} or any Meta-World v3 task "
                f"such as {', '.join(MT10[:3])} (all: {', '.join(MT50)})"
            )
    return tuple(dict.fromkeys(names))


def step_limit(tasks: tuple[str, ...]) -> int:
    """The documented step limit: 200 when every task is an MT10 task, else 500 (episodes use their own task's)."""
    return STEP_LIMIT["mt10"] if set(tasks) <= set(MT10) else STEP_LIMIT["mt50"]


IDLE_SLACK = 0
"""Simulators a process may keep beyond its lockstep width (the most episodes it has had open at once).

Each costs about 150 MB and saves about 450 ms when the next episode is of its task; raise it for
batch-1 runs that alternate between a few tasks and have the memory."""
_IDLE: OrderedDict[tuple[str, VisualSpec], list[tuple[Any, mujoco.Renderer | None]]] = OrderedDict()
_OPEN = [0, 0]  # episodes open now, the most ever open at once


def _idle_count() -> int:
    return sum(len(idle) for idle in _IDLE.values())


def _free(env: Any, renderer: mujoco.Renderer | None) -> None:
    if renderer is not None:
        renderer.close()
    env.close()


def _evict(room: int) -> None:
    """Free the least recently used idle simulators until open + idle + ``room`` fits width + slack.

    A simulator with its renderer holds about 150 MB; keeping every task's would grow a worker's memory
    with each distinct task it meets (a 10-wide lockstep over MT10 reached 12 GB), so a process holds at
    most its lockstep width (plus ``IDLE_SLACK``) simulators, whatever the number of tasks.
    """
    limit = max(_OPEN[1], _OPEN[0] + room) + IDLE_SLACK
    while _IDLE and _OPEN[0] + _idle_count() + room > limit:
        key, idle = next(iter(_IDLE.items()))
        _free(*idle.pop(0))
        if not idle:
            del _IDLE[key]


def _free_idle() -> None:
    """Close the kept renderers while EGL is still up: at interpreter teardown their ``__del__`` fails noisily.

    Registered with ``atexit`` after the first renderer exists, so it runs before MuJoCo's own EGL cleanup.
    """
    for idle in _IDLE.values():
        for env, renderer in idle:
            _free(env, renderer)
    _IDLE.clear()


def _new_env(task: str, visual: VisualSpec) -> Any:
    """A fresh Meta-World environment with per-seed placement and the spec's goal marker and cameras."""
    env = _mw_envs.ALL_V3_ENVIRONMENTS_GOAL_OBSERVABLE[f"{task}-goal-observable"]()
    env._freeze_rand_vec = False
    env.seeded_rand_vec = True
    model = env.model
    goal = mujoco.mj_name2id(model, mujoco.mjtObj.mjOBJ_SITE, "goal")
    if goal >= 0:
        model.site_size[goal][0] = visual.goal_site_radius
    for cam, fovy in zip(visual.cameras, visual.fovy):
        model.cam_fovy[mujoco.mj_name2id(model, mujoco.mjtObj.mjOBJ_CAMERA, cam)] = fovy
    return env


class Episode:
    """One Meta-World episode, identified by (task, seed); renders only when asked.

    Placement is drawn from ``seed`` through Meta-World's seeded reset vector (goal-observable
    classes freeze placement unless told otherwise), so the same (task, seed) is the same scene.
    A closed episode's simulator and renderer are reset and reused by the next episode of the same
    task in the process: building them cost about 450 ms, more than a clean v2 episode's steps.
    Meta-World's reset restores the whole simulator state (``mj_resetData``) before placing the
    scene, so a reused simulator gives the same episode as a fresh one (``tests/test_envs.py``).
    """

    def __init__(self, task: str, seed: int, visual: VisualSpec = VISUAL, max_steps: int | None = None):
        choose("task", task, MT50)
        self.task = task
        self.seed = int(seed)
        self.visual = visual
        self.max_steps = max_steps if max_steps is not None else step_limit((task,))
        idle = _IDLE.get((task, visual))
        if idle:
            self._env, self._renderer = idle.pop()
            if not idle:
                del _IDLE[(task, visual)]
        else:
            _evict(room=1)
            self._env, self._renderer = _new_env(task, visual), None
        _OPEN[0] += 1
        _OPEN[1] = max(_OPEN[1], _OPEN[0])
        self._env.max_path_length = max(self._env.max_path_length, self.max_steps + 1)
        self._env.seed(self.seed)
        self.obs, _ = self._env.reset()
        # Meta-World moves its goal sites after the last forward pass of reset, leaving site_xpos stale
        # by ~1e-5 m and different between two instances of one seed: recompute the derived quantities
        # (positions only; no time step) so the first frame is a function of the seed alone.
        mujoco.mj_forward(self._env.model, self._env.data)
        self.steps = 0
        self.success = False

    @property
    def done(self) -> bool:
        """True once the episode succeeded or hit its step limit."""
        return self.success or self.steps >= self.max_steps

    @property
    def proprio(self) -> np.ndarray:
        """End-effector xyz and gripper opening, float32 ``[4]``."""
        return self.obs[:PROPRIO_DIM].astype(np.float32)

    @property
    def privileged(self) -> np.ndarray:
        """Main object xyz and goal xyz (training targets only, never a model input), ``[6]``."""
        return np.concatenate([self.obs[4:7], self.obs[36:39]]).astype(np.float32)

    @property
    def raw_obs(self) -> np.ndarray:
        """Meta-World's full state observation, for the scripted experts."""
        return self.obs

    def render_uint8(self) -> np.ndarray:
        """All views as uint8 ``[V, h, w, 3]`` (cheap to store)."""
        if self._renderer is None:
            self._env.model.vis.quality.offsamples = self.visual.multisamples  # read when the GL buffer is made
            self._renderer = open_renderer(self._env.model, self.visual.size)
            self._renderer.scene.flags[mujoco.mjtRndFlag.mjRND_SHADOW] = 0
            self._renderer.scene.flags[mujoco.mjtRndFlag.mjRND_REFLECTION] = 0
        views = []
        for cam, flip in zip(self.visual.cameras, self.visual.flip_vertical):
            self._renderer.update_scene(self._env.data, camera=cam)
            img = self._renderer.render()
            views.append(img[::-1] if flip else img)
        return np.stack(views)

    def render(self) -> np.ndarray:
        """All views as float32 in [0, 1], shape ``[V, 3, h, w]``."""
        return to_float_frames(self.render_uint8())

    def step(self, action: np.ndarray) -> bool:
        """Apply one action (clipped to [-1, 1]); return True when the episode is over."""
        if self.done:
            return True
        self.obs, _, _, _, info = self._env.step(np.clip(np.asarray(action, np.float64), -1.0, 1.0))
        self.steps += 1
        self.success = bool(info["success"])
        return self.done

    def close(self) -> None:
        """Hand the simulator and renderer to the next episode of this task, or free them (see ``_evict``)."""
        if self._env is None:
            return
        _OPEN[0] -= 1
        env, renderer, self._env, self._renderer = self._env, self._renderer, None, None
        if getattr(env, "_did_see_sim_exception", False):
            _free(env, renderer)
            return
        _evict(room=1)
        if _OPEN[0] + _idle_count() + 1 <= _OPEN[1] + IDLE_SLACK:
            _IDLE.setdefault((self.task, self.visual), []).append((env, renderer))
            _IDLE.move_to_end((self.task, self.visual))
        else:
            _free(env, renderer)

    def __enter__(self) -> Episode:
        return self

    def __exit__(self, *exc: object) -> None:
        self.close()


def open_renderer(model: mujoco.MjModel, size: int) -> mujoco.Renderer:
    """A square offscreen renderer; a machine without a working EGL/Mesa gets one line saying what to install."""
    muted, sys.unraisablehook = sys.unraisablehook, lambda _: None
    try:
        try:
            renderer = mujoco.Renderer(model, size, size)
            _register_cleanup()
            return renderer
        except Exception as exc:  # PyOpenGL and MuJoCo raise ImportError, RuntimeError, OSError or their own types here
            reason = (str(exc).strip().splitlines() or [type(exc).__name__])[0]
        gc.collect()  # the half-built renderer's __del__ fails noisily; let it fail here, muted
    finally:
        sys.unraisablehook = muted
    raise BadInputError(f"cannot render with MUJOCO_GL={os.environ.get('MUJOCO_GL')!r}: headless rendering needs "
                        f"EGL and Mesa ({GL_INSTALL_HINT}); the GL error was: {reason}")


@lru_cache(maxsize=1)
def _register_cleanup() -> None:
    atexit.register(_free_idle)


@lru_cache(maxsize=1)
def check_rendering() -> None:
    """Open (and close) one tiny offscreen renderer, so a machine that cannot render fails before any work."""
    open_renderer(mujoco.MjModel.from_xml_string("<mujoco/>"), 8).close()


def to_float_frames(views_uint8: np.ndarray) -> np.ndarray:
    """uint8 ``[..., V, h, w, 3]`` to float32 ``[..., V, 3, h, w]`` in [0, 1]."""
    arr = np.moveaxis(views_uint8, -1, -3)
    return arr.astype(np.float32) / 255.0
